"""Stand-in autopilots: the smallest programs that drive the simulator as a vessel process does.

Each :class:`StandinAutopilot` owns one UDP socket (a :class:`~autopilot.mavlink.link.MavEndpoint` with
the vessel's sysid, compid 1), sends HEARTBEAT at 1 Hz (ArduPilot Rover's ``custom_mode``) and
answers every HIL_STATE_QUATERNION with HIL_ACTUATOR_CONTROLS stamped with the same
``time_usec``, from a control law given the decoded state and the latest OBSTACLE_DISTANCE.
They are for the simulator's tests and benchmark (and for trying the simulator alone), not a
real autopilot.

    python -m sim.standin --port-base N --sysids 1-5 [--rudder R] [--throttle T]

runs stand-ins with fixed controls in one process until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.geo import GeoOrigin, wrap_pi
from autopilot.mavlink.hil import decode_hil_state, decode_obstacle_distance, encode_actuators
from autopilot.state import NavState, SectorScan
from autopilot.mavlink.link import Address, MavEndpoint
from autopilot.mavlink.modes import Mode
from autopilot.ports import FleetPorts

HEARTBEAT_PERIOD_S = 1.0


@dataclass(frozen=True, kw_only=True)
class FixedControls:
    """Always the same rudder and throttle, each in [-1, 1]; needs no decoded state."""

    rudder: float = 0.0
    throttle: float = 0.6
    needs_nav = False

    def __call__(self, nav: NavState | None, scan: SectorScan | None) -> tuple[float, float]:
        return self.rudder, self.throttle


@dataclass(frozen=True, kw_only=True)
class CourseHold:
    """Deterministic heading hold: rudder = gain (course error - damping yaw rate), and full
    starboard rudder while anything is within ``avoid_m`` in the sectors ahead (+-30 deg of the
    heading)."""

    course_rad: float
    throttle: float = 0.6
    gain_per_rad: float = 2.0
    damping_s: float = 2.0
    avoid_m: float = 60.0
    needs_nav = True

    def __call__(self, nav: NavState | None, scan: SectorScan | None) -> tuple[float, float]:
        assert nav is not None
        if scan is not None:
            bearings = np.radians(scan.angle_offset_deg + np.arange(len(scan.distances_m)) * scan.increment_deg)
            ahead = np.abs(np.angle(np.exp(1j * (bearings - nav.heading_rad)))) <= math.radians(30.0)
            near = scan.distances_m[ahead]
            if np.any(near[np.isfinite(near)] < self.avoid_m):
                return 1.0, self.throttle
        error = wrap_pi(self.course_rad - nav.heading_rad)
        rudder = self.gain_per_rad * (error - self.damping_s * nav.yaw_rate_radps)
        return max(-1.0, min(1.0, rudder)), self.throttle


ControlLaw = Callable[[NavState | None, SectorScan | None], tuple[float, float]]


class StandinAutopilot:
    """One stand-in vessel process's link (see the module docstring); ``frames_usec`` lists the
    ``time_usec`` of every HIL_STATE_QUATERNION it answered."""

    def __init__(
        self,
        *,
        sysid: int,
        sim_addr: Address,
        law: ControlLaw,
        geo: GeoOrigin | None = None,
        custom_mode: int = Mode.AUTO,
        reply_delay_s: float = 0.0,
    ) -> None:
        self.sysid = sysid
        self.sim_addr = sim_addr
        self.law = law
        self.geo = geo or GeoOrigin(lat_deg=0.0, lon_deg=0.0)
        self.custom_mode = int(custom_mode)
        self.reply_delay_s = reply_delay_s
        self.frames_usec: list[int] = []
        self.scan: SectorScan | None = None
        self.endpoint: MavEndpoint | None = None
        self._heartbeat_task: asyncio.Task | None = None

    async def open(self) -> "StandinAutopilot":
        """Bind an ephemeral loopback port, send the first HEARTBEAT, start the 1 Hz loop."""
        self.endpoint = await MavEndpoint.open(
            sysid=self.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, remote_addr=self.sim_addr,
            on_message=self._on_message, name=f"standin-{self.sysid}",
        )
        self._heartbeat_task = asyncio.create_task(self._heartbeats(), name=f"standin {self.sysid} heartbeat")
        return self

    async def close(self) -> None:
        """Stop answering and close the socket (as a killed process would)."""
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            try:
                await self._heartbeat_task
            except asyncio.CancelledError:
                pass
        if self.endpoint is not None:
            self.endpoint.close()
            async with asyncio.timeout(2.0):
                await self.endpoint.wait_closed()

    async def _heartbeats(self) -> None:
        ep = self.endpoint
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        while True:
            ep.send(ep.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            base_mode, self.custom_mode, mavlink.MAV_STATE_ACTIVE))
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    def _on_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        if mtype == "OBSTACLE_DISTANCE":
            self.scan = decode_obstacle_distance(msg)
        elif mtype == "HIL_STATE_QUATERNION":
            nav = decode_hil_state(msg, self.geo) if getattr(self.law, "needs_nav", True) else None
            rudder, throttle = self.law(nav, self.scan)
            reply = encode_actuators(time_usec=msg.time_usec, rudder=rudder,
                                     throttle=throttle, armed=True)
            self.frames_usec.append(msg.time_usec)
            if self.reply_delay_s > 0:
                asyncio.get_running_loop().call_later(self.reply_delay_s, self.endpoint.send, reply)
            else:
                self.endpoint.send(reply)


def _sysids(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


async def _serve(args: argparse.Namespace) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    ports = FleetPorts(port_base=args.port_base)
    law = FixedControls(rudder=args.rudder, throttle=args.throttle)
    standins = [await StandinAutopilot(sysid=s, sim_addr=(ports.host, ports.sim_hil), law=law).open()
                for s in _sysids(args.sysids)]
    try:
        await stop.wait()
    finally:
        for s in standins:
            await s.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.standin", description=__doc__.splitlines()[0])
    parser.add_argument("--port-base", type=int, default=0)
    parser.add_argument("--sysids", default="1-5", help="e.g. 1-5 or 1,3,7-9")
    parser.add_argument("--rudder", type=float, default=0.0)
    parser.add_argument("--throttle", type=float, default=0.6)
    asyncio.run(_serve(parser.parse_args(argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
