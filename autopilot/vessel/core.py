"""The vessel core: one vessel of the fleet as a MAVLink vehicle, without I/O.

In the manner of aioquic's ``QuicConnection`` and h11, :class:`VesselCore` takes what arrives
(:meth:`VesselCore.receive`: a message on one of its :class:`Link` s, with the sender's
address and the time), the passing of time (:meth:`VesselCore.handle_timer`, due at
:meth:`VesselCore.next_timer`) and finished route plans (:meth:`VesselCore.plan_finished`), and
returns a :class:`CoreOutput`: the messages to send per link and destination, in order, the
:class:`PlanJob` s to run off the event loop and lines for the log. It never touches a socket,
a thread, the clock or stdout; it reads and writes the vessel's state directory through the
injected ``store``. ``now`` is the host's monotonic clock in seconds (the asyncio adapter,
:mod:`autopilot.vessel.process`, passes ``time.monotonic()``; tests and an in-process fleet
their own clock).

What the vessel does, by link:

- **simulator** (HIL): every HIL_STATE_QUATERNION goes through the :class:`Pilot` and is
  answered, first in the same output, by exactly one HIL_ACTUATOR_CONTROLS with the same
  ``time_usec`` (the lockstep); a state with non-finite fields is counted
  (:attr:`VesselCore.invalid_states`) and answered with neutral controls. OBSTACLE_DISTANCE is
  the sensor's scan. Both pass :mod:`autopilot.vessel.sim_link`'s gate first (the simulator's
  identity, its learned address, plausible stamps): a frame it drops is counted, not answered,
  and the first drop of each kind is a STATUSTEXT. A HEARTBEAT goes to the simulator at start, at 1 Hz and on mode changes.
- **ground stations**: the mission protocol (:mod:`autopilot.vessel.missions`), commands
  (:mod:`autopilot.vessel.commands`), parameters (:mod:`autopilot.vessel.parameters`);
  telemetry and STATUSTEXT to every ground station (:mod:`autopilot.vessel.streams`).
- **peers**: the other vessels' GLOBAL_POSITION_INT into the :class:`PeerTable` (dated by the
  sender's ``time_boot_ms``, its vessel clock, with the receipt on this vessel's clock; from a sysid not in the scenario, from an address other than
  the one that peer's first message came from (:mod:`autopilot.vessel.peer_link`) or with bad
  fields counted in :attr:`VesselCore.invalid_peer_messages`; positions bounded by the table),
  this vessel's to the fleet at 5 Hz of simulation time; the leader's route to each follower (:mod:`autopilot.vessel.route_delivery`),
  in versions it announces; a message addressed to another vessel (a radio hears all in range) is
  not for this one; a follower relays the leader's traffic and every vessel takes relayed frames
  as heard from their origin (:mod:`autopilot.vessel.relay`, TUNNEL; no address check for them);
  the leader's formation shape (NAMED_VALUE_FLOAT ``FORM_SCL``/``FORM_COL``, :mod:`autopilot.vessel.shape_link`).

The vessel's clock (:meth:`VesselCore.vessel_time_s`) is simulation time (HIL ``time_usec``)
while states come within ``SIM_TIMEOUT_S``, else host time since :meth:`VesselCore.start`;
telemetry rates and ``time_boot_ms`` use it, and so do the services on the vessel's clock (the
route delivery and receiver, :attr:`VesselCore.clock_services`): while the simulator is
live they are serviced after each HIL state's pilot step with ``now`` = the state's time (never
from the host-clock :meth:`VesselCore.handle_timer`, so they act on the same simulation step in
every run), from :meth:`VesselCore.handle_timer` on host time since start otherwise.

Lockstep and planning (:mod:`autopilot.vessel.lockstep_answers`): a repeated HIL state gets
the same answer and nothing else; a new one that comes while a :class:`PlanJob` is outstanding
is held (a hold notice, repeated from :meth:`VesselCore.handle_timer`) and answered by
:meth:`VesselCore.plan_finished`; a finished plan takes effect at the next HIL state handled. Failsafes: :mod:`autopilot.vessel.failsafe`.
What the vessel is doing is kept in the store on every change and resumed after a restart
(:mod:`autopilot.vessel.flight_record`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.peers import SPEED_MARGIN, PeerState, PeerTable
from autopilot.mavlink import telemetry
from autopilot.mavlink.hil import decode_hil_state, decode_obstacle_distance, encode_actuators
from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_items import MissionItemInt, home_item
from autopilot.mavlink.mission_server import PROTOCOL_MESSAGES
from autopilot.mavlink.position import decode_global_position_int
from autopilot.navigation.chart import Chart
from autopilot.navigation.helm import Helm, PlanRequest
from autopilot.scenario import Scenario
from autopilot.state import NavState, SectorScan
from autopilot.vessel.commands import COMMAND_MESSAGES, CommandService
from autopilot.vessel.failsafe import Failsafes
from autopilot.vessel.flight_record import FlightRecorder
from autopilot.vessel.lockstep_answers import LockstepAnswers
from autopilot.vessel.link_signing import SIGNING_MESSAGES, SigningService, VesselSigning
from autopilot.vessel.missions import MissionService
from autopilot.vessel.output import CoreOutput, Link, PeerId, To, Transmit
from autopilot.vessel.parameters import PARAM_MESSAGES, ParameterService
from autopilot.vessel.params import Params
from autopilot.vessel.peer_link import PeerAddresses
from autopilot.vessel.pilot import Pilot
from autopilot.vessel.relay import ROUTE_VERSION_NAME, Relay
from autopilot.vessel.route_delivery import RouteDelivery, RouteReceiver
from autopilot.vessel.shape_link import ShapeBroadcast, take_shape
from autopilot.vessel.sim_link import SimLinkGate, SimLinkLimits
from autopilot.vessel.streams import GroundStations, Telemetry

__all__ = ["CoreOutput", "Link", "PeerId", "PlanJob", "To", "Transmit", "VesselCore", "VesselStore", "plan_route"]

#: The vessel's HEARTBEAT to the simulator (so it learns our address), host s.
SIM_HEARTBEAT_PERIOD_S = 1.0
#: The planner's refusals (no route, a start on land...): the vessel reports and holds. Any
#: other exception from a plan is a bug and propagates.
PLANNER_REFUSALS = (TimeoutError, ValueError, RuntimeError, ArithmeticError)


class VesselStore(Protocol):
    """The vessel's persistence (:class:`autopilot.vessel.persist.StateDir`, or in memory);
    ``save_*`` may raise OSError (the upload or PARAM_SET is then refused)."""

    def load_params(self) -> dict[str, float]: ...
    def save_params(self, overrides: Mapping[str, float]) -> None: ...
    def load_mission(self) -> list[dict[str, Any]] | None: ...
    def save_mission(self, items: list[dict[str, Any]]) -> None: ...
    def load_flight(self) -> dict[str, Any] | None: ...
    def save_flight(self, record: Mapping[str, Any]) -> None: ...


def plan_route(chart: Chart, request: PlanRequest, *, method: str,
               safety_distance_m: float | None) -> list[tuple[float, float]]:
    """Plan with the project's planner (pure, CPU-bound): the route's vertices, local metres,
    from ``request.start_xy_m`` through its waypoints; the request's own safety distance (a
    re-plan's) if it has one, else ``safety_distance_m``."""
    from autopilot.navigation.planner import plan_mission_route

    if request.safety_distance_m is not None:
        safety_distance_m = request.safety_distance_m
    route = plan_mission_route(chart, start_xy_m=request.start_xy_m, waypoints_xy_m=list(request.waypoints_xy_m),
                               method=method, safety_distance_m=safety_distance_m)
    return [(float(x), float(y)) for x, y in route.waypoints_xy_m]


