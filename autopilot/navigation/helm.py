"""The helm: mode, arming, mission progress and route following, turned into rudder and throttle
once per navigation state. Synchronous and deterministic (no sockets, no clocks of its own): the
vessel process feeds it each HIL state and carries out what it asks (plan a route, report).

Per state (:meth:`Helm.step`):

1. the mode's set-point (:mod:`autopilot.mavlink.modes`): station keeping in HOLD/LOITER/GUIDED and
   while a route is being planned (a re-plan keeps the route in force until the new one comes);
   LOS guidance (:mod:`autopilot.navigation.guidance`) along the planned route in AUTO and RTL, at
   ``CRUISE_SPEED`` or the speed the process gives (the leader's pace); in FOLLOW the
   formation's set-point the process gives (:mod:`autopilot.formation.follower`), else station keeping;
2. mission progress: a mission waypoint is reached within ``WP_RADIUS`` of it or once the
   route's vertex nearest to it is passed (MISSION_ITEM_REACHED); at the last one the vessel
   goes to HOLD there;
3. the chart guard: close to the chart's edge (``CHART_MARGIN_M``), moving outward and not
   bound for a target further out, the vessel goes to HOLD (never leave the chart);
4. the heading and speed controllers (:mod:`autopilot.navigation.controllers`); the heading command is
   the course command corrected by the measured crab angle beta = course - heading (Fossen
   2021, sec. 12.4: psi_d = chi_d - beta), so current and drift do not bias the track.

Disarmed: rudder and throttle are 0 and the integrators are cleared.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from autopilot.navigation.chart import Chart
from autopilot.navigation.controllers import (
    PidState, heading_gains, rudder_for_heading, speed_gains, throttle_for_speed,
)
from autopilot.geo import wrap_pi
from autopilot.navigation.guidance import los_command
from autopilot.state import NavState
from autopilot.mavlink.modes import Mode
from autopilot.navigation.setpoint import Setpoint, station_keeping_setpoint
from autopilot.scenario import ParamValues

Point = tuple[float, float]
#: Below this speed over ground the crab angle is not measurable; taken as 0.
CRAB_MIN_SPEED_MPS = 1.0
#: A step longer than this (a paused simulator) integrates nothing.
MAX_STEP_S = 2.0


@dataclass(frozen=True, kw_only=True)
class PlanRequest:
    """A route the process must plan (off the event loop) and hand back with
    :meth:`Helm.accept_route` / :meth:`Helm.route_failed` quoting ``generation``."""

    generation: int
    start_xy_m: Point
    waypoints_xy_m: tuple[Point, ...]
    purpose: str  # "mission", "home" or "replan" (the rest of the mission, the route kept meanwhile)
    #: a re-plan's own FMS saturation distance, m (None: the mission's)
    safety_distance_m: float | None = None


@dataclass(frozen=True, kw_only=True)
class HelmEvent:
    """Something to report: ``kind`` is "reached" (mission ``seq``), "mode" (the mode changed
    by itself) or "text" (a STATUSTEXT of ``severity``)."""

    kind: str
    text: str
    seq: int = 0
    severity: int = 6  # MAV_SEVERITY_INFO


@dataclass(frozen=True, kw_only=True)
class HelmOutput:
    rudder: float
    throttle: float
    events: tuple[HelmEvent, ...] = ()


@dataclass(kw_only=True)
class _Leg:
    """The route being followed and which mission items it serves."""

    route_xy_m: tuple[Point, ...]
    #: (mission seq, waypoint xy, index of the route vertex nearest the waypoint), in order
    targets: list[tuple[int, Point, int]]
    segment_index: int = 0


def _target_vertices(route: Sequence[Point], waypoints: Sequence[Point]) -> list[int]:
    """For each waypoint in order, the index of the nearest route vertex at or after the
    previous one's (the planner's route passes through or close to each waypoint)."""
    out, start = [], 1
    for wx, wy in waypoints:
        best = min(range(start, len(route)), key=lambda k: (route[k][0] - wx) ** 2 + (route[k][1] - wy) ** 2,
                   default=len(route) - 1)
        out.append(best)
        start = best
    out[-1] = len(route) - 1
    return out


@dataclass(kw_only=True)
class Helm:
    """Mode, arming, mission progress and the controllers' state of one vessel."""

    params: ParamValues
    chart: Chart
    home_xy_m: Point
    mode: Mode = Mode.HOLD
    armed: bool = False
    #: mission waypoints (items 1..n) in local metres
    waypoints_xy_m: tuple[Point, ...] = ()
    #: the mission item AUTO is heading for (1..n); 0 when there is no mission
    current_seq: int = 0
    mission_complete: bool = False
    station_xy_m: Point | None = None
    _leg: _Leg | None = None
    _plan_generation: int = 0
    _pending: PlanRequest | None = None
    _awaiting: int | None = None  # generation of the plan in flight
    _heading_pid: PidState = field(default_factory=PidState)
    _speed_pid: PidState = field(default_factory=PidState)
    _last_time_s: float | None = None
    _last_xy_m: Point | None = None
    _events: list[HelmEvent] = field(default_factory=list)

    # -- commands from the ground station ---------------------------------------------------
    def set_mission(self, waypoints_xy_m: Sequence[Point]) -> None:
        """A new mission is in force (or none): AUTO restarts it from item 1."""
        self.waypoints_xy_m = tuple(waypoints_xy_m)
        self.current_seq = 1 if self.waypoints_xy_m else 0
        self.mission_complete = False
        if self.mode == Mode.AUTO:
            if self.waypoints_xy_m:
                self._plan_mission()
            else:
                self._enter_hold("AUTO: mission cleared, holding")

    def set_mode(self, mode: Mode) -> str | None:
        """Switch mode; None if done, else the reason it is refused."""
        if mode == Mode.AUTO and not self.waypoints_xy_m:
            return "AUTO refused: no mission"
        if mode == self.mode and mode in (Mode.AUTO, Mode.RTL) and (self._leg or self._awaiting is not None):
            return None  # already under way: nothing to restart
        self.mode = mode
        self._leg = None
        self._awaiting = None
        self.station_xy_m = self._clamped(self._last_xy_m or self.home_xy_m)
        if mode == Mode.AUTO:
            if self.mission_complete:
                self.current_seq, self.mission_complete = 1, False
            self._plan_mission()
        elif mode == Mode.RTL:
            self._request_plan((self.home_xy_m,), purpose="home")
        return None

    def set_current(self, seq: int) -> str | None:
        """Make mission item ``seq`` (1..n) the next target; None if done, else why not."""
        if not 1 <= seq <= len(self.waypoints_xy_m):
            return f"no mission item {seq} (mission has {len(self.waypoints_xy_m)} waypoints)"
        self.current_seq, self.mission_complete = seq, False
        if self.mode == Mode.AUTO:
            self._leg = None
            self._plan_mission()
        return None

    def set_armed(self, armed: bool) -> None:
        if armed and not self.armed and self._last_xy_m is not None:
            self.home_xy_m = self._last_xy_m  # ArduPilot sets home when arming
        self.armed = armed
        if not armed:
            self._heading_pid, self._speed_pid = PidState(), PidState()

    def set_params(self, params: ParamValues) -> None:
        self.params = params

    # -- planning hand-off ------------------------------------------------------------------
    def take_plan_request(self) -> PlanRequest | None:
        request, self._pending = self._pending, None
        return request

    def accept_route(self, generation: int, route_xy_m: Sequence[Point]) -> bool:
        """The planned route for ``generation``; False (ignored) if it is stale or unusable."""
        if generation != self._awaiting:
            return False
        self._awaiting = None
        route = tuple((float(x), float(y)) for x, y in route_xy_m)
        off = [p for p in route if not self.chart.contains(p)]
        if len(route) < 2 or off:
            self._enter_hold("Route refused: leaves the chart" if off else "Route refused: too short")
            return False
        if self.mode == Mode.AUTO:
            seqs = list(range(self.current_seq, len(self.waypoints_xy_m) + 1))
            wps = [self.waypoints_xy_m[s - 1] for s in seqs]
        else:
            seqs, wps = [0], [self.home_xy_m]
        vertices = _target_vertices(route, wps)
        self._leg = _Leg(route_xy_m=route, targets=[(s, w, v) for s, w, v in zip(seqs, wps, vertices)])
        return True

    def route_failed(self, generation: int, reason: str) -> None:
        if generation != self._awaiting:
            return
        self._awaiting = None
        if self._leg is not None and self.mode == Mode.AUTO:  # a re-plan: the route in force stands
            self._events.append(HelmEvent(kind="text", text=f"Re-plan failed, route kept: {reason}"[:50],
                                          severity=4))
            return
        self._enter_hold(f"No route: {reason}")

    def request_replan(self, *, safety_distance_m: float | None = None) -> bool:
        """Plan the rest of the mission again from where the vessel is (its chart changed: an
        obstacle was found), following the present route until the new one comes
        (:meth:`accept_route`). False, and nothing asked, unless in AUTO on a route and not
        already planning."""
        if self.mode != Mode.AUTO or self._leg is None or self.planning or not self.waypoints_xy_m:
            return False
        self._plan_generation += 1
        self._awaiting = self._plan_generation
        self._pending = PlanRequest(generation=self._plan_generation, start_xy_m=self._last_xy_m or self.home_xy_m,
                                    waypoints_xy_m=self.waypoints_xy_m[self.current_seq - 1:], purpose="replan",
                                    safety_distance_m=safety_distance_m)
        return True

    @property
    def segment_index(self) -> int:
        """The route leg being sailed (from vertex ``segment_index`` to the next); 0 with no route."""
        return self._leg.segment_index if self._leg else 0

    @property
    def planning(self) -> bool:
        return self._awaiting is not None or self._pending is not None

    @property
    def route_xy_m(self) -> tuple[Point, ...] | None:
        return self._leg.route_xy_m if self._leg else None

    # -- the control step -------------------------------------------------------------------
    def step(self, nav: NavState, *, follow: Setpoint | None = None,
             cruise_speed_mps: float | None = None) -> HelmOutput:
        """Rudder and throttle for this navigation state, and what happened.

        ``follow`` is FOLLOW's set-point (the formation's: :mod:`autopilot.formation.follower`); without
        one FOLLOW keeps station. ``cruise_speed_mps`` replaces ``CRUISE_SPEED`` on the route
        this step (the leader's pace, or slowing while it re-plans)."""
        dt = 0.0 if self._last_time_s is None else nav.time_s - self._last_time_s
        if not 0.0 < dt <= MAX_STEP_S:
            dt = 0.0
        self._last_time_s, self._last_xy_m = nav.time_s, nav.xy_m
        if self.station_xy_m is None:
            self.station_xy_m = self._clamped(nav.xy_m)
        if self.mode == Mode.FOLLOW and follow is not None:
            setpoint: Setpoint | None = follow
        else:
            setpoint = self._setpoint(nav, cruise_speed_mps=cruise_speed_mps)
        self._chart_guard(nav)
        if setpoint is None or self.mode in (Mode.HOLD, Mode.LOITER):  # (now) keeping station
            setpoint = self._station_keeping(nav)
        events, self._events = tuple(self._events), []
        if not self.armed:
            self._heading_pid, self._speed_pid = PidState(), PidState()
            return HelmOutput(rudder=0.0, throttle=0.0, events=events)
        p = self.params
        crab = wrap_pi(nav.course_rad - nav.heading_rad) if nav.speed_mps >= CRAB_MIN_SPEED_MPS else 0.0
        rudder, self._heading_pid = rudder_for_heading(
            heading_gains(p), self._heading_pid, heading_cmd_rad=setpoint.course_rad - crab,
            heading_rad=nav.heading_rad, yaw_rate_radps=nav.yaw_rate_radps, dt_s=dt)
        throttle, self._speed_pid = throttle_for_speed(
            speed_gains(p), self._speed_pid, speed_cmd_mps=setpoint.speed_mps, speed_mps=nav.water_speed_mps,
            speed_max_mps=p["SPD_MAX"], dt_s=dt)
        return HelmOutput(rudder=rudder, throttle=throttle, events=events)

    def take_events(self) -> tuple[HelmEvent, ...]:
        """Events raised outside :meth:`step` (by a command or a planning result)."""
        events, self._events = tuple(self._events), []
        return events

    def neutral(self) -> None:
        """Controls went neutral (a failsafe): clear the integrators."""
        self._heading_pid, self._speed_pid = PidState(), PidState()

    # -- internals ---------------------------------------------------------------------------
    def _setpoint(self, nav: NavState, *, cruise_speed_mps: float | None) -> Setpoint | None:
        if self.mode in (Mode.AUTO, Mode.RTL) and self._leg is not None:
            return self._follow_leg(nav, cruise_speed_mps=cruise_speed_mps)
        return self._station_keeping(nav)

    def _station_keeping(self, nav: NavState) -> Setpoint:
        p = self.params
        return station_keeping_setpoint(station_xy_m=self.station_xy_m or nav.xy_m, xy_m=nav.xy_m,
                                        course_rad=nav.course_rad, hold_radius_m=p["HOLD_RADIUS"],
                                        hold_speed_mps=p["HOLD_SPEED"])

    def _follow_leg(self, nav: NavState, *, cruise_speed_mps: float | None) -> Setpoint | None:
        leg, p = self._leg, self.params
        assert leg is not None
        cmd = los_command(leg.route_xy_m, leg.segment_index, nav.xy_m, lookahead_m=p["LOS_LOOKAHEAD_M"],
                          acceptance_radius_m=p["WP_RADIUS"])
        leg.segment_index = cmd.segment_index
        while leg.targets:
            seq, (wx, wy), vertex = leg.targets[0]
            last = len(leg.targets) == 1
            near = math.hypot(nav.xy_m[0] - wx, nav.xy_m[1] - wy) <= p["WP_RADIUS"]
            passed = cmd.finished if last else cmd.segment_index >= vertex
            if not (near or passed):
                break
            leg.targets.pop(0)
            self._reached(seq, (wx, wy), last=last)
            if last:
                return None
        speed = p["CRUISE_SPEED"] if cruise_speed_mps is None else min(max(cruise_speed_mps, 0.0), p["SPD_MAX"])
        return Setpoint(course_rad=cmd.course_rad, speed_mps=speed)

    def _reached(self, seq: int, xy: Point, *, last: bool) -> None:
        if self.mode == Mode.AUTO:
            self._events.append(HelmEvent(kind="reached", seq=seq, text=f"Reached waypoint #{seq}"))
            if last:
                self.mission_complete = True
                self._enter_hold(f"Mission complete: holding at waypoint #{seq}", station=xy)
            else:
                self.current_seq = seq + 1
        else:
            self._enter_hold("RTL: home reached, holding", station=xy)

    def _chart_guard(self, nav: NavState) -> None:
        if self.mode in (Mode.HOLD, Mode.LOITER):
            return
        margin = self.params["CHART_MARGIN_M"]
        x_min, x_max, y_min, y_max = self.chart.extent_xy_m
        x, y = nav.xy_m
        vx, vy = nav.vel_xy_mps
        target = None
        if self._leg is not None:
            target = self._leg.route_xy_m[min(self._leg.segment_index + 1, len(self._leg.route_xy_m) - 1)]
        # (distance to the edge, outward speed, the target's distance to that edge)
        edges = [(x - x_min, -vx, None if target is None else target[0] - x_min),
                 (x_max - x, vx, None if target is None else x_max - target[0]),
                 (y - y_min, -vy, None if target is None else target[1] - y_min),
                 (y_max - y, vy, None if target is None else y_max - target[1])]
        for distance, outward_mps, target_distance in edges:
            bound_out = target_distance is not None and target_distance < distance
            if distance < margin and outward_mps > 0.1 and not bound_out:
                self._enter_hold("Chart edge ahead: HOLD", severity=4)
                return

    def _enter_hold(self, text: str, *, station: Point | None = None, severity: int = 5) -> None:
        changed = self.mode != Mode.HOLD
        self.mode = Mode.HOLD
        self._leg, self._awaiting, self._pending = None, None, None
        self.station_xy_m = self._clamped(station or self._last_xy_m or self.home_xy_m)
        self._events.append(HelmEvent(kind="text", text=text, severity=severity))
        if changed:
            self._events.append(HelmEvent(kind="mode", text="HOLD"))

    def _clamped(self, xy: Point) -> Point:
        """A station inside the chart by CHART_MARGIN_M (where the chart is wide enough)."""
        margin = self.params["CHART_MARGIN_M"]
        x_min, x_max, y_min, y_max = self.chart.extent_xy_m
        def clamp(v: float, lo: float, hi: float) -> float:
            return v if lo > hi else max(lo, min(hi, v))
        return (clamp(xy[0], x_min + margin, x_max - margin), clamp(xy[1], y_min + margin, y_max - margin))

    def _plan_mission(self) -> None:
        if self.current_seq < 1:
            self.current_seq = 1
        self._request_plan(self.waypoints_xy_m[self.current_seq - 1:], purpose="mission")

    def _request_plan(self, waypoints: Sequence[Point], *, purpose: str) -> None:
        self._plan_generation += 1
        self._leg = None
        self._awaiting = self._plan_generation
        self._pending = PlanRequest(generation=self._plan_generation,
                                    start_xy_m=self._last_xy_m or self.home_xy_m,
                                    waypoints_xy_m=tuple(waypoints), purpose=purpose)
