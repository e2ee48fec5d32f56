"""The vessel autopilot process: one vessel of the fleet as a MAVLink vehicle.

One asyncio event loop; three :class:`~autopilot.mavlink.link.MavEndpoint` sockets:

- **simulator link** (ephemeral port -> ``ports.sim_hil``): every HIL_STATE_QUATERNION is
  answered, in the same callback, by exactly one HIL_ACTUATOR_CONTROLS with the same
  ``time_usec`` (the lockstep); OBSTACLE_DISTANCE is kept (the avoidance of issue 5). Our
  HEARTBEAT goes to the simulator at start-up and at 1 Hz wall so it learns our address.
- **ground-station link** (bound to ``ports.vessel_gcs(sysid)``): answers whoever sends to it;
  telemetry goes to ``ports.gcs_output`` and to every address heard in the last
  :data:`GCS_ADDRESS_TTL_S`. Mission, command and parameter protocols.
- **peer link** (bound to ``ports.vessel_peer(sysid)``): this vessel's GLOBAL_POSITION_INT to
  every other vessel's peer port at 5 Hz of the vessel's clock; what peers send goes into an
  :class:`autopilot.formation.peers.PeerTable` (stamped on receipt, vessel clock) for the formation laws.
  The leader's route travels here too, with the mission protocol: whenever the leader plans or
  re-plans, it uploads the route (item 0 its home, then the route's points) to every follower,
  the leader the client (:func:`autopilot.mavlink.mission_client.upload_items`, one ``route-<sysid>``
  loop per follower, so the lockstep answers keep flowing meanwhile); a follower's peer link runs
  a :class:`autopilot.mavlink.mission_server.MissionServer` that takes a route only from the leader's sysid
  (anyone else gets MAV_MISSION_DENIED) and keeps it as the leader's route, not its own mission.

Each HIL state goes through the vessel's :class:`autopilot.vessel.pilot.Pilot` (the lookout, the
follower's or leader's part in the formation, the helm), which gives the controls and the
events to announce; a follower in FOLLOW also streams NAMED_VALUE_FLOAT ``SLOT_ERR`` at 1 Hz.

The vessel's clock is simulation time (HIL ``time_usec``) while the simulator runs, wall time
when no state has come for ``SIM_TIMEOUT_S``; telemetry rates and ``time_boot_ms`` use it.
The named loops of the task group: ``receive`` (the endpoints' lifetime; their callbacks do
the work), ``heartbeat``, ``telemetry`` (wall-clock streams while no simulator runs),
``failsafe``, ``mission`` (protocol timeouts), ``planner`` (routes planned in a worker thread so
heartbeats continue, on the leader's chart with what its sensor found), the leader's
``route-<sysid>`` loops and ``shutdown`` (SIGINT/SIGTERM). Cancellation closes every socket and
flushes the tlog. A bug in a callback is logged with its traceback and stops the process with
status 1 (never swallowed).
"""

from __future__ import annotations

import asyncio
import functools
import math
import signal
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink import telemetry
from autopilot.navigation.helm import Helm, HelmEvent, PlanRequest
from autopilot.mavlink.hil import decode_hil_state, decode_obstacle_distance, encode_actuators
from autopilot.state import NavState, SectorScan
from autopilot.mavlink.link import Address, MavEndpoint, TlogWriter
from autopilot.mavlink.mission_items import MissionItemInt, degE7, home_item
from autopilot.mavlink.mission_server import Client, Mission, MissionRefusal, MissionServer, mission_from_json
from autopilot.mavlink.mission_client import UPLOAD_REPLIES, TransferRefused, TransferTimeout, upload_items
from autopilot.mavlink.position import decode_global_position_int, global_position_int
from autopilot.mavlink.modes import Mode, base_mode_flags, mode_name, system_status
from autopilot.vessel.params import PARAM_SPECS, PARAM_TABLE, ParamError, Params, params_for_vessel
from autopilot.formation.peers import PeerState, PeerTable
from autopilot.vessel.pilot import Pilot
from autopilot.vessel.persist import StateDir, StateFileError
from autopilot.ports import FleetPorts
from autopilot.scenario import Scenario

#: A ground-station address keeps receiving telemetry this long after it last spoke (wall s).
GCS_ADDRESS_TTL_S = 30.0
#: The longest a route may take to plan before the vessel gives up and holds (wall s).
PLAN_TIMEOUT_S = 300.0
#: Period of the wall-clock loops (failsafe checks, wall telemetry, mission timeouts), s.
WALL_TICK_S = 0.05
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming past the pre-arm checks.
FORCE_ARM_MAGIC = 21196
#: The leader's route upload to a follower: the mission protocol's timeout and retries (wall s),
#: then another try this long after a failed one.
ROUTE_TIMEOUT_S = 1.5
ROUTE_RETRIES = 5
ROUTE_RETRY_S = 5.0
#: Mission-protocol messages (on the peer link: the leader's route).
MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                              "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK"})
EXIT_OK = 0
EXIT_BUG = 1