@dataclass(frozen=True, kw_only=True)
class PlanJob:
    """A route to plan off the event loop: call :meth:`run` (pure, CPU-bound) in a worker
    thread, then hand the result (or the exception it raised) back with
    :meth:`VesselCore.plan_finished`."""

    generation: int
    request: PlanRequest
    chart: Chart
    method: str
    safety_distance_m: float | None
    requested_s: float  # host time the plan was asked for

    def run(self) -> list[tuple[float, float]]:
        return plan_route(self.chart, self.request, method=self.method, safety_distance_m=self.safety_distance_m)


class VesselCore:
    """One vessel, sans I/O (see the module's docstring). ``ground_stations``: addresses that
    always get telemetry (the launcher's ground-station port), besides those heard. ``fleet_id``:
    the launcher's identity of its fleet, reported in AUTOPILOT_VERSION's ``uid`` (0: none).
    ``resume``: resume the store's flight record, if any (a warm restart,
    :mod:`autopilot.vessel.flight_record`); False: a new flight. ``signing``: the signing store
    and start key (:mod:`autopilot.vessel.link_signing`; None: in memory)."""

    def __init__(self, *, scenario: Scenario, sysid: int, store: VesselStore,
                 ground_stations: Sequence[Address] = (), fleet_id: int = 0, resume: bool = True,
                 signing: VesselSigning | None = None) -> None:
        self.scenario, self.sysid, self.fleet_id = scenario, sysid, fleet_id
        self.chart = scenario.chart
        self.parameters = ParameterService(self, scenario=scenario, store=store)
        self.helm = Helm(params=self.params, chart=self.chart, home_xy_m=scenario.vessel(sysid).xy_m)
        self.telemetry = Telemetry(self)
        self.failsafes = Failsafes(self)
        self.ground_stations = GroundStations(ground_stations)
        self.missions = MissionService(self, store=store)
        self.commands = CommandService(self)
        self.signing = SigningService(self, signing=signing)
        self.peers = PeerTable(max_speed_mps=SPEED_MARGIN * max(self.params["SPD_MAX"], self.params["FORM_SPD_MAX"]))
        self.pilot = Pilot.for_vessel(scenario, sysid=sysid, params=self.params, helm=self.helm, peers=self.peers)
        self.peer_sysids = frozenset(v.sysid for v in scenario.vessels if v.sysid != sysid)
        self.peer_addresses = PeerAddresses()
        followers = tuple(v.sysid for v in scenario.followers) if self.pilot.leader is not None else ()
        self.route_delivery = RouteDelivery(self, followers=followers) if followers else None
        self.route_receiver = (None if self.pilot.follower is None
                               else RouteReceiver(self, leader=scenario.leader.sysid))
        #: the services whose timers run on the vessel's clock (each with ``next_timer()`` and
        #: ``handle_timer(out, now)``, vessel s; see the module's docstring; the leader's shape: shape_link)
        services = (self.route_receiver, self.route_delivery, ShapeBroadcast(self) if followers else None)
        self.clock_services: tuple[Any, ...] = tuple(s for s in services if s is not None)
        self.relay = Relay.for_vessel(scenario, sysid=sysid, relays=self.pilot.follower is not None)
        self.flight = FlightRecorder(self, store=store, resume=resume)
        self.nav: NavState | None = None
        self.scan: SectorScan | None = None
        #: the throttle last commanded, [-1, 1] (VFR_HUD)
        self.throttle = 0.0
        self.invalid_states = 0
        self.sim_link = SimLinkGate(SimLinkLimits(step_max_s=scenario.sim.step_s))
        self.invalid_peer_messages = 0
        self._boot_s: float | None = None
        self._next_sim_heartbeat_s: float | None = None
        self._statustext_id = 0
        self.lockstep = LockstepAnswers(self)

    # -- read-only views -------------------------------------------------------------------------
    @property
    def params(self) -> Params:
        return self.parameters.params

    def vessel_time_s(self, now: float) -> float:
        """Simulation time while the simulator runs, else host time since start."""
        if self.nav is not None and self.failsafes.sim_live(now):
            return self.nav.time_s
        return now - (now if self._boot_s is None else self._boot_s)

    def home_item(self) -> MissionItemInt:
        lat, lon = self.chart.latlon_of(self.helm.home_xy_m)
        return home_item(lat_deg=lat, lon_deg=lon)

    # -- entry points ----------------------------------------------------------------------------
    def start(self, now: float) -> CoreOutput:
        """The boot: warnings about the state directory as STATUSTEXT, the first heartbeats."""
        out = CoreOutput()
        self._boot(now)
        for text in self.parameters.warnings + self.missions.warnings + self.flight.warnings + self.signing.warnings:
            self.announce(out, mavlink.MAV_SEVERITY_WARNING, text)
        self.signing.start(out, now)
        self.send_heartbeats(out)
        return out

    def receive(self, link: Link, message: mavlink.MAVLink_message, addr: Address, now: float) -> CoreOutput:
        """A message heard on ``link`` from ``addr``."""
        out = CoreOutput()
        if self._boot_s is None:
            self._boot(now)
        if link is Link.SIM:
            mtype = message.get_type()
            if mtype in ("HIL_STATE_QUATERNION", "OBSTACLE_DISTANCE") and not self._sim_frame_admitted(
                    out, message, addr, now):
                return out
            if mtype == "HIL_STATE_QUATERNION":
                self._on_hil_state(out, message, now)
            elif mtype == "OBSTACLE_DISTANCE":
                self.scan = decode_obstacle_distance(message)
        elif link is Link.GCS:
            self._on_gcs(out, message, addr, now)
        else:
            self._on_peer(out, message, addr, now)
        self.flight.save_if_changed(out)
        return out

    def handle_timer(self, now: float) -> CoreOutput:
        """Failsafes, protocol timeouts, route retries, wall-clock telemetry while no simulator
        runs, the 1 Hz heartbeat to the simulator; nothing if nothing is due."""
        out = CoreOutput()
        if self._boot_s is None:
            return out
        self.lockstep.handle_timer(out, now)
        self.failsafes.handle_timer(out, now)
        self.ground_stations.expire(now)
        self.missions.handle_timer(out, now)
        self.signing.handle_timer(out, now)
        if not self.failsafes.sim_live(now):
            vessel_s = self.vessel_time_s(now)
            if self.lockstep.finished:
                self.lockstep.apply_finished(out, now=now, vessel_s=vessel_s)
            for service in self.clock_services:
                service.handle_timer(out, vessel_s)
            self.telemetry.send_due(out, clock="wall", clock_s=now, time_s=vessel_s, now=now)
        nxt = self._next_sim_heartbeat_s
        if nxt is not None and now >= nxt:
            self._next_sim_heartbeat_s = nxt + SIM_HEARTBEAT_PERIOD_S if now - nxt < SIM_HEARTBEAT_PERIOD_S \
                else now + SIM_HEARTBEAT_PERIOD_S
            out.send(Link.SIM, self.telemetry.heartbeat(), To.SIMULATOR)
        self.flight.save_if_changed(out)
        return out

    def next_timer(self) -> float | None:
        """The earliest ``now`` at which :meth:`handle_timer` has work (None before start)."""
        if self._boot_s is None:
            return None
        times = [self._next_sim_heartbeat_s, self.failsafes.next_timer(), self.ground_stations.next_timer(),
                 self.missions.next_timer(), self.signing.next_timer(), self.lockstep.next_timer()]
        failsafes = self.failsafes
        if failsafes.last_state_s is None or failsafes.sim_lost:  # the vessel's clock is the host's since boot
            times += [t + self._boot_s for s in self.clock_services if (t := s.next_timer()) is not None]
            if self.lockstep.finished:
                times.append(self._boot_s)
        # wall-clock telemetry: once the simulator is silent, on the schedule (restarted on the switch)
        dead_s = self.failsafes.sim_dead_at_s()
        schedule = self.telemetry.schedule
        times.append(dead_s if schedule.clock != "wall" else max(dead_s, schedule.next_due_s()))
        return max(self._boot_s, min(t for t in times if t is not None))

    def plan_finished(self, job: PlanJob, *, route: list[tuple[float, float]] | None,
                      error: BaseException | None, now: float) -> CoreOutput:
        """A planned route (or the planner's exception; a TimeoutError from the adapter's wait).
        It takes effect at the next HIL state (see the module's docstring): the held one, whose
        answer this output then carries, or the next to come; with no simulator live, at once."""
        out = CoreOutput()
        if error is not None and not isinstance(error, PLANNER_REFUSALS):
            raise error
        if error is None and route is None:
            raise ValueError("plan_finished needs the route or the error")
        held = self.lockstep.plan_finished(out, (job, route, error, now), now)
        if held is not None:
            self._on_hil_state(out, held, now)
        elif self.lockstep.held is None and not self.failsafes.sim_live(now):
            self.lockstep.apply_finished(out, now=now, vessel_s=self.vessel_time_s(now))
        self.flight.save_if_changed(out)
        return out

    # -- for the services ------------------------------------------------------------------------
    def announce(self, out: CoreOutput, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (and a log line)."""
        out.log(text)
        self._statustext_id = self._statustext_id % 65535 + 1
        for msg in telemetry.statustext_chunks(severity, text, chunk_id=self._statustext_id):
            out.send(Link.GCS, msg, To.GROUND_STATIONS)

    def send_heartbeats(self, out: CoreOutput) -> None:
        """The HEARTBEAT (mode, armed, failsafe) to every ground station and the simulator."""
        heartbeat = self.telemetry.heartbeat()
        out.send(Link.GCS, heartbeat, To.GROUND_STATIONS)
        out.send(Link.SIM, heartbeat, To.SIMULATOR)

    def handle_helm_events(self, out: CoreOutput, events: Sequence[Any], now: float) -> None:
        """The pilot's and helm's events on the wire, then the helm's route request as a PlanJob."""
        for event in events:
            if event.kind == "reached":
                out.send(Link.GCS, mavlink.MAVLink_mission_item_reached_message(event.seq), To.GROUND_STATIONS)
                self.announce(out, mavlink.MAV_SEVERITY_INFO, event.text)
                out.send(Link.GCS, self.telemetry.mission_current(), To.GROUND_STATIONS)
            elif event.kind == "mode":
                self.send_heartbeats(out)
            else:
                self.announce(out, event.severity, event.text)
        request = self.helm.take_plan_request()
        if request is not None:
            mission = self.scenario.mission
            self.announce(out, mavlink.MAV_SEVERITY_INFO,
                          ("Re-planning " if request.purpose == "replan" else "Planning ")
                          + f"{mission.planner.upper()} route to "
                          + ("home" if request.purpose == "home" else f"{len(request.waypoints_xy_m)} waypoints"))
            self.lockstep.plans_outstanding += 1
            out.plan_jobs.append(PlanJob(generation=request.generation, request=request,
                                         chart=self.pilot.planning_chart, method=mission.planner,
                                         safety_distance_m=mission.safety_distance_m, requested_s=now))

    # -- the links -------------------------------------------------------------------------------
    def _boot(self, now: float) -> None:
        self._boot_s = now
        self._next_sim_heartbeat_s = now + SIM_HEARTBEAT_PERIOD_S

    def _sim_frame_admitted(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> bool:
        """The simulator-link gate (:mod:`autopilot.vessel.sim_link`); the first drop of each
        kind is reported."""
        is_state = msg.get_type() == "HIL_STATE_QUATERNION"
        drop = self.sim_link.admit(src_sysid=msg.get_srcSystem(), src_compid=msg.get_srcComponent(), addr=addr,
                                   time_s=msg.time_usec * 1e-6, link_live=self.failsafes.sim_live(now),
                                   is_state=is_state,
                                   # the link checked the signature before the core saw it
                                   signed=self.signing.key is not None and bool(getattr(msg, "_signed", False)))
        if drop is None:
            return True
        if self.sim_link.dropped[drop] == 1:
            self.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Simulator link: dropped a frame {drop.value} "
                                                             f"(from {addr[0]}:{addr[1]}); further ones are counted")
        return False

    def _on_hil_state(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float) -> None:
        time_usec = int(msg.time_usec)
        if self.lockstep.repeat_or_hold(out, msg, now):
            return
        nav = decode_hil_state(msg, self.chart.geo)
        if not all(map(math.isfinite, (nav.time_s, *nav.xy_m, nav.heading_rad, *nav.vel_xy_mps,
                                       nav.yaw_rate_radps, nav.water_speed_mps))):
            self.invalid_states += 1
            controls = encode_actuators(time_usec=time_usec, rudder=0.0, throttle=0.0, armed=self.helm.armed)
            self.lockstep.answered(time_usec, controls)
            out.send(Link.SIM, controls, To.SIMULATOR)
            return
        self.nav = nav
        planned = CoreOutput()  # the finished plans take effect before this step; their messages follow the answer
        if self.lockstep.finished:
            self.lockstep.apply_finished(planned, now=now, vessel_s=nav.time_s)
        step = self.pilot.step(nav, self.scan)
        self.throttle = step.throttle
        controls = encode_actuators(time_usec=time_usec, rudder=step.rudder, throttle=step.throttle,
                                    armed=self.helm.armed)
        self.lockstep.answered(time_usec, controls)
        out.send(Link.SIM, controls, To.SIMULATOR)
        out.extend(planned)
        self.failsafes.state_received(out, time_usec=time_usec, now=now)
        self.handle_helm_events(out, step.events, now)
        self.flight.resume_if_due(out, now)
        self.telemetry.send_due(out, clock="sim", clock_s=nav.time_s, time_s=nav.time_s, now=now)
        self.telemetry.send_peer_state(out, nav)
        for service in self.clock_services:  # on the vessel's clock: this state's time
            due_s = service.next_timer()
            if due_s is not None and due_s <= nav.time_s:
                service.handle_timer(out, nav.time_s)

    def _on_gcs(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        self.ground_stations.heard(addr, now)
        self.failsafes.gcs_heard(out, now)
        mtype = msg.get_type()
        if mtype in PROTOCOL_MESSAGES:
            self.missions.handle(out, msg, addr, now)
        elif mtype in COMMAND_MESSAGES:
            self.commands.handle(out, msg, addr, now)
        elif mtype in PARAM_MESSAGES:
            self.parameters.handle(out, msg, addr)
        elif mtype in SIGNING_MESSAGES:
            self.signing.handle(out, msg, now)
        # HEARTBEAT, REQUEST_DATA_STREAM (streams are fixed), FILE_TRANSFER_PROTOCOL (MAVProxy
        # falls back to PARAM_REQUEST_LIST) and anything else: heard, nothing to answer.

    def _on_peer(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        """A peer's message, direct or relayed (as from its origin); one for another vessel is not ours."""
        src = msg.get_srcSystem()
        if src == self.sysid:
            return
        if src in self.peer_sysids and not self.peer_addresses.admit(src, addr, now):
            self.invalid_peer_messages += 1  # another address claiming a peer's sysid
            return
        vessel_s = self.vessel_time_s(now)
        msg = self.relay.take(out, msg, vessel_s, params=self.params, key=self.signing.key)
        if msg is None:  # a duplicate, a refused or own relayed frame
            return
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if mtype == "NAMED_VALUE_INT":
            if self.route_receiver is not None and src == self.scenario.leader.sysid and msg.name == ROUTE_VERSION_NAME:
                self.route_receiver.announcement(out, msg, vessel_s)
            return
        if mtype == "NAMED_VALUE_FLOAT":  # the leader's shape (FORM_SCL, FORM_COL: shape_link)
            self.invalid_peer_messages += not take_shape(self.pilot.follower, msg, src == self.scenario.leader.sysid)
            return
        if mtype in PROTOCOL_MESSAGES and msg.target_system in (0, self.sysid):  # (a radio hears all)
            if self.route_receiver is not None:
                self.route_receiver.handle(out, msg, addr, vessel_s)
            elif self.route_delivery is not None:
                self.route_delivery.receive(out, msg, src, vessel_s)
            return
        if mtype != "GLOBAL_POSITION_INT":
            return
        if src not in self.peer_sysids:
            self.invalid_peer_messages += 1
            return
        report = decode_global_position_int(msg)
        try:  # the sender's stamp (its vessel clock: simulation time) dates the state; received on ours
            self.peers.update(PeerState(sysid=src, xy_m=self.chart.local_of(report.lat_deg, report.lon_deg),
                                        velocity_xy_mps=report.vel_en_mps, heading_rad=report.course_or_heading_rad,
                                        time_s=report.time_s, received_s=vessel_s), now_s=vessel_s)
        except ValueError:
            self.invalid_peer_messages += 1
