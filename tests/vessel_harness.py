"""Test helpers for the vessel autopilot process: start it as a real subprocess, talk to it as a
ground station (pymavlink's codec on a plain UDP socket; synchronous, with timeouts), and a
stand-in simulator that sends HIL states at real-time pace in lockstep with the vessel's answers.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.geo import GeoOrigin
from autopilot.mavlink.hil import decode_actuators, encode_hil_state
from autopilot.ports import FleetPorts

GCS_SYSID, GCS_COMPID = 255, 190
#: A scenario on a 2 km square chart with a block of land north-east of the vessel.
CHART_SCENARIO = """
name = "vessel-test"
[world]
origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
chart = "chart.png"
chart_cell_m = 20.0
chart_origin_xy_m = [-1000.0, -1000.0]
[[vessels]]
sysid = 1
role = "leader"
xy_m = [-500.0, -500.0]
[[vessels]]
sysid = 2
role = "follower"
xy_m = [-600.0, -600.0]
[mission]
waypoints_xy_m = [[-500.0, 500.0]]
planner = "direct"
{extra}
"""
ORIGIN = GeoOrigin(lat_deg=30.0, lon_deg=122.0)


def write_chart_scenario(folder: Path, extra: str = "") -> Path:
    """The test scenario and its chart (land: x 200..600 m, y 200..600 m) in ``folder``."""
    from PIL import Image

    grey = np.full((100, 100), 255, dtype=np.uint8)
    # image row 0 is north: y in [200, 600) is rows 100 - (1200..1600)/20 = 20..40
    grey[20:40, 60:80] = 0
    Image.fromarray(grey).save(folder / "chart.png")
    path = folder / "scenario.toml"
    path.write_text(CHART_SCENARIO.format(extra=extra), encoding="utf-8")
    return path


def latlon_e7(x_m: float, y_m: float) -> tuple[int, int]:
    lat, lon = ORIGIN.to_latlon_deg(x_m, y_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


class VesselProc:
    """``python -m autopilot vessel`` as a subprocess; always stop it (``stop`` or ``kill``)."""

    def __init__(self, scenario: Path, *, sysid: int, ports: FleetPorts, state_dir: Path,
                 extra_args: tuple[str, ...] = ()) -> None:
        self.args = [sys.executable, "-m", "autopilot", "vessel", str(scenario), "--sysid", str(sysid),
                     "--port-base", str(ports.port_base), "--state-dir", str(state_dir), *extra_args]
        self.log_path = state_dir.parent / f"vessel-{sysid}.stderr"
        state_dir.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=self._log)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._log.close()

    @property
    def stderr_text(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")


class Gcs:
    """A synchronous ground station: one UDP socket (bound to ``bind_port``, 0 = ephemeral)
    sending to the vessel's ground-station port."""

    def __init__(self, ports: FleetPorts, *, sysid: int = 1, bind_port: int = 0) -> None:
        self.target = sysid
        self.vessel_addr = (ports.host, ports.vessel_gcs(sysid))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ports.host, bind_port))
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.mav.robust_parsing = True

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.vessel_addr)

    def messages(self, timeout_s: float):
        """Yield every message that arrives within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(65536)
            except (socket.timeout, TimeoutError):
                return
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    yield msg

    def recv(self, mtype: str | tuple[str, ...], *, timeout_s: float = 5.0,
             where: Callable[[mavlink.MAVLink_message], bool] | None = None) -> mavlink.MAVLink_message | None:
        types = (mtype,) if isinstance(mtype, str) else mtype
        for msg in self.messages(timeout_s):
            if msg.get_type() in types and (where is None or where(msg)):
                return msg
        return None

    def wait_heartbeat(self, timeout_s: float = 20.0) -> mavlink.MAVLink_message:
        """Speak first (so the vessel streams to us), then wait for its HEARTBEAT."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            hb = self.recv("HEARTBEAT", timeout_s=1.0)
            if hb is not None:
                return hb
        raise AssertionError("no HEARTBEAT from the vessel")

    # -- commands --------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(self.target, 1, command, 0, *p))
        ack = self.recv("COMMAND_ACK", timeout_s=timeout_s, where=lambda m: m.command == command)
        return None if ack is None else ack.result

    def set_mode(self, mode: int) -> int | None:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    # -- missions ----------------------------------------------------------------------------
    def item(self, seq: int, xy_m: tuple[float, float], *, frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
             command: int = mavlink.MAV_CMD_NAV_WAYPOINT) -> mavlink.MAVLink_message:
        lat, lon = latlon_e7(*xy_m)
        return self.mav.mission_item_int_encode(self.target, 1, seq, frame, command, 0, 1, 0, 0, 0, 0, lat, lon, 0.0)

    def upload(self, items: list[mavlink.MAVLink_message], *, timeout_s: float = 5.0) -> int | None:
        """The MAVLink upload: MISSION_COUNT, answer each MISSION_REQUEST(_INT); the result
        of the final MISSION_ACK (None on a timeout)."""
        self.send(self.mav.mission_count_encode(self.target, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), timeout_s=deadline - time.monotonic())
            if msg is None:
                break
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            self.send(items[msg.seq])
        return None

    def download(self, *, timeout_s: float = 5.0) -> list[mavlink.MAVLink_message] | None:
        self.send(self.mav.mission_request_list_encode(self.target, 1, mavlink.MAV_MISSION_TYPE_MISSION))
        count = self.recv("MISSION_COUNT", timeout_s=timeout_s)
        if count is None:
            return None
        items = []
        for seq in range(count.count):
            self.send(self.mav.mission_request_int_encode(self.target, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION))
            item = self.recv("MISSION_ITEM_INT", timeout_s=timeout_s, where=lambda m, s=seq: m.seq == s)
            if item is None:
                return None
            items.append(item)
        self.send(self.mav.mission_ack_encode(self.target, 1, mavlink.MAV_MISSION_ACCEPTED,
                                              mavlink.MAV_MISSION_TYPE_MISSION))
        return items

    # -- parameters --------------------------------------------------------------------------
    def param_read(self, name: str, *, timeout_s: float = 5.0) -> float | None:
        self.send(self.mav.param_request_read_encode(self.target, 1, name.encode(), -1))
        msg = self.recv("PARAM_VALUE", timeout_s=timeout_s, where=lambda m: m.param_id == name)
        return None if msg is None else msg.param_value

    def param_set(self, name: str, value: float, *, timeout_s: float = 5.0) -> float | None:
        self.send(self.mav.param_set_encode(self.target, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
        msg = self.recv("PARAM_VALUE", timeout_s=timeout_s, where=lambda m: m.param_id == name)
        return None if msg is None else msg.param_value


class StandInSim(threading.Thread):
    """A minimal simulator for protocol tests: binds ``ports.sim_hil``, learns each vessel's
    address from its HEARTBEAT, and every ``step_s`` of wall time (real-time pace) sends each
    HIL_STATE_QUATERNION, then waits (lockstep, up to ``answer_timeout_s``) for the vessel's
    HIL_ACTUATOR_CONTROLS with the same ``time_usec``. Kinematics: a unicycle whose speed
    follows throttle x 12.9 m/s and whose yaw rate is 0.17 rad/s x rudder at cruise speed."""

    def __init__(self, ports: FleetPorts, *, start_xy_m: tuple[float, float] = (-500.0, -500.0),
                 step_s: float = 0.1, answer_timeout_s: float = 1.0) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ports.host, ports.sim_hil))
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
        self.step_s, self.answer_timeout_s = step_s, answer_timeout_s
        self.xy = list(start_xy_m)
        self.heading = 0.0
        self.speed = 0.0
        self.time_s = 0.0
        self.vessel_addr: tuple[str, int] | None = None
        self.sent = 0
        self.answered = 0
        self.mismatched = 0
        self.heartbeats: list[mavlink.MAVLink_message] = []
        #: what the vessel sent for the other vessels (the radio's traffic, on the simulator link)
        self.radio: list[mavlink.MAVLink_message] = []
        self._halt = threading.Event()
        self.paused = threading.Event()

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)
        self.sock.close()

    def _read(self, timeout_s: float):
        self.sock.settimeout(max(1e-3, timeout_s))
        try:
            data, addr = self.sock.recvfrom(65536)
        except (socket.timeout, TimeoutError, OSError):
            return [], None
        return [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"], addr

    def run(self) -> None:
        next_wall = time.monotonic()
        while not self._halt.is_set():
            if self.vessel_addr is None or self.paused.is_set():
                msgs, addr = self._read(0.1)
                for m in msgs:
                    if m.get_type() == "HEARTBEAT":
                        self.vessel_addr = addr
                        self.heartbeats.append(m)
                next_wall = time.monotonic()
                continue
            usec = int(round(self.time_s * 1e6))
            self.sock.sendto(encode_hil_state(
                self.mav, time_s=self.time_s, xy_m=tuple(self.xy), heading_rad=self.heading,
                vel_xy_mps=(self.speed * math.sin(self.heading), self.speed * math.cos(self.heading)),
                yaw_rate_radps=0.0, water_speed_mps=self.speed, geo=ORIGIN).pack(self.mav), self.vessel_addr)
            self.sent += 1
            rudder = throttle = 0.0
            deadline = time.monotonic() + self.answer_timeout_s
            while (left := deadline - time.monotonic()) > 0:
                msgs, _ = self._read(left)
                got = False
                for m in msgs:
                    if m.get_type() == "HEARTBEAT":
                        self.heartbeats.append(m)
                    elif m.get_type() != "HIL_ACTUATOR_CONTROLS":
                        self.radio.append(m)
                    else:
                        if m.time_usec == usec:
                            rudder, throttle = decode_actuators(m)
                            self.answered += 1
                            got = True
                        else:
                            self.mismatched += 1
                if got:
                    break
            dt = self.step_s
            self.speed += (throttle * 12.86 - self.speed) * min(1.0, dt / 4.0)
            self.heading = (self.heading + 0.17 * rudder * self.speed / 7.7 * dt + math.pi) % (2 * math.pi) - math.pi
            self.xy[0] += self.speed * math.sin(self.heading) * dt
            self.xy[1] += self.speed * math.cos(self.heading) * dt
            self.time_s += dt
            next_wall += self.step_s
            time.sleep(max(0.0, next_wall - time.monotonic()))
