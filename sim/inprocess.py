"""The fleet in one process: the real vessel core of every vessel, the simulator's world and the
ground station's part of ``fleetpilot run``, in lockstep, every message as MAVLink bytes.

The in-process twin of :mod:`sim.lockstep` plus :func:`autopilot.ground.launcher.fly_scenario`.
**This is the one module of** ``sim`` **that links the onboard vessel**
(:class:`autopilot.vessel.core.VesselCore`, one per vessel of the scenario) in place of the
vessel processes, and the ground side's mission file, report and ground-station receive path in
place of the launcher; the rest of ``sim`` uses only the wire, state and foundation modules
(:mod:`sim`). Tests and benchmarks use it to fly many scenarios quickly with the code the
processes run; the processes over UDP remain the reference (tests/test_inprocess.py compares
the two).

Every message is encoded to a MAVLink 2 frame by its sender's own pymavlink ``MAVLink`` object
(its sysid, compid and sequence number, as each endpoint of a process has) and decoded by the
receiver with :func:`autopilot.mavlink.link.decode_datagram`, as :class:`MavEndpoint` does; a
frame that does not decode is an error (:class:`InProcessError`), never dropped. Addresses are
those of ``FleetPorts()`` (nothing is bound): a core sees the simulator at ``sim_hil``, the
ground station at ``gcs_output`` and a peer at its ``vessel_peer`` port, and may reply to them.

The clock: ``now`` passed to the cores is a fake monotonic clock equal to simulation time, so
the wall-clock timeouts of a vessel (failsafes, protocol retries, the ground station's
heartbeat at 1 Hz) behave as in a real run at real time. Timers fire at step granularity (a
core's :meth:`~VesselCore.next_timer` is looked at before each step's frames).

Start (t = 0): every core's :meth:`~VesselCore.start`, then the frames of t = 0 (the vessels
learn where they are), then the ground station's part as the launcher does it: a HEARTBEAT to
every vessel (then every ``heartbeat_period_s``), the scenario's mission
(:func:`autopilot.ground.missionfile.scenario_mission` -> ``to_wire``) uploaded to the leader over
the ground-station link with the mission protocol
(:class:`autopilot.mavlink.mission_client.MissionUpload`), every vessel armed, the leader AUTO
and MISSION_START, the followers FOLLOW, each a COMMAND_LONG as
:meth:`autopilot.ground.station.GroundStation.command` sends it and answered by an ACCEPTED
COMMAND_ACK (anything else raises :class:`InProcessError`). In a real run the same happens a few
seconds of simulation time later (the processes start, the fleet steps meanwhile); compare times
from the leader's "Planning" STATUSTEXT (:attr:`FleetRun.start_s`).

Every vessel-to-vessel message goes over the radio (:class:`sim.radio.Radio`, the scenario's
``[radio]``; without it the ideal link), as in a SITL fleet, where it rides the simulator link:
a vessel's ``Link.PEER`` transmit (``To.FLEET``, ``PeerId`` or a reply to a peer's address
alike) is one :meth:`~sim.radio.Radio.transmit` of its frame (encoded and, with a key, signed
once by that vessel's peer endpoint), stamped with the world time of the step it was sent in;
a message for one vessel (its ``target_system``) reaches every vessel in range, and the cores
keep what is theirs. The simulator overhears the leader's formation shape among them
(:func:`sim.formation_shape.overhear_shape`), as the lockstep does. What the radio delivers is handed to the receiver's core as ``Link.PEER``
from the simulator's address. The ideal link delivers at the next step whatever was sent in
this one (so a peer's state of t_k reaches the others with the frames of t_{k+1}, and each
message of the route's mission protocol takes a step).

Each step k, at t_k = k * step_s (as :mod:`sim.lockstep`):

1. the radio runs to t_k (:meth:`~sim.radio.Radio.step`, with the vessels' positions at t_k):
   what arrives by t_k, per vessel;
2. every core whose timer is due gets :meth:`~VesselCore.handle_timer`, and the ground station
   its heartbeat if due;
3. each vessel, in the scenario's order, gets the radio's deliveries of step 1 (``Link.PEER``,
   in arrival order), then OBSTACLE_DISTANCE and HIL_STATE_QUATERNION at t_k (framed from
   :mod:`autopilot.mavlink.hil`'s ``*_args`` in one datagram, as the simulator sends them), on
   ``Link.SIM``; the HIL_ACTUATOR_CONTROLS with the same ``time_usec`` it answers (first, in the
   same output: the lockstep) are its controls; no answer raises;
4. the instant's collisions and clearances are checked and its trajectory rows recorded;
5. everything else the cores sent is delivered, until nobody has anything more to send:
   ground-station traffic to the ground station (its own receive path:
   :class:`autopilot.ground.station.GroundStation`, which keeps each vessel's telemetry and
   reassembles its STATUSTEXTs) and the ground station's to the vessels, at once; heartbeats to
   the simulator (the trajectory's mode column); peer messages go on the radio (delivered from
   step 1 of a later step on); a planning job is run at once, synchronously (planning costs no
   simulation time), and its route (or the exception it raised) handed back with
   :meth:`~VesselCore.plan_finished`;
6. the run ends when the leader's mission is complete and it holds (as the ground station sees
   it: :func:`autopilot.ground.station.mission_complete`), or at the time limit; else the world
   is integrated to t_{k+1}.

:func:`fly` returns a :class:`FleetRun` (per-vessel tracks, the STATUSTEXT events, collisions,
separation and clearance extremes, completion, the leader's planned routes) and, given
``out_dir``, writes what ``fleetpilot run`` writes: ``trajectory.csv`` (:class:`sim.world.TrajectoryWriter`),
``sim-events.jsonl``, ``sim-summary.json`` (the radio's :meth:`~sim.radio.Radio.stats` as
``radio``), ``gcs-events.jsonl`` and ``metrics.json`` (and with ``plots`` the two pictures) by
:func:`autopilot.ground.report.write_report`, plus ``fleet.log`` (the cores' log lines,
``vessel N: ...``).
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.launcher import EventRecorder
from autopilot.ground.missionfile import scenario_mission, to_wire
from autopilot.ground.report import (
    GCS_EVENTS_FILE, SIM_EVENTS_FILE, SIM_SUMMARY_FILE, TRAJECTORY_FILE, Episode, Track, avoidance_episodes,
    formation_converged_s, virtual_obstacles, write_report,
)
from autopilot.ground.station import GcsParams, GroundStation, mission_complete
from autopilot.ground.vessel_telemetry import VESSEL_COMPID, StatusEvent
from autopilot.mavlink.hil import decode_actuators, hil_state_args, obstacle_distance_args, time_usec_of
from autopilot.mavlink.codec import decode_datagram, frame_of
from autopilot.mavlink.signing import SigningMAVLink, apply_signing, wall_clock_setup
from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_client import UPLOAD_REPLIES, MissionUpload
from autopilot.mavlink.modes import Mode, mode_name
from autopilot.ports import FleetPorts
from autopilot.scenario import Scenario
from autopilot.vessel.core import CoreOutput, Link, PeerId, PlanJob, To, VesselCore
from autopilot.vessel.persist import MemoryStore
from autopilot.vessel.link_signing import LINK_IDS
from autopilot.vessel.params import params_for_vessel, slot_land_safe_m
from sim.lockstep import SIM_COMPID, SIM_SYSID
from sim.formation_shape import overhear_shape
from sim.radio import Radio
from sim.world import EventLog, TrajectoryWriter, World

#: Where the cores see the other ends of their links (names only: nothing is bound).
PORTS = FleetPorts()
SIM_ADDR: Address = (PORTS.host, PORTS.sim_hil)
GCS_ADDR: Address = (PORTS.host, PORTS.gcs_output)
FLEET_LOG_FILE = "fleet.log"


class InProcessError(Exception):
    """The in-process fleet cannot go on: a frame that does not decode, a vessel that breaks the
    lockstep, a destination nobody has, a ground-station step refused or unanswered."""


# ------------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class MemoryStore:
    """A vessel's state directory in memory (the core's ``store``): starts with ``params`` as
    stored PARAM_SET values (how :func:`fly` passes parameter overrides) and no mission."""

    params: dict[str, float] = field(default_factory=dict)
    mission: list[dict[str, Any]] | None = None
    flight: dict[str, Any] | None = None

    def load_params(self) -> dict[str, float]:
        return dict(self.params)

    def save_params(self, overrides: Mapping[str, float]) -> None:
        self.params = dict(overrides)

    def load_mission(self) -> list[dict[str, Any]] | None:
        return None if self.mission is None else list(self.mission)

    def save_mission(self, items: list[dict[str, Any]]) -> None:
        self.mission = list(items)

    def load_flight(self) -> dict[str, Any] | None:
        return None if self.flight is None else dict(self.flight)

    def save_flight(self, record: Mapping[str, Any]) -> None:
        self.flight = dict(record)


# ------------------------------------------------------------------------------------------------
# The wire
# ------------------------------------------------------------------------------------------------
class _Sender:
    """One endpoint's encoder (its own sysid, compid and sequence number, MAVLink 2) and, for
    what reaches that endpoint, its decoder's signing state: with ``signing_key`` it signs with
    its ``link_id`` and takes only what is signed with the key, as a MavEndpoint does."""

    def __init__(self, sysid: int, compid: int, *, signing_key: bytes | None = None, link_id: int = 0) -> None:
        self.mav = SigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
        apply_signing(self.mav, wall_clock_setup(signing_key, link_id=link_id))

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        """``msg``'s frame with the next sequence number (as MavEndpoint's send does)."""
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(data)

    def frames_of_args(self, items: list[tuple[type, tuple | list]]) -> bytes:
        """One datagram of messages given as (class, constructor arguments) (the simulator's)."""
        frames = []
        for msgtype, args in items:
            frames.append(frame_of(self.mav, msgtype, args))
            self.mav.seq = (self.mav.seq + 1) % 256
        return b"".join(frames)


def _decode(data: bytes, where: str, at: _Sender) -> list[mavlink.MAVLink_message]:
    """The messages of ``data`` as the endpoint ``at`` decodes them (its key, its streams)."""
    msgs = decode_datagram(data, at.mav)
    if not msgs:
        raise InProcessError(f"{where}: a datagram that does not decode as MAVLink ({len(data)} bytes)")
    return msgs


@dataclass(frozen=True, slots=True)
class _Delivery:
    """A datagram on its way, on ``link``: to a core (``to_sysid``), else to the simulator
    (``Link.SIM``) or the ground station (``Link.GCS``); ``from_sysid`` None is the ground
    station; ``source`` the sender's address as the receiver sees it."""

    link: Link
    to_sysid: int | None
    from_sysid: int | None
    data: bytes
    source: Address


# ------------------------------------------------------------------------------------------------
# The result
# ------------------------------------------------------------------------------------------------
def mission_start_s(events: list[Mapping[str, Any]], *, leader: int) -> float | None:
    """When the leader's mission started, s: the time of its first "Planning" STATUSTEXT among
    ``events`` (gcs-events.jsonl's dicts). Times of a real run are compared from here (as
    benchmarks/bench_step.py does): its start depends on how fast the processes came up."""
    return next((float(e["t_s"]) for e in events
                 if e["sysid"] == leader and e["text"].startswith("Planning") and e["t_s"] is not None), None)


@dataclass(kw_only=True)
class FleetRun:
    """What an in-process flight gave: per-vessel tracks (:class:`autopilot.ground.report.Track`,
    every ``record_interval_s``), the ground station's STATUSTEXT events (``{sysid, t_s,
    severity, text}`` in arrival order, ``t_s`` the vessel's clock as gcs-events.jsonl has it),
    the world's collisions and extremes, completion, the leader's planned routes ``(t_s,
    route_xy_m)``, the cores' log lines, and the metrics when outputs were written."""

    scenario: Scenario
    tracks: dict[int, Track]
    events: list[dict[str, Any]]
    collisions: list
    min_vessel_separation_m: float
    min_obstacle_clearance_m: float
    completed: bool
    reason: str
    end_s: float
    wall_time_s: float
    routes: list[tuple[float, tuple[tuple[float, float], ...]]] = field(default_factory=list)
    log_lines: list[str] = field(default_factory=list)
    #: per vessel, controls stamped with another step's time (a failsafe's neutral ones): dropped
    wrong_time_controls: dict[int, int] = field(default_factory=dict)
    metrics: dict[str, Any] | None = None
    #: least land clearance from a hull's edge, m (0: aground; inf: no land)
    min_land_clearance_m: float = math.inf

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.end_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    @property
    def episodes(self) -> list[Episode]:
        return avoidance_episodes(self.events, end_s=self.end_s)

    @property
    def virtual_obstacles(self) -> list[dict[str, Any]]:
        return virtual_obstacles(self.events)

    @property
    def converged_s(self) -> float | None:
        return formation_converged_s(self.tracks, followers=[v.sysid for v in self.scenario.followers],
                                     tolerance_m=self.scenario.formation.tolerance_m, episodes=self.episodes)

    @property
    def start_s(self) -> float | None:
        """When the leader's mission started (:func:`mission_start_s`)."""
        return mission_start_s(self.events, leader=self.scenario.leader.sysid)

    def final_errors_m(self) -> dict[int, float]:
        """Each follower's last recorded slot error, m."""
        return {s: float(t.slot_error_m[-1]) for s, t in self.tracks.items() if s != self.scenario.leader.sysid}

    def texts(self, sysid: int | None = None, prefix: str = "") -> list[tuple[float, str]]:
        """``(t_s, text)`` of the STATUSTEXTs of ``sysid`` (all vessels: None) starting with ``prefix``."""
        return [(e["t_s"], e["text"]) for e in self.events
                if (sysid is None or e["sysid"] == sysid) and e["text"].startswith(prefix)]

    def summary(self) -> str:
        """One paragraph for people: convergence, avoidance episodes, virtual obstacles, extremes."""
        eps = ", ".join(f"{e.sysid}: {e.start_s / 60:.1f}-{e.end_s / 60:.1f} min" for e in self.episodes) or "none"
        vos = ", ".join(f"{v['sysid']}@{v['t_s'] / 60:.1f} min" for v in self.virtual_obstacles) or "none"
        conv = self.converged_s
        finals = ", ".join(f"{s}: {e:.1f}" for s, e in self.final_errors_m().items())
        return (f"{self.scenario.name}: completed={self.completed} ({self.reason}) at {self.end_s / 60:.1f} min; "
                f"converged {'never' if conv is None else f'{conv / 60:.2f} min'}; final errors m {finals}; "
                f"avoidance {eps}; virtual obstacles {vos}; collisions {len(self.collisions)}; min separation "
                f"{self.min_vessel_separation_m:.1f} m; min obstacle clearance {self.min_obstacle_clearance_m:.1f} m; "
                f"routes planned {len(self.routes)}; {self.realtime_factor:.0f}x real time")


# ------------------------------------------------------------------------------------------------
# The ground station's part
# ------------------------------------------------------------------------------------------------
class GroundSide:
    """The ground station's part of ``fleetpilot run`` (:func:`autopilot.ground.launcher.fly_scenario`)
    in the in-process fleet: its HEARTBEAT every ``heartbeat_period_s``, the start (the mission to
    the leader with :class:`MissionUpload`, every vessel armed, the leader AUTO and MISSION_START,
    the followers FOLLOW, as COMMAND_LONGs), and what the vessels send it, through the ground
    station's own receive path (:class:`GroundStation`: each vessel's telemetry, the STATUSTEXTs
    joined from their chunks, stamped with the vessel's latest ``time_boot_ms``) into
    :attr:`events` and, if given, gcs-events.jsonl (the launcher's :class:`EventRecorder`).

    ``send(sysid, frame)`` puts a frame on its way to a vessel's ground-station link;
    ``settle()`` delivers until nobody has anything more to send (the vessels answer at once, so
    each of the start's steps is answered, or refused, when it returns)."""

    def __init__(self, scenario: Scenario, *, params: GcsParams, send: Callable[[int, bytes], None],
                 settle: Callable[[], None], signing_key: bytes | None = None) -> None:
        self.scenario, self.params = scenario, params
        self.leader = scenario.leader.sysid
        self._send, self._settle = send, settle
        self._sender = _Sender(params.sysid, params.compid, signing_key=signing_key)
        self.station = GroundStation(params=params, vessel_addrs={v.sysid: (PORTS.host, PORTS.vessel_gcs(v.sysid))
                                                                  for v in scenario.vessels},
                                     tlog_dir=None, on_event=self._on_event)
        self.events: list[dict[str, Any]] = []
        self.recorder: EventRecorder | None = None
        #: the open transaction: (sysid, message types, inbox)
        self._subscription: tuple[int, frozenset[str], list[mavlink.MAVLink_message]] | None = None
        self._upload: MissionUpload | None = None
        self._next_heartbeat_s: float | None = None
        self._last_seq = len(scenario.mission.waypoints_xy_m)

    @property
    def mission_complete(self) -> bool:
        """The leader reached its last waypoint and holds, as the ground station sees it."""
        return mission_complete(self.station.vessels.get(self.leader), last_seq=self._last_seq)

    def handle_timer(self, now: float) -> None:
        """The HEARTBEAT (MAV_TYPE_GCS) to every vessel when due, encoded once; an upload's re-send."""
        if self._next_heartbeat_s is None or now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + self.params.heartbeat_period_s
            frame = self._sender.frame(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
            for v in self.scenario.vessels:
                self._send(v.sysid, frame)
        if self._upload is not None:
            due = self._upload.next_timer()
            if due is not None and due <= now:
                self._to(self.leader, *self._upload.handle_timer(now))

    def receive(self, frame: bytes, source: Address) -> None:
        for msg in _decode(frame, f"{source} to the ground station", self._sender):
            self.station._handle(msg, source)  # its endpoint's message callback: the receive path
            sub = self._subscription
            if sub is not None and msg.get_srcSystem() == sub[0] and msg.get_type() in sub[1]:
                target = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
                if target[0] in (0, self.params.sysid) and target[1] in (0, self.params.compid):
                    sub[2].append(msg)

    def start_mission(self, now: float) -> None:
        """The launcher's start; raises :class:`InProcessError` when a step is refused or unanswered."""
        for v in self.scenario.vessels:
            known = self.station.vessels.get(v.sysid)
            if known is None or known.lat_deg is None:
                raise InProcessError(f"vessel {v.sysid} reports no heartbeat or position after the frames of t = 0")
        self._upload_mission(now)
        for v in self.scenario.vessels:
            self._command(v.sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self._command(self.leader, mavlink.MAV_CMD_DO_SET_MODE, custom, Mode.AUTO)
        for v in self.scenario.followers:
            self._command(v.sysid, mavlink.MAV_CMD_DO_SET_MODE, custom, Mode.FOLLOW)
        self._command(self.leader, mavlink.MAV_CMD_MISSION_START)

    def _to(self, sysid: int, *msgs: mavlink.MAVLink_message) -> None:
        for msg in msgs:
            self._send(sysid, self._sender.frame(msg))

    def _on_event(self, event: StatusEvent) -> None:
        self.events.append({"sysid": event.sysid, "t_s": event.time_s, "severity": event.severity_name,
                            "text": event.text})
        if self.recorder is not None:
            self.recorder(event)

    def _upload_mission(self, now: float) -> None:
        p = self.params
        items = [to_wire(item) for item in scenario_mission(self.scenario)]
        upload = self._upload = MissionUpload(items, target_system=self.leader, target_component=VESSEL_COMPID,
                                              timeout_s=p.mission_timeout_s, retries=p.mission_retries)
        inbox: list[mavlink.MAVLink_message] = []
        self._subscription = (self.leader, frozenset(UPLOAD_REPLIES), inbox)
        try:
            self._to(self.leader, *upload.start(now))
            while True:
                self._settle()
                if not inbox:
                    break
                replies, inbox[:] = list(inbox), []
                for msg in replies:
                    self._to(self.leader, *upload.receive(msg, now))
        finally:
            self._subscription = None
        if not upload.done:
            raise InProcessError(f"vessel {self.leader}: the mission upload stopped unanswered")
        if upload.error is not None:
            raise InProcessError(f"vessel {self.leader} refused the mission: {upload.error}")
        self._upload = None

    def _command(self, sysid: int, command: int, *params: float) -> None:
        """COMMAND_LONG as the ground station sends it; its COMMAND_ACK must come, ACCEPTED."""
        values = [float(v) for v in params] + [0.0] * (7 - len(params))
        inbox: list[mavlink.MAVLink_message] = []
        self._subscription = (sysid, frozenset({"COMMAND_ACK"}), inbox)
        try:
            self._to(sysid, mavlink.MAVLink_command_long_message(sysid, VESSEL_COMPID, command, 0, *values))
            self._settle()
        finally:
            self._subscription = None
        name = mavlink.enums["MAV_CMD"][command].name
        acks = [m for m in inbox if m.command == command]
        if not acks:
            raise InProcessError(f"vessel {sysid}: no COMMAND_ACK for {name}")
        if acks[0].result != mavlink.MAV_RESULT_ACCEPTED:
            raise InProcessError(f"vessel {sysid} refused {name}: {mavlink.enums['MAV_RESULT'][acks[0].result].name}")


# ------------------------------------------------------------------------------------------------
# The fleet
# ------------------------------------------------------------------------------------------------
class InProcessFleet:
    """The world, one :class:`VesselCore` per vessel and the ground station's part, stepped in
    lockstep (see the module's docstring). Use :meth:`run` once."""

    def __init__(self, scenario: Scenario, *, params: Mapping[str, float] | None = None,
                 record_interval_s: float = 1.0, gcs_params: GcsParams = GcsParams(),
                 signing_key: bytes | None = None) -> None:
        # a bad name or value: ParamError now, not a warning later
        in_force = params_for_vessel(scenario, overrides=params)
        self.scenario = scenario
        self.world = World(scenario, slot_land_safe_m=slot_land_safe_m(in_force))
        self.sysids = self.world.sysids
        self.leader = scenario.leader.sysid
        self.cores = {s: VesselCore(scenario=scenario, sysid=s, store=MemoryStore(params=dict(params or {})),
                                    ground_stations=(GCS_ADDR,)) for s in self.sysids}
        #: each vessel's three endpoints' encoders (signed: each link its own id, as the
        #: process's), and the simulator's
        self._senders = {(s, link): _Sender(s, mavlink.MAV_COMP_ID_AUTOPILOT1, signing_key=signing_key,
                                            link_id=LINK_IDS[link]) for s in self.sysids for link in Link}
        self._sim = _Sender(SIM_SYSID, SIM_COMPID, signing_key=signing_key)
        #: every vessel-to-vessel message goes over the radio (the scenario's [radio]; none: ideal)
        self.radio = Radio(scenario.radio, sysids=self.sysids)
        self._radio_in: dict[int, list[bytes]] = {s: [] for s in self.sysids}
        self._peer_addrs = {s: (PORTS.host, PORTS.vessel_peer(s)) for s in self.sysids}
        self._peer_sysid_at = {a: s for s, a in self._peer_addrs.items()}
        self._gcs_addrs = {s: (PORTS.host, PORTS.vessel_gcs(s)) for s in self.sysids}
        #: a vessel's simulator link has an ephemeral port: any distinct one will do
        self._sim_source = {s: (PORTS.host, 40_000 + s) for s in self.sysids}
        #: controls outside the lockstep (stamped with another step's time), counted and dropped
        self.wrong_time_controls = {s: 0 for s in self.sysids}
        self._queue: deque[_Delivery] = deque()
        self._now = 0.0
        self._awaited_usec: int | None = None
        self.modes = {s: "UNKNOWN" for s in self.sysids}
        self.routes: list[tuple[float, tuple[tuple[float, float], ...]]] = []
        self.log_lines: list[str] = []
        self.ground = GroundSide(scenario, params=gcs_params, settle=self._deliver_all, signing_key=signing_key,
                                 send=lambda sysid, frame: self._queue.append(
                                     _Delivery(Link.GCS, sysid, None, frame, GCS_ADDR)))
        self._record_every_steps = max(1, round(record_interval_s / self.world.step_s))
        self._rows: dict[int, list[tuple]] = {s: [] for s in self.sysids}
        self._last_recorded_step = -1

    # -- running ------------------------------------------------------------------------------
    def run(self, *, duration_s: float | None = None, out_dir: Path | None = None, plots: bool = False) -> FleetRun:
        """Fly the scenario's mission to its end (or ``duration_s`` of simulation time, default
        the scenario's time limit); with ``out_dir``, write a run's outputs there."""
        wall0 = time.perf_counter()
        limit_s = self.scenario.mission.time_limit_s if duration_s is None else duration_s
        world = self.world
        trajectory = sim_events = None
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            trajectory = TrajectoryWriter(out_dir / TRAJECTORY_FILE)
            sim_events = EventLog(out_dir / SIM_EVENTS_FILE)
            sim_events.write({"kind": "start", "t_s": 0.0, "vessels": list(self.sysids), "in_process": True})
            self.ground.recorder = EventRecorder(out_dir / GCS_EVENTS_FILE)
        completed, reason = False, ""
        try:
            for c in world.initial_collisions():
                self._collision(c, sim_events)
            for s, core in self.cores.items():
                self._route(s, core.start(self._now))
            self._deliver_all()
            while True:
                t_s = world.time_s
                self._now = t_s
                self._radio_in = self.radio.step(t_s, world.positions_xy_m())
                self._timers()
                scans, navs = world.scan_ranges_m(), world.nav_states()
                self._send_frames(scans, navs)
                for c in world.check_contacts():
                    self._collision(c, sim_events)
                if world.steps % self._record_every_steps == 0:
                    self._record(navs, trajectory)
                self._deliver_all()
                if world.steps == 0:
                    self.ground.start_mission(self._now)
                if self.ground.mission_complete:
                    completed, reason = True, "mission complete: the leader reached its last waypoint"
                    break
                if t_s >= limit_s - 1e-9:
                    reason = f"time limit: {limit_s:g} s of simulation time passed"
                    break
                world.advance()
            if self._last_recorded_step != world.steps:
                self._record(world.nav_states(), trajectory)
            if sim_events is not None:
                sim_events.write({"kind": "stop", "t_s": round(world.time_s, 6), "by": "end"})
        finally:
            for writer in (trajectory, sim_events, self.ground.recorder):
                if writer is not None:
                    writer.close()
        wall_time_s = time.perf_counter() - wall0
        result = FleetRun(
            scenario=self.scenario, tracks=self._tracks(), events=self.ground.events, collisions=list(world.collisions),
            min_vessel_separation_m=world.min_vessel_separation_m,
            min_obstacle_clearance_m=world.min_obstacle_clearance_m, completed=completed, reason=reason,
            end_s=world.time_s, wall_time_s=wall_time_s, routes=self.routes, log_lines=self.log_lines,
            wrong_time_controls=dict(self.wrong_time_controls), min_land_clearance_m=world.min_land_clearance_m)
        if out_dir is not None:
            self._write_outputs(out_dir, result, plots=plots)
        return result

    def _write_outputs(self, out_dir: Path, result: FleetRun, *, plots: bool) -> None:
        world = self.world

        def finite(v: float) -> float | None:
            return round(v, 3) if math.isfinite(v) else None

        summary = {
            "scenario": self.scenario.name, "in_process": True, "steps": world.steps, "step_s": world.step_s,
            "sim_time_s": round(world.time_s, 6), "wall_time_s": round(result.wall_time_s, 3),
            "realtime_factor": round(result.realtime_factor, 3), "stopped_by": result.reason,
            "vessels": list(self.sysids),
            "counters": {"wrong_time_controls": {str(k): v for k, v in self.wrong_time_controls.items()},
                         "shape_refused": world.shape_refused},
            "collisions": [{"sysid": c.sysid, "with": c.with_, "t_s": round(c.t_s, 6)} for c in world.collisions],
            "min_obstacle_clearance_m": finite(world.min_obstacle_clearance_m),
            "min_vessel_separation_m": finite(world.min_vessel_separation_m),
            "min_land_clearance_m": finite(world.min_land_clearance_m),
            "record_interval_s": self._record_every_steps * world.step_s,
            "radio": self.radio.stats(),
        }
        (out_dir / SIM_SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        (out_dir / FLEET_LOG_FILE).write_text("".join(line + "\n" for line in self.log_lines), encoding="utf-8")
        result.metrics = write_report(scenario=self.scenario, out_dir=out_dir, completed=result.completed,
                                      wall_time_s=result.wall_time_s, plots=plots)

    # -- the simulator's side -------------------------------------------------------------------
    def _send_frames(self, scans: np.ndarray, navs) -> None:
        """Each vessel's OBSTACLE_DISTANCE and HIL_STATE_QUATERNION of this instant, in one
        datagram; its answer is taken at once (the lockstep), everything else it sent queued."""
        world, geo, range_m = self.world, self.world.geo, self.world.sensor.range_m
        self._awaited_usec = time_usec_of(world.time_s)
        for i, sysid in enumerate(self.sysids):
            nav = navs[sysid]
            data = self._sim.frames_of_args([
                (mavlink.MAVLink_obstacle_distance_message, obstacle_distance_args(
                    time_s=nav.time_s, distances_m=scans[i], max_range_m=range_m)),
                (mavlink.MAVLink_hil_state_quaternion_message, hil_state_args(
                    time_s=nav.time_s, xy_m=nav.xy_m, heading_rad=nav.heading_rad, vel_xy_mps=nav.vel_xy_mps,
                    yaw_rate_radps=nav.yaw_rate_radps, water_speed_mps=nav.water_speed_mps, geo=geo)),
            ])
            core = self.cores[sysid]
            self._hand_radio_deliveries(sysid)
            for msg in _decode(data, f"simulator to vessel {sysid}", self._senders[(sysid, Link.SIM)]):
                out = core.receive(Link.SIM, msg, SIM_ADDR, self._now)
                if msg.get_type() == "HIL_STATE_QUATERNION":
                    self._take_answer(sysid, out)
                self._route(sysid, out)

    def _hand_radio_deliveries(self, sysid: int) -> None:
        """What the radio delivered to the vessel by this step, as Link.PEER messages from the
        simulator's address (in a SITL fleet they come on the simulator link, before the frames)."""
        core, frames, self._radio_in[sysid] = self.cores[sysid], self._radio_in[sysid], []
        for data in frames:
            for msg in _decode(data, f"radio to vessel {sysid}", self._senders[(sysid, Link.PEER)]):
                self._route(sysid, core.receive(Link.PEER, msg, SIM_ADDR, self._now))

    def _take_answer(self, sysid: int, out: CoreOutput) -> None:
        """The lockstep: the first thing a vessel sends for a state is its HIL_ACTUATOR_CONTROLS
        of the same ``time_usec``, to the simulator; they are its controls from now."""
        first = out.transmits[0] if out.transmits else None
        if (first is None or first.link is not Link.SIM or first.to is not To.SIMULATOR
                or first.message.get_type() != "HIL_ACTUATOR_CONTROLS"):
            raise InProcessError(f"vessel {sysid} did not answer the state of t={self.world.time_s:.1f} s with "
                                 "HIL_ACTUATOR_CONTROLS first (the lockstep)")
        [msg] = _decode(self._senders[(sysid, Link.SIM)].frame(first.message), f"vessel {sysid} to the simulator",
                        self._sim)
        if msg.time_usec != self._awaited_usec:
            raise InProcessError(f"vessel {sysid} answered the state of time_usec {self._awaited_usec} with "
                                 f"controls of time_usec {msg.time_usec}")
        rudder, throttle = decode_actuators(msg)
        self.world.set_controls(sysid, rudder=rudder, throttle=throttle)
        del out.transmits[0]

    def _at_simulator(self, sysid: int, data: bytes) -> None:
        """What a vessel sends the simulator besides its answers: HEARTBEATs (its mode, for the
        trajectory), and controls outside the lockstep (a failsafe's neutral ones, stamped with
        an earlier step's time), which the simulator counts and drops as its lockstep does."""
        for msg in _decode(data, f"vessel {sysid} to the simulator", self._sim):
            mtype = msg.get_type()
            if mtype == "HEARTBEAT":
                if msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                    self.modes[sysid] = mode_name(msg.custom_mode)
            elif mtype == "HIL_ACTUATOR_CONTROLS":
                self.wrong_time_controls[sysid] += 1

    def _record(self, navs, trajectory: TrajectoryWriter | None) -> None:
        rows = self.world.trajectory_rows(self.modes, navs)
        for row in rows:
            self._rows[row[1]].append(row)
        if trajectory is not None:
            trajectory.write(rows)
        self._last_recorded_step = self.world.steps

    def _collision(self, c, sim_events: EventLog | None) -> None:
        if sim_events is not None:
            sim_events.write(c.as_event())

    def _tracks(self) -> dict[int, Track]:
        tracks = {}
        for s, rows in self._rows.items():
            a = np.array([[r[0], r[2], r[3], r[4], r[5], math.nan if r[6] is None else r[6], r[8], r[9]]
                          for r in rows], dtype=float).reshape(-1, 8)
            tracks[s] = Track(sysid=s, t_s=a[:, 0], xy_m=a[:, 1:3], course_deg=a[:, 3], speed_mps=a[:, 4],
                              slot_error_m=a[:, 5], modes=tuple(r[7] for r in rows), formation_scale=a[:, 6],
                              formation_column=a[:, 7])
        return tracks

    # -- the vessels' outputs -------------------------------------------------------------------
    def _route(self, sysid: int, out: CoreOutput) -> None:
        """Queue what a core sent, run its planning jobs, keep its log lines."""
        for line in out.log_lines:
            self.log_lines.append(f"vessel {sysid}: {line}")
        for tx in out.transmits:
            data = self._senders[(sysid, tx.link)].frame(tx.message)  # a broadcast: encoded once
            if tx.link is Link.SIM:
                if tx.to is not To.SIMULATOR and tx.to != SIM_ADDR:
                    raise InProcessError(f"vessel {sysid}: a simulator-link message to {tx.to!r}")
                self._queue.append(_Delivery(Link.SIM, None, sysid, data, self._sim_source[sysid]))
            elif tx.link is Link.GCS:
                if tx.to is not To.GROUND_STATIONS and tx.to != GCS_ADDR:
                    raise InProcessError(f"vessel {sysid}: a ground-station message to {tx.to!r}")
                self._queue.append(_Delivery(Link.GCS, None, sysid, data, self._gcs_addrs[sysid]))
            else:  # on the air: one transmission, whoever it is for (its target_system says)
                self._check_peer_target(sysid, tx.to)
                self.radio.transmit(sysid, data, t_s=self.world.time_s)
                overhear_shape(self.world, sysid, tx.message)  # the leader's formation shape: the ground truth's slots
        for job in out.plan_jobs:
            self._plan(sysid, job)

    def _check_peer_target(self, sysid: int, to) -> None:
        """A peer message goes to the fleet, a fleet-mate, or back to where a peer's came from
        (the simulator's address: the radio; a peer port)."""
        if to is To.FLEET or to == SIM_ADDR or to in self._peer_sysid_at:
            return
        if isinstance(to, PeerId):
            if to.sysid not in self.cores:
                raise InProcessError(f"vessel {sysid}: a peer message to system {to.sysid}, not in the fleet")
            return
        raise InProcessError(f"vessel {sysid}: a peer message to {to!r}, nobody's peer address")

    def _plan(self, sysid: int, job: PlanJob) -> None:
        """The planning job at once (in a process: a worker thread, while the fleet steps on)."""
        core = self.cores[sysid]
        try:
            route = job.run()
        except Exception as exc:  # handed back, as the process's worker thread hands it back
            self._route(sysid, core.plan_finished(job, route=None, error=exc, now=self._now))
            return
        if sysid == self.leader:
            self.routes.append((self.world.time_s, tuple((float(x), float(y)) for x, y in route)))
        self._route(sysid, core.plan_finished(job, route=route, error=None, now=self._now))

    def _deliver_all(self) -> None:
        """Deliver until nobody has anything more to send (the mission protocol's round trips
        included: in-process they take no simulation time)."""
        queue = self._queue
        while queue:
            d = queue.popleft()
            if d.to_sysid is not None:
                core = self.cores[d.to_sysid]
                for msg in _decode(d.data, f"{d.link.value} link to vessel {d.to_sysid}",
                                   self._senders[(d.to_sysid, d.link)]):
                    self._route(d.to_sysid, core.receive(d.link, msg, d.source, self._now))
            elif d.link is Link.SIM:
                self._at_simulator(d.from_sysid, d.data)
            else:
                self.ground.receive(d.data, d.source)

    def _timers(self) -> None:
        for s, core in self.cores.items():
            due = core.next_timer()
            if due is not None and due <= self._now:
                self._route(s, core.handle_timer(self._now))
        self.ground.handle_timer(self._now)
        self._deliver_all()


def fly(scenario: Scenario, *, duration_s: float | None = None, params: Mapping[str, float] | None = None,
        record_interval_s: float = 1.0, out_dir: Path | None = None, plots: bool = False,
        signing_key: bytes | None = None) -> FleetRun:
    """Fly the scenario's mission in one process as ``fleetpilot run`` flies it (see the
    module's docstring) until the leader completes it or ``duration_s`` (default: the scenario's
    time limit) of simulation time passes. ``params``: parameter values every vessel starts with
    (as stored PARAM_SETs); ``out_dir``: write the run's outputs there (``plots``: the pictures too);
    ``signing_key``: every link signed with it and every frame checked, as a signed fleet's."""
    fleet = InProcessFleet(scenario, params=params, record_interval_s=record_interval_s, signing_key=signing_key)
    return fleet.run(duration_s=duration_s, out_dir=out_dir, plots=plots)
