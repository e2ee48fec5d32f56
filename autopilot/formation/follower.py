"""A follower in FOLLOW mode: its slot in the V kept by consensus, the improved APF when
anything is within the influence distance, and its peers kept at a distance (issue 5 items
3-6). Synchronous and deterministic, like :mod:`autopilot.navigation.helm`: no sockets and no clock of its
own; the vessel process feeds it each navigation state with what reached it over MAVLink (the
peer table, the range sensor's view) and hands the set-point it returns to the helm.

Per navigation state (:meth:`Follower.step`), at the state's simulation time ``t``:

1. **The leader** (:class:`LeaderEstimate`): from its peer entry when fresh (dead-reckoned from
   the sender's stamp to ``t``, so the radio's latency does not drag the slot), its course over ground (heading below 0.05 m/s: the slots' rule) and
   its rate of turn estimated from successive reports (:class:`autopilot.formation.consensus.TurnRateEstimate`);
   when it is stale, its last known state propagated along its route
   (:func:`autopilot.formation.consensus.propagate_along_route`), else straight on at its last velocity.
2. **The law** (:func:`autopilot.formation.consensus.choose_formation_source`): consensus over the fresh
   vessels it ``listens_to``; the leader alone; the leader dead-reckoned along its route; or
   nothing (hold). Every change is announced once (its :class:`autopilot.formation.events.FormationChoice`).
3. **The slot** eta_i (:func:`autopilot.formation.slots.slot_offset_xy_m`) rotated with the leader's
   course, under the shape the leader commands (:attr:`Follower.shape_track`, issue 13:
   :func:`autopilot.formation.slots.shaped_slot_fwd_stbd_m`; its neighbours' slots too), and its rate
   eta_i' (:func:`autopilot.formation.slots.shaped_slot_velocity_xy_mps`: the turn's swing plus the
   shape's own change).
   On a chart with land (:class:`autopilot.formation.water_guide.WaterGuide`) the slot, and the
   neighbours', goes to safe water (``FORM_LAND_SAFE`` from land and found obstacles); when the
   straight way to it (or the consensus velocity's way ahead) is blocked by land, the velocity
   follows the water way (an FMM field of the slot's neighbourhood) at the consensus speed, and so
   does a final velocity whose way ahead is blocked; land is left out of the APF, which keeps to
   the obstacles the chart does not show.
4. **Consensus** (paper eq. 22-23, :func:`autopilot.formation.consensus.consensus_velocity_mps`):
   ``v = v_L + eta_i' - k sum_j ((x_i - eta_i) - (x_j - eta_j))`` over the fresh neighbours.
5. **Avoidance** (paper sec. IV, :func:`autopilot.formation.avoidance.step_avoidance`) with the slot as
   goal and ``v_L + eta_i'`` as the goal's velocity, over what the lookout shows: while it
   avoids, its command replaces the consensus one.
6. **Peers** (:func:`autopilot.formation.apf.peer_repulsion`): the fresh peers, dead-reckoned to
   ``t``, closer than ``PEER_REP_DIST`` push it away (pole at ``PEER_SAFE_DIST``); the sum is
   bounded by ``FORM_SPD_MAX``. Under a shape that brings the slots closer than the V does
   (scaled, or on its way to the column) both distances shrink in the ratio of the least slot
   separation to the V's (:func:`autopilot.formation.slots.least_slot_separation_m`), so the
   repulsion keeps the vessels apart without pushing them out of the formation it commands.
7. **Set-point**: the velocity as course (over ground) and speed for the helm's controllers
   (:func:`autopilot.formation.consensus.velocity_to_setpoints`).

Local frame x east, y north, metres; velocities (east, north) m/s; angles radians clockwise
from north. Parameters are the vessel's (``autopilot.vessel.params``), turned into the laws' frozen
dataclasses with their ``from_params``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from autopilot.formation.apf import ApfParams, PeerRepulsionParams, peer_repulsion
from autopilot.formation.avoidance import AvoidanceState, step_avoidance
from autopilot.formation.consensus import (
    FormationGains, TurnRateEstimate, choose_formation_source, consensus_velocity_mps, course_over_ground_rad,
    propagate_along_route, saturate_velocity_mps, slot_tracking_velocity_mps, velocity_to_setpoints,
)
from autopilot.formation.events import FormationChoice, FormationEvent, FormationSource
from autopilot.formation.shape_track import ShapeTrack
from autopilot.formation.slots import (FormationShape, column_at_first_rank_fwd_stbd_m, least_slot_separation_m,
                                       shaped_slot_fwd_stbd_m, shaped_slot_velocity_xy_mps, slot_offset_xy_m)
from autopilot.formation.water_guide import WaterGuide
from autopilot.geo import wrap_pi
from autopilot.state import NavState
from autopilot.formation.lookout import Obstacles
from autopilot.navigation.chart import Chart
from autopilot.navigation.setpoint import Setpoint
from autopilot.scenario import ParamValues
from autopilot.formation.peers import PeerState, PeerTable

Point = tuple[float, float]
#: The peer repulsion's distances shrink with the shape at most to this fraction (FORM_SCL_MIN >= 0.2).
MIN_PEER_RATIO = 0.1


@dataclass(frozen=True, kw_only=True, eq=False)
class LeaderEstimate:
    """The leader now as a follower knows it: position (local m), velocity over ground (m/s),
    course over ground (rad), rate of turn (rad/s, clockwise positive); ``fresh`` when from
    its own report within the peer timeout."""

    xy_m: np.ndarray
    velocity_xy_mps: np.ndarray
    course_rad: float
    turn_rate_radps: float
    fresh: bool


@dataclass(frozen=True, kw_only=True, eq=False)
class FollowOutput:
    """What one step gives: the helm's ``setpoint`` (None: nothing to follow, keep station),
    the commanded velocity (m/s), the slot error (m; None without a leader estimate), which law
    was used, whether it is avoiding, and the events of this step (:mod:`autopilot.formation.events`)."""

    setpoint: Setpoint | None
    velocity_xy_mps: np.ndarray | None
    slot_error_m: float | None
    source: FormationSource
    avoiding: bool
    events: tuple[FormationEvent, ...] = ()


@dataclass(kw_only=True)
class Follower:
    """One follower's formation state: the leader's route and turn-rate estimate, the
    avoidance episode, the law announced last. Build with the scenario's graph and slots."""

    sysid: int
    leader_sysid: int
    #: the vessels this one listens to (its row of the paper's eq. 19)
    listens_to: tuple[int, ...]
    #: every follower's slot (forward_m, starboard_m) in the leader's frame
    slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    params: ParamValues
    #: the leader's route as it last sent it (local metres), for dead reckoning
    leader_route_xy_m: tuple[Point, ...] = ()
    avoidance: AvoidanceState = field(default_factory=AvoidanceState)
    #: every follower's slot in the column (line ahead; None: at the V's first rank's distance)
    column_slots_fwd_stbd_m: Mapping[int, tuple[float, float]] | None = None
    #: the shape the leader commands, as heard (FORM_SCL / FORM_COL)
    shape_track: ShapeTrack = field(default_factory=ShapeTrack)
    #: the chart (None or no land: open water, nothing for the water guide to do)
    chart: Chart | None = None
    _water: WaterGuide | None = None
    _v_separation_m: float = field(init=False)
    _gains: FormationGains = field(init=False)
    _apf: ApfParams = field(init=False)
    _peer: PeerRepulsionParams = field(init=False)
    _turn: TurnRateEstimate = field(default_factory=TurnRateEstimate)
    _last_leader: PeerState | None = None
    _announced: str | None = None

    def __post_init__(self) -> None:
        if self.sysid not in self.slots_fwd_stbd_m:
            raise ValueError(f"follower {self.sysid} has no slot")
        if self.column_slots_fwd_stbd_m is None:
            self.column_slots_fwd_stbd_m = column_at_first_rank_fwd_stbd_m(self.slots_fwd_stbd_m)
        # the open-water V's least slot separation, m: what a shape's is compared with
        self._v_separation_m = least_slot_separation_m(self.slots_fwd_stbd_m.values())
        if self.chart is not None and self.chart.land.any():
            self._water = WaterGuide(chart=self.chart, land_safe_m=self.params["FORM_LAND_SAFE"])
        self.set_params(self.params)

    def shaped_slot_fwd_stbd_m(self, sysid: int, shape: FormationShape) -> tuple[float, float]:
        """Follower ``sysid``'s slot under ``shape`` (leader frame, m)."""
        return shaped_slot_fwd_stbd_m(self.slots_fwd_stbd_m[sysid], self.column_slots_fwd_stbd_m[sysid], shape)

    def shaped_slots_fwd_stbd_m(self, now_s: float) -> dict[int, tuple[float, float]]:
        """Every follower's slot under the shape commanded at ``now_s`` (leader frame, m)."""
        shape = self.shape_track.at(now_s)
        return {s: self.shaped_slot_fwd_stbd_m(s, shape) for s in self.slots_fwd_stbd_m}

    def set_params(self, params: ParamValues) -> None:
        """Put new parameter values in force (they are valid: :class:`autopilot.vessel.params.Params` checked them)."""
        self.params = params
        self._gains = FormationGains.from_params(params)
        self._apf = ApfParams.from_params(params)
        self._peer = PeerRepulsionParams.from_params(params)
        if self._water is not None:
            self._water.set_land_safe(params["FORM_LAND_SAFE"])

    def set_leader_route(self, route_xy_m: Sequence[Point]) -> None:
        """The route the leader sent (its planned waypoints, its position when it planned first)."""
        self.leader_route_xy_m = tuple((float(x), float(y)) for x, y in route_xy_m)

    def leader_estimate(self, now_s: float, fresh: Mapping[int, PeerState]) -> LeaderEstimate | None:
        """The leader at ``now_s`` (step 1 of the module's list); None if never heard."""
        held = fresh.get(self.leader_sysid)
        if held is not None:
            if self._last_leader is None or held.time_s > self._last_leader.time_s:
                self._turn = self._turn.update(
                    course_rad=course_over_ground_rad(held.velocity_xy_mps, held.heading_rad),
                    speed_mps=held.speed_mps, time_s=held.time_s, time_constant_s=self.params["FORM_TURN_TAU"])
                self._last_leader = held
            age_s = max(0.0, now_s - held.time_s)
            rate = self._turn.rate_radps
            course = course_over_ground_rad(held.velocity_xy_mps, held.heading_rad) + rate * age_s
            speed = held.speed_mps
            velocity = np.array([speed * math.sin(course), speed * math.cos(course)]) if speed > 0.0 \
                else np.zeros(2)
            return LeaderEstimate(xy_m=held.predicted_xy_m(now_s), velocity_xy_mps=velocity,
                                  course_rad=wrap_pi(course), turn_rate_radps=rate, fresh=True)
        last = self._last_leader
        if last is None:
            return None
        elapsed_s = max(0.0, now_s - last.time_s)
        last_course = course_over_ground_rad(last.velocity_xy_mps, last.heading_rad)
        if len(self.leader_route_xy_m) >= 2:
            xy, velocity = propagate_along_route(last_xy_m=last.xy_m, elapsed_s=elapsed_s,
                                                 speed_mps=last.speed_mps, route_xy_m=self.leader_route_xy_m)
        else:
            xy, velocity = last.predicted_xy_m(now_s), np.asarray(last.velocity_xy_mps, dtype=float)
        return LeaderEstimate(xy_m=xy, velocity_xy_mps=velocity,
                              course_rad=course_over_ground_rad(velocity, last_course), turn_rate_radps=0.0,
                              fresh=False)

    def step(self, *, nav: NavState, peers: PeerTable, obstacles: Obstacles) -> FollowOutput:
        """The set-point for this navigation state (see the module's list)."""
        now = nav.time_s
        fresh = peers.fresh(now, self.params["PEER_TIMEOUT_S"])
        fresh.pop(self.sysid, None)
        leader = self.leader_estimate(now, fresh)
        choice = choose_formation_source(listens_to=self.listens_to, fresh_sysids=fresh,
                                         leader_sysid=self.leader_sysid,
                                         leader_last_known=self._last_leader is not None,
                                         route_known=len(self.leader_route_xy_m) >= 2)
        if leader is None and choice.source != FormationSource.NONE:
            choice = FormationChoice(source=FormationSource.NONE, neighbours=(), stale=choice.stale,
                                     leader_heard=False)
        events = self._announce(choice)
        if leader is None or choice.source == FormationSource.NONE:
            return FollowOutput(setpoint=None, velocity_xy_mps=None, slot_error_m=None, source=choice.source,
                                avoiding=False, events=events)

        own = np.array(nav.xy_m)
        shape = self.shape_track.at(now)
        eta = slot_offset_xy_m(self.shaped_slot_fwd_stbd_m(self.sysid, shape), leader.course_rad)
        eta_rate = shaped_slot_velocity_xy_mps(self.slots_fwd_stbd_m[self.sysid],
                                               self.column_slots_fwd_stbd_m[self.sysid], shape, leader.course_rad,
                                               leader.turn_rate_radps)
        goal = leader.xy_m + eta
        # FORM_ADAPT = 0: the open-water follower of the paper, land in its APF (as before issue 13)
        water = None if self._water is None or not self.params["FORM_ADAPT"] else self._water.guide(
            t_s=now, own_xy_m=own, goal_xy_m=goal, goal_velocity_xy_mps=leader.velocity_xy_mps + eta_rate,
            obstacles=obstacles)
        if water is not None:  # confined water: the slot in safe water, land left to the chart
            goal, eta, obstacles = water.goal_xy_m, water.goal_xy_m - leader.xy_m, water.obstacles
            eta_rate = water.goal_velocity_xy_mps - leader.velocity_xy_mps
        gains = self._gains
        if choice.source == FormationSource.CONSENSUS:
            neighbours_xy = [leader.xy_m if j == self.leader_sysid else fresh[j].predicted_xy_m(now)
                             for j in choice.neighbours]
            neighbours_eta = [np.zeros(2) if j == self.leader_sysid
                              else slot_offset_xy_m(self.shaped_slot_fwd_stbd_m(j, shape), leader.course_rad)
                              for j in choice.neighbours]
            if water is not None:  # their slots in safe water too
                neighbours_eta = [e if not e.any() else self._water.safe_slot_xy_m(leader.xy_m + e) - leader.xy_m
                                  for e in neighbours_eta]
            velocity = consensus_velocity_mps(
                own_xy_m=own, own_slot_xy_m=eta, neighbours_xy_m=neighbours_xy, neighbours_slot_xy_m=neighbours_eta,
                leader_velocity_xy_mps=leader.velocity_xy_mps, own_slot_velocity_xy_mps=eta_rate,
                gain_per_s=gains.consensus_gain_per_s, max_speed_mps=gains.max_speed_mps)
        else:  # LEADER_ONLY or ROUTE_DEAD_RECKONING: the leader is the only neighbour
            velocity = slot_tracking_velocity_mps(
                own_xy_m=own, own_slot_xy_m=eta, leader_xy_m=leader.xy_m,
                leader_velocity_xy_mps=leader.velocity_xy_mps, own_slot_velocity_xy_mps=eta_rate,
                gain_per_s=gains.consensus_gain_per_s, max_speed_mps=gains.max_speed_mps)

        apf_goal, goal_velocity = goal, leader.velocity_xy_mps + eta_rate
        way = None if water is None else self._water.way_unit_xy(t_s=now, own_xy_m=own, goal_xy_m=goal,
                                                                 velocity_xy_mps=velocity)
        if way is not None:
            # the way is blocked by land: along the water way at the consensus speed (enough to make
            # way); the APF, for the obstacles, is drawn along it too
            velocity = way * max(float(np.hypot(*velocity)), self._apf.min_speed_mps)
            apf_goal, goal_velocity = own + way * self._water.way_params.lookahead_m, velocity
        self.avoidance, command, avoid_events = step_avoidance(
            self.avoidance, t_s=now, pos_xy_m=own, vel_xy_mps=nav.vel_xy_mps, goal_xy_m=apf_goal,
            obstacles_xy_m=obstacles.xy_m, obstacle_radii_m=obstacles.radii_m, params=self._apf,
            goal_velocity_xy_mps=goal_velocity)
        if command is not None:
            velocity = command.velocity_xy_mps
        events += avoid_events

        if fresh:
            velocity = velocity + peer_repulsion(own, [p.predicted_xy_m(now) for p in fresh.values()],
                                                 params=self._peer_under(shape))
        velocity = saturate_velocity_mps(velocity, gains.max_speed_mps)
        if water is not None:  # nothing pushes it aground
            velocity = self._water.keep_off_land(t_s=now, own_xy_m=own, goal_xy_m=goal, velocity_xy_mps=velocity,
                                                 moving_xy_mps=nav.vel_xy_mps, push_mps=self._apf.min_speed_mps)
        course, speed = velocity_to_setpoints(velocity, fallback_course_rad=nav.course_rad,
                                              still_below_mps=gains.still_below_mps)
        return FollowOutput(setpoint=Setpoint(course_rad=course, speed_mps=speed), velocity_xy_mps=velocity,
                            slot_error_m=float(np.hypot(*(own - goal))), source=choice.source,
                            avoiding=command is not None, events=events)

    def _peer_under(self, shape: FormationShape) -> PeerRepulsionParams:
        """The peer repulsion under ``shape`` (step 6 of the module's list)."""
        if shape.scale >= 1.0 and shape.column <= 0.0:
            return self._peer
        ratio = min(1.0, least_slot_separation_m(self.shaped_slot_fwd_stbd_m(s, shape) for s in self.slots_fwd_stbd_m)
                    / self._v_separation_m)
        ratio = max(ratio, MIN_PEER_RATIO)
        return replace(self._peer, influence_m=ratio * self._peer.influence_m,
                       safety_distance_m=ratio * self._peer.safety_distance_m)

    def _announce(self, choice: FormationChoice) -> tuple[FormationEvent, ...]:
        """The law in use, once per change of its reason."""
        if choice.reason == self._announced:
            return ()
        self._announced = choice.reason
        return (choice,)

    def restart(self) -> None:
        """FOLLOW was (re)entered: the law is announced again; an avoidance episode goes on."""
        self._announced = None