@dataclass(frozen=True, kw_only=True)
class VesselOptions:
    scenario: Scenario
    sysid: int
    ports: FleetPorts
    state_dir: Path
    tlog_path: Path | None = None


def default_state_dir(scenario: Scenario, *, sysid: int, port_base: int) -> Path:
    """``runs/state/<scenario name>-p<port_base>/vessel-<sysid>`` under the working directory."""
    return Path("runs") / "state" / f"{scenario.name}-p{port_base}" / f"vessel-{sysid}"


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _as_int(value: float) -> int | None:
    """A command parameter as an integer, or None when it is not a finite whole number."""
    if not _finite(value) or abs(value) > 2**31 or value != round(value):
        return None
    return int(value)


class VesselProcess:
    """One vessel: build with options, then ``await run()`` (returns the exit status)."""

    def __init__(self, options: VesselOptions) -> None:
        self.options = options
        self.scenario = options.scenario
        self.sysid = options.sysid
        self.ports = options.ports
        self.chart = self.scenario.chart
        self.vessel_cfg = self.scenario.vessel(self.sysid)
        self.state = StateDir(path=options.state_dir)
        self._boot_wall_s = time.monotonic()
        self._stop = asyncio.Event()
        self._exit_status = EXIT_OK
        self._warnings: list[str] = []

        overrides = self._load_param_overrides()
        self.param_overrides: dict[str, float] = overrides
        self.params: Params = params_for_vessel(self.scenario, overrides=overrides)
        mission = self._load_mission()
        self.helm = Helm(params=self.params, chart=self.chart, home_xy_m=self.vessel_cfg.xy_m)
        self.helm.set_mission(mission.waypoints_xy_m)
        self.missions = MissionServer(
            sysid=self.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, chart=self.chart, mission=mission,
            send=self._reply, announce=self.announce, commit=self._commit_mission, home=self._home_item)
        self.peers = PeerTable()
        self.pilot = Pilot.for_vessel(self.scenario, sysid=self.sysid, params=self.params, helm=self.helm,
                                      peers=self.peers)
        leader = self.scenario.leader.sysid
        #: a follower's peer link takes the leader's route (only from the leader's sysid)
        self.route_server: MissionServer | None = None if self.pilot.follower is None else MissionServer(
            sysid=self.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, chart=self.chart, mission=Mission(),
            send=self._peer_reply, announce=self.announce, commit=self._commit_leader_route, home=self._home_item,
            accept_from=frozenset({leader}), name="Leader route")
        #: the leader's route as mission items (home first) and its version, for the followers
        self.route_followers = tuple(v.sysid for v in self.scenario.followers) if self.pilot.leader else ()
        self._route_items: tuple[MissionItemInt, ...] = ()
        self._route_version = 0
        self._route_sent: dict[int, int] = {f: 0 for f in self.route_followers}
        self._route_wanted: dict[int, asyncio.Event] = {}
        self._route_replies: dict[int, asyncio.Queue] = {}

        self.nav: NavState | None = None
        self.scan: SectorScan | None = None
        self._peer_sysids = frozenset(v.sysid for v in self.scenario.vessels if v.sysid != self.sysid)
        self.invalid_peer_messages = 0
        self._last_time_usec = 0
        self._last_state_wall_s: float | None = None
        self._throttle = 0.0
        self._fs_sim = False
        self._fs_gcs = False
        self._gcs_heard_wall_s: float | None = None
        self._gcs_addrs: dict[Address, float] = {}
        self._schedule = telemetry.StreamSchedule()
        self._peer_next_s: float | None = None
        self._statustext_id = 0
        self._plan_queue: asyncio.Queue[PlanRequest] = asyncio.Queue()
        self._follow_up: mavlink.MAVLink_message | None = None  # sent right after a COMMAND_ACK
        self.invalid_states = 0
        self._tlog: TlogWriter | None = None
        self._sim: MavEndpoint | None = None
        self._gcs: MavEndpoint | None = None
        self._peer: MavEndpoint | None = None

    # ==========================================================================================
    # Start-up: state directory
    # ==========================================================================================
    def _load_param_overrides(self) -> dict[str, float]:
        try:
            overrides = self.state.load_params()
            params_for_vessel(self.scenario, overrides=overrides)
        except (StateFileError, ParamError) as exc:
            self._warnings.append(f"Stored parameters ignored: {exc}")
            return {}
        return overrides

    def _load_mission(self) -> Mission:
        try:
            items = self.state.load_mission()
            if items is None:
                return Mission()
            return mission_from_json(items, self.chart, version=1)
        except MissionRefusal as exc:
            self._warnings.append(f"Stored mission refused: {exc}")
        except (StateFileError, KeyError, TypeError, ValueError) as exc:
            self._warnings.append(f"Stored mission unreadable: {exc}")
        return Mission()

    # ==========================================================================================
    # The process
    # ==========================================================================================
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(self._on_loop_error)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
        if self.options.tlog_path is not None:
            self._tlog = TlogWriter(self.options.tlog_path)
        host = self.ports.host
        try:
            self._gcs = await MavEndpoint.open(sysid=self.sysid, local_addr=(host, self.ports.vessel_gcs(self.sysid)),
                                               on_message=self._on_gcs_message, tlog=self._tlog, name="gcs")
            self._peer = await MavEndpoint.open(sysid=self.sysid, local_addr=(host, self.ports.vessel_peer(self.sysid)),
                                                on_message=self._on_peer_message, name="peer")
            self._sim = await MavEndpoint.open(sysid=self.sysid, remote_addr=(host, self.ports.sim_hil),
                                               on_message=self._on_sim_message, name="sim")
            for text in self._warnings:
                self.announce(mavlink.MAV_SEVERITY_WARNING, text)
            self._send_sim_heartbeat()
            self._send_heartbeat()
            async with asyncio.TaskGroup() as tg:
                loops = [
                    tg.create_task(self._receive_loop(), name="receive"),
                    tg.create_task(self._heartbeat_loop(), name="heartbeat"),
                    tg.create_task(self._telemetry_loop(), name="telemetry"),
                    tg.create_task(self._failsafe_loop(), name="failsafe"),
                    tg.create_task(self._mission_loop(), name="mission"),
                    tg.create_task(self._planner_loop(), name="planner"),
                ]
                for f in self.route_followers:
                    self._route_wanted[f] = asyncio.Event()
                    loops.append(tg.create_task(self._route_loop(f), name=f"route-{f}"))
                tg.create_task(self._shutdown_loop(loops), name="shutdown")
        finally:
            for ep in (self._sim, self._gcs, self._peer):
                if ep is not None:
                    ep.close()
            for ep in (self._sim, self._gcs, self._peer):
                if ep is not None:
                    try:
                        async with asyncio.timeout(2.0):
                            await ep.wait_closed()
                    except TimeoutError:
                        print(f"vessel {self.sysid}: socket {ep.name} did not close in 2 s", file=sys.stderr)
            if self._tlog is not None:
                self._tlog.close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return self._exit_status

    def _on_loop_error(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        print(f"vessel {self.sysid}: internal error: {context.get('message')}", file=sys.stderr)
        if exc is not None:
            traceback.print_exception(exc, file=sys.stderr)
        self._exit_status = EXIT_BUG
        self._stop.set()

    async def _shutdown_loop(self, loops: list[asyncio.Task]) -> None:
        """On SIGINT/SIGTERM (or an internal error) cancel every loop: the task group then
        ends normally and ``run`` closes the sockets."""
        await self._stop.wait()
        for task in loops:
            task.cancel()

    async def _receive_loop(self) -> None:
        """The endpoints' callbacks do the receiving; this task lives as long as they do."""
        # shielded: cancelling this task must not cancel the endpoints' own "closed" futures
        await asyncio.gather(*(asyncio.shield(ep.wait_closed()) for ep in (self._sim, self._gcs, self._peer)
                               if ep is not None))
        raise RuntimeError("a socket closed while the vessel was running")

    async def _heartbeat_loop(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            self._send_sim_heartbeat()
            if self._tlog is not None:
                self._tlog.flush()

    async def _telemetry_loop(self) -> None:
        """Telemetry on the wall clock while no simulator state comes (the HIL callback sends
        it on simulation time otherwise)."""
        while True:
            await asyncio.sleep(WALL_TICK_S)
            if not self.sim_live:
                self._schedule.use_clock("wall")
                self._send_due_telemetry(self.vessel_time_s)

    async def _failsafe_loop(self) -> None:
        while True:
            await asyncio.sleep(WALL_TICK_S)
            self._check_failsafes(time.monotonic())

    async def _mission_loop(self) -> None:
        while True:
            await asyncio.sleep(WALL_TICK_S)
            now = time.monotonic()
            self.missions.tick(now)
            if self.route_server is not None:
                self.route_server.tick(now)

    async def _planner_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            request = await self._plan_queue.get()
            self.announce(mavlink.MAV_SEVERITY_INFO,
                          ("Re-planning " if request.purpose == "replan" else "Planning ")
                          + f"{self.scenario.mission.planner.upper()} route to "
                          + ("home" if request.purpose == "home" else f"{len(request.waypoints_xy_m)} waypoints"))
            started = time.monotonic()
            chart = self.pilot.planning_chart  # the leader's has what its sensor found
            try:
                async with asyncio.timeout(PLAN_TIMEOUT_S):
                    route = await loop.run_in_executor(None, functools.partial(
                        plan_route, chart, request, method=self.scenario.mission.planner,
                        safety_distance_m=self.scenario.mission.safety_distance_m))
            except TimeoutError:
                self.helm.route_failed(request.generation, f"planner took over {PLAN_TIMEOUT_S:.0f} s")
            except (ValueError, RuntimeError, ArithmeticError) as exc:
                # the planner's refusal (no route, a start on land...): report, hold station
                print(f"vessel {self.sysid}: planner failed: {exc!r}", file=sys.stderr)
                self.helm.route_failed(request.generation, str(exc) or type(exc).__name__)
            else:
                if self.helm.accept_route(request.generation, route):
                    self.announce(mavlink.MAV_SEVERITY_INFO,
                                  f"Route planned: {len(route)} points in {time.monotonic() - started:.1f} s")
                    self._send_route(route)
            self._handle_events(self.helm_events())

    def helm_events(self) -> tuple[HelmEvent, ...]:
        return self.helm.take_events()

    # ==========================================================================================
    # Clock and failsafes
    # ==========================================================================================
    @property
    def sim_live(self) -> bool:
        return (self._last_state_wall_s is not None
                and time.monotonic() - self._last_state_wall_s < self.params["SIM_TIMEOUT_S"])

    @property
    def vessel_time_s(self) -> float:
        """Simulation time while the simulator runs, else wall time since start."""
        if self.sim_live and self.nav is not None:
            return self.nav.time_s
        return time.monotonic() - self._boot_wall_s

    def _check_failsafes(self, now_wall_s: float) -> None:
        if self._last_state_wall_s is not None and not self._fs_sim and not self.sim_live:
            self._fs_sim = True
            self.helm.neutral()
            self._throttle = 0.0
            assert self._sim is not None
            self._sim.send(encode_actuators(self._sim.mav, time_usec=self._last_time_usec, rudder=0.0,
                                            throttle=0.0, armed=self.helm.armed))
            self.announce(mavlink.MAV_SEVERITY_CRITICAL,
                          f"Failsafe: no simulator state for {self.params['SIM_TIMEOUT_S']:g} s: neutral controls")
        if self._gcs_heard_wall_s is not None and not self._fs_gcs and (
                now_wall_s - self._gcs_heard_wall_s > self.params["GCS_TIMEOUT_S"]):
            self._fs_gcs = True
            if int(self.params["FS_GCS_ACTION"]) == 1 and self.helm.mode not in (Mode.HOLD, Mode.LOITER):
                self.helm.set_mode(Mode.HOLD)
                self.announce(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: ground station lost: HOLD")
                self._send_heartbeat()
            else:
                self.announce(mavlink.MAV_SEVERITY_WARNING, "Ground station lost: carrying on")

    # ==========================================================================================
    # Simulator link
    # ==========================================================================================
    def _on_sim_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        if mtype == "HIL_STATE_QUATERNION":
            self._on_hil_state(msg)
        elif mtype == "OBSTACLE_DISTANCE":
            self.scan = decode_obstacle_distance(msg)

    def _on_hil_state(self, msg: mavlink.MAVLink_message) -> None:
        assert self._sim is not None
        time_usec = int(msg.time_usec)
        nav = decode_hil_state(msg, self.chart.geo)
        valid = _finite(nav.time_s, *nav.xy_m, nav.heading_rad, *nav.vel_xy_mps, nav.yaw_rate_radps,
                        nav.water_speed_mps)
        if not valid:
            self.invalid_states += 1
            self._sim.send(encode_actuators(self._sim.mav, time_usec=time_usec, rudder=0.0, throttle=0.0,
                                            armed=self.helm.armed))
            return
        self.nav = nav
        self._last_time_usec = time_usec
        self._last_state_wall_s = time.monotonic()
        if self._fs_sim:
            self._fs_sim = False
            self.announce(mavlink.MAV_SEVERITY_INFO, "Simulator state regained")
        out = self.pilot.step(nav, self.scan)
        self._throttle = out.throttle
        self._sim.send(encode_actuators(self._sim.mav, time_usec=time_usec, rudder=out.rudder,
                                        throttle=out.throttle, armed=self.helm.armed))
        self._handle_events(out.events)
        self._schedule.use_clock("sim")
        self._send_due_telemetry(nav.time_s)
        self._send_peer_state(nav)

    def _send_sim_heartbeat(self) -> None:
        if self._sim is not None:
            self._sim.send(self._heartbeat_msg())

    # ==========================================================================================
    # Peer link
    # ==========================================================================================
    def _on_peer_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """A peer's GLOBAL_POSITION_INT into the peer table (stamped on receipt, vessel clock);
        from a sysid not in the scenario, or with non-finite fields, it is counted and dropped.
        Mission-protocol messages are the leader's route: a follower's route server takes them
        (and refuses anyone but the leader); the leader's route uploads get the answers."""
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if src == self.sysid:
            return
        if mtype in MISSION_MESSAGES:
            if self.route_server is not None:
                self.route_server.handle(msg, Client(addr=addr, sysid=src, compid=msg.get_srcComponent()),
                                         time.monotonic())
            elif mtype in UPLOAD_REPLIES and src in self._route_replies:
                self._route_replies[src].put_nowait(msg)
            return
        if mtype != "GLOBAL_POSITION_INT":
            return
        if src not in self._peer_sysids:
            self.invalid_peer_messages += 1
            return
        report = decode_global_position_int(msg)
        xy = self.chart.local_of(report.lat_deg, report.lon_deg)
        try:
            self.peers.update(PeerState(sysid=src, xy_m=xy, velocity_xy_mps=report.vel_en_mps,
                                        heading_rad=report.course_or_heading_rad,
                                        time_s=self.vessel_time_s))
        except ValueError:
            self.invalid_peer_messages += 1

    def _peer_reply(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        if self._peer is not None:
            self._peer.send(msg, addr)

    # -- the leader's route to the followers (the mission protocol, the leader the client) --------
    def _send_route(self, route_xy_m: list[tuple[float, float]]) -> None:
        """A new route of the leader's: every follower is to get it (home first, then its points)."""
        if not self.route_followers:
            return
        home_lat, home_lon = self.chart.latlon_of(self.helm.home_xy_m)
        items = [replace(home_item(lat_deg=home_lat, lon_deg=home_lon), current=1)]
        for xy in route_xy_m:
            lat, lon = self.chart.latlon_of(xy)
            items.append(MissionItemInt(seq=len(items), frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                        command=mavlink.MAV_CMD_NAV_WAYPOINT, x=degE7(lat), y=degE7(lon)))
        self._route_items = tuple(items)
        self._route_version += 1
        for event in self._route_wanted.values():
            event.set()

    async def _route_loop(self, follower: int) -> None:
        """Deliver the latest route to one follower (concurrently with the others and with the
        control loop: every wait is bounded); a failed delivery is tried again after
        :data:`ROUTE_RETRY_S` unless a newer route comes first."""
        wanted = self._route_wanted[follower]
        addr = (self.ports.host, self.ports.vessel_peer(follower))
        warned_version = 0
        while True:
            await wanted.wait()
            wanted.clear()
            version, items = self._route_version, self._route_items
            queue: asyncio.Queue = asyncio.Queue()
            self._route_replies[follower] = queue
            try:
                await upload_items(items, send=lambda msg: self._peer_reply(msg, addr),
                                   receive=lambda timeout_s: self._next_route_reply(queue, timeout_s),
                                   target_system=follower, target_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
                                   timeout_s=ROUTE_TIMEOUT_S, retries=ROUTE_RETRIES)
            except (TransferRefused, TransferTimeout) as exc:
                why = "no answer"
                if isinstance(exc, TransferRefused):
                    entry = mavlink.enums["MAV_MISSION_RESULT"].get(exc.result)
                    why = entry.name if entry is not None else f"MAV_MISSION_RESULT {exc.result}"
                print(f"vessel {self.sysid}: route {version} not delivered to {follower}: {why}", file=sys.stderr)
                if warned_version != version:
                    warned_version = version
                    self.announce(mavlink.MAV_SEVERITY_WARNING, f"Route not delivered to {follower}: {why}"[:50])
                if isinstance(exc, TransferTimeout) and not wanted.is_set():
                    await asyncio.sleep(ROUTE_RETRY_S)
                    wanted.set()
            else:
                self._route_sent[follower] = version
                print(f"vessel {self.sysid}: route {version} ({len(items) - 1} points) delivered to {follower}",
                      file=sys.stderr, flush=True)
            finally:
                self._route_replies.pop(follower, None)

    async def _next_route_reply(self, queue: asyncio.Queue, timeout_s: float) -> mavlink.MAVLink_message:
        """The follower's next upload answer addressed to this vessel, within ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            while True:
                msg = await queue.get()
                if (msg.target_system in (0, self.sysid)
                        and msg.target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)
                        and msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION):
                    return msg

    def _commit_leader_route(self, mission: Mission) -> None:
        """A follower took the leader's route: it is the leader's, not this vessel's mission."""
        if self.pilot.follower is not None:
            self.pilot.follower.set_leader_route(mission.waypoints_xy_m)

    def _send_peer_state(self, nav: NavState) -> None:
        if self._peer is None:
            return
        if self._peer_next_s is not None and self._peer_next_s - 2 * telemetry.PEER_PERIOD_S <= nav.time_s < self._peer_next_s:
            return
        self._peer_next_s = nav.time_s + telemetry.PEER_PERIOD_S
        dests = [(self.ports.host, self.ports.vessel_peer(v.sysid)) for v in self.scenario.vessels if v.sysid != self.sysid]
        self._peer.send_to_all(global_position_int(nav, time_s=nav.time_s), dests)

    # ==========================================================================================
    # Ground-station link: telemetry
    # ==========================================================================================
    def _gcs_destinations(self) -> list[Address]:
        now = time.monotonic()
        for addr in [a for a, t in self._gcs_addrs.items() if now - t > GCS_ADDRESS_TTL_S]:
            del self._gcs_addrs[addr]
        dests = {(self.ports.host, self.ports.gcs_output)}
        dests.update(self._gcs_addrs)
        return sorted(dests)

    def broadcast(self, msg: mavlink.MAVLink_message) -> None:
        if self._gcs is not None:
            self._gcs.send_to_all(msg, self._gcs_destinations())

    def _reply(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        if self._gcs is not None:
            self._gcs.send(msg, addr)

    def announce(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (and a line on stderr)."""
        print(f"vessel {self.sysid}: {text}", file=sys.stderr, flush=True)
        self._statustext_id = self._statustext_id % 65535 + 1
        for msg in telemetry.statustext_chunks(severity, text, chunk_id=self._statustext_id):
            self.broadcast(msg)

    def _heartbeat_msg(self) -> mavlink.MAVLink_message:
        return telemetry.heartbeat(
            custom_mode=int(self.helm.mode), base_mode=base_mode_flags(mode=self.helm.mode, armed=self.helm.armed),
            system_status=system_status(armed=self.helm.armed, failsafe=self._fs_sim))

    def _send_heartbeat(self) -> None:
        self.broadcast(self._heartbeat_msg())

    def _mission_current_msg(self) -> mavlink.MAVLink_message:
        n = len(self.helm.waypoints_xy_m)
        if n == 0:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self.helm.mission_complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.helm.mode == Mode.AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED if self.helm.current_seq <= 1 else mavlink.MISSION_STATE_PAUSED
        return telemetry.mission_current(seq=self.helm.current_seq, total=n, state=state,
                                         in_auto=self.helm.mode == Mode.AUTO)

    def _stream_msg(self, name: str, time_s: float) -> mavlink.MAVLink_message | None:
        nav = self.nav
        if name == "HEARTBEAT":
            return self._heartbeat_msg()
        if name == "SYS_STATUS":
            return telemetry.sys_status(nav_healthy=self.sim_live)
        if name == "MISSION_CURRENT":
            return self._mission_current_msg()
        if name == "HOME_POSITION":
            return self._home_position_msg()
        if name == "AUTOPILOT_VERSION":
            return telemetry.autopilot_version(sysid=self.sysid)
        if name == "SLOT_ERR":
            error = self.pilot.slot_error_m
            return None if error is None else telemetry.named_value_float(
                name=telemetry.SLOT_ERROR_NAME, value=error, time_s=time_s)
        if nav is None:
            return None
        if name == "GLOBAL_POSITION_INT":
            return global_position_int(nav, time_s=time_s)
        if name == "ATTITUDE":
            return telemetry.attitude(nav, time_s=time_s)
        if name == "VFR_HUD":
            return telemetry.vfr_hud(nav, throttle=self._throttle)
        return None

    def _send_due_telemetry(self, time_s: float) -> None:
        due = self._schedule.due(time_s)
        if not due:
            return
        dests = self._gcs_destinations()
        assert self._gcs is not None
        for name in due:
            msg = self._stream_msg(name, time_s)
            if msg is not None:
                self._gcs.send_to_all(msg, dests)

    def _home_position_msg(self) -> mavlink.MAVLink_message:
        lat, lon = self.chart.latlon_of(self.helm.home_xy_m)
        return telemetry.home_position(lat_deg=lat, lon_deg=lon, xy_m=self.helm.home_xy_m, time_s=self.vessel_time_s)

    def _home_item(self):
        lat, lon = self.chart.latlon_of(self.helm.home_xy_m)
        return home_item(lat_deg=lat, lon_deg=lon)

    def _handle_events(self, events: tuple[HelmEvent, ...]) -> None:
        for event in events:
            if event.kind == "reached":
                self.broadcast(mavlink.MAVLink_mission_item_reached_message(event.seq))
                self.announce(mavlink.MAV_SEVERITY_INFO, event.text)
                self.broadcast(self._mission_current_msg())
            elif event.kind == "mode":
                self._send_heartbeat()
                self._send_sim_heartbeat()
            else:
                self.announce(event.severity, event.text)
        request = self.helm.take_plan_request()
        if request is not None:
            self._plan_queue.put_nowait(request)

    # ==========================================================================================
    # Ground-station link: protocols
    # ==========================================================================================
    def _on_gcs_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        now = time.monotonic()
        self._gcs_addrs[addr] = now
        self._gcs_heard_wall_s = now
        if self._fs_gcs:
            self._fs_gcs = False
            self.announce(mavlink.MAV_SEVERITY_INFO, "Ground station regained")
        client = Client(addr=addr, sysid=msg.get_srcSystem(), compid=msg.get_srcComponent())
        if self.missions.handle(msg, client, now):
            return
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, client)
        elif mtype == "SET_MODE":
            if msg.target_system == self.sysid:
                result = self._set_mode(msg.base_mode, msg.custom_mode)
                self._reply(mavlink.MAVLink_command_ack_message(mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                                client.sysid, client.compid), addr)
        elif mtype == "MISSION_SET_CURRENT":
            if msg.target_system in (0, self.sysid):
                self._set_current(msg.seq)
        elif mtype == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for i in range(len(PARAM_TABLE)):
                    self._reply(self._param_value_msg(PARAM_TABLE[i].name), addr)
        elif mtype == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                name = self._param_name(msg.param_index, msg.param_id)
                if name is not None:
                    self._reply(self._param_value_msg(name), addr)
        elif mtype == "PARAM_SET":
            if self._for_me(msg):
                self._param_set(msg, addr)
        # HEARTBEAT, REQUEST_DATA_STREAM (streams are fixed), FILE_TRANSFER_PROTOCOL (MAVProxy
        # falls back to PARAM_REQUEST_LIST) and anything else: heard, nothing to answer.

    def _for_me(self, msg: mavlink.MAVLink_message) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)

    # -- commands ------------------------------------------------------------------------------
    def _on_command(self, msg: mavlink.MAVLink_message, client: Client) -> None:
        if not self._for_me(msg):
            return
        command = int(msg.command)
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        handler = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p: self._set_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.RTL),
            mavlink.MAV_CMD_REQUEST_MESSAGE: lambda p: self._cmd_request_message(p, client),
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda p: mavlink.MAV_RESULT_ACCEPTED,
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda p: self._cmd_send_after(client, self._home_position_msg()),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p: self._cmd_send_after(
                client, telemetry.autopilot_version(sysid=self.sysid)),
        }.get(command)
        result = mavlink.MAV_RESULT_UNSUPPORTED if handler is None else handler(p)
        self._reply(mavlink.MAVLink_command_ack_message(command, result, 0, 0, client.sysid, client.compid), client.addr)
        follow_up, self._follow_up = self._follow_up, None
        if follow_up is not None:
            self._reply(follow_up, client.addr)

    def _cmd_send_after(self, client: Client, msg: mavlink.MAVLink_message) -> int:
        """Accept, and send ``msg`` right after the COMMAND_ACK."""
        self._follow_up = msg
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p, client: Client) -> int:
        msg_id = _as_int(p[0])
        names = {0: "HEARTBEAT", 1: "SYS_STATUS", 33: "GLOBAL_POSITION_INT", 30: "ATTITUDE", 74: "VFR_HUD",
                 42: "MISSION_CURRENT", 242: "HOME_POSITION", 148: "AUTOPILOT_VERSION"}
        name = names.get(msg_id) if msg_id is not None else None
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        msg = self._stream_msg(name, self.vessel_time_s)
        if msg is None:
            return mavlink.MAV_RESULT_DENIED  # no position yet
        return self._cmd_send_after(client, msg)

    def _cmd_arm(self, p) -> int:
        arm = _as_int(p[0])
        if arm not in (0, 1):
            return mavlink.MAV_RESULT_DENIED
        if arm == 0:
            if self.helm.armed:
                self.helm.set_armed(False)
                self.announce(mavlink.MAV_SEVERITY_INFO, "Disarmed")
                self._send_heartbeat()
            return mavlink.MAV_RESULT_ACCEPTED
        if self.helm.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        forced = _finite(p[1]) and p[1] == FORCE_ARM_MAGIC
        if not forced and not self.sim_live:
            self.announce(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: no position (no simulator state)")
            return mavlink.MAV_RESULT_FAILED
        self.helm.set_armed(True)
        self.announce(mavlink.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if forced else ""))
        self._send_heartbeat()
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, p) -> int:
        base, custom = _as_int(p[0]), _as_int(p[1])
        if base is None or custom is None:
            return mavlink.MAV_RESULT_DENIED
        return self._set_mode(base, custom)

    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.announce(mavlink.MAV_SEVERITY_WARNING, "Set mode refused: only custom (Rover) modes")
            return mavlink.MAV_RESULT_UNSUPPORTED
        try:
            mode = Mode(custom_mode)
        except ValueError:
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"Set mode refused: {mode_name(custom_mode)} unsupported")
            return mavlink.MAV_RESULT_DENIED
        reason = self.helm.set_mode(mode)
        if reason is not None:
            self.announce(mavlink.MAV_SEVERITY_WARNING, reason)
            return mavlink.MAV_RESULT_DENIED
        if mode == Mode.FOLLOW and self.pilot.follower is None:
            self.announce(mavlink.MAV_SEVERITY_NOTICE, "FOLLOW: the leader follows nobody: keeping station")
        self._handle_events(self.helm_events())
        self._send_heartbeat()
        self._send_sim_heartbeat()
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_mission_start(self, p) -> int:
        if not self.helm.waypoints_xy_m:
            self.announce(mavlink.MAV_SEVERITY_WARNING, "Mission start refused: no mission")
            return mavlink.MAV_RESULT_DENIED
        first = _as_int(p[0]) or 0
        if 1 <= first <= len(self.helm.waypoints_xy_m) and first != self.helm.current_seq:
            self.helm.set_current(first)
        if self.helm.mission_complete:
            self.helm.set_current(1)
        return self._set_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.AUTO)

    def _cmd_set_current(self, p) -> int:
        seq = _as_int(p[0])
        if seq is None:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED if self._set_current(seq) else mavlink.MAV_RESULT_DENIED

    def _set_current(self, seq: int) -> bool:
        seq = max(1, seq)  # item 0 is home, not a target: start from item 1
        reason = self.helm.set_current(seq)
        if reason is not None:
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"Set current refused: {reason}")
            return False
        self._handle_events(self.helm_events())
        self.broadcast(self._mission_current_msg())
        return True

    # -- parameters -----------------------------------------------------------------------------
    def _param_name(self, index: int, param_id: str) -> str | None:
        if index >= 0:
            return PARAM_TABLE[index].name if index < len(PARAM_TABLE) else None
        return param_id if param_id in PARAM_SPECS else None

    def _param_value_msg(self, name: str) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), float(self.params[name]),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(PARAM_TABLE),
                                                   self.params.index_of(name))

    def _param_set(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        name = msg.param_id
        if name not in PARAM_SPECS:
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name[:16]}: no such parameter")
            return
        try:
            new = self.params.with_values({name: float(msg.param_value)})
        except ParamError as exc:
            self._reply(self._param_value_msg(name), addr)  # the value in force, unchanged
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET refused: {exc}")
            return
        overrides = dict(self.param_overrides, **{name: new[name]})
        try:
            self.state.save_params(overrides)
        except OSError as exc:
            self._reply(self._param_value_msg(name), addr)
            self.announce(mavlink.MAV_SEVERITY_ERROR, f"PARAM_SET {name}: not saved ({exc.strerror})")
            return
        self.param_overrides, self.params = overrides, new
        self.pilot.set_params(new)
        self.broadcast(self._param_value_msg(name))
        if addr not in self._gcs_destinations():
            self._reply(self._param_value_msg(name), addr)

    # -- missions ------------------------------------------------------------------------------
    def _commit_mission(self, mission: Mission) -> None:
        """Persist first (OSError refuses the upload), then put in force."""
        self.state.save_mission(mission.to_items_json())
        self.helm.set_mission(mission.waypoints_xy_m)
        self._handle_events(self.helm_events())
        self.broadcast(self._mission_current_msg())


def plan_route(chart, request: PlanRequest, *, method: str, safety_distance_m: float | None) -> list[tuple[float, float]]:
    """Plan with the project's planner (runs in a worker thread): the route's vertices, local
    metres, from ``request.start_xy_m`` through its waypoints; the request's own safety distance
    (a re-plan's) if it has one, else ``safety_distance_m``."""
    from autopilot.navigation.planner import plan_mission_route

    if request.safety_distance_m is not None:
        safety_distance_m = request.safety_distance_m

    route = plan_mission_route(chart, start_xy_m=request.start_xy_m, waypoints_xy_m=list(request.waypoints_xy_m),
                               method=method, safety_distance_m=safety_distance_m)
    return [(float(x), float(y)) for x, y in route.waypoints_xy_m]


async def run_vessel(options: VesselOptions) -> int:
    return await VesselProcess(options).run()
