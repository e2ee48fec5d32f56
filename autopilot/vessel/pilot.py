"""The pilot: one vessel's decisions per navigation state, put together from its parts (issue 5):
the lookout (:mod:`autopilot.formation.lookout`: the sensor's view without the peers, the chart's land),
its part in the formation (:mod:`autopilot.formation.follower` for a follower in FOLLOW,
:mod:`autopilot.formation.leader` for the leader in AUTO: found obstacles, re-planning, pace) and the
helm (:mod:`autopilot.navigation.helm`: modes, mission, controllers). Synchronous and deterministic: no
sockets, no clock of its own, so the same object flies a vessel process
(:mod:`autopilot.vessel.process`) and an in-process closed loop with the simulator's models (tests).

Per navigation state (:meth:`Pilot.step`):

1. the lookout's view at the state's time, the peers dead-reckoned to it taken out (each within
   a mask that grows with its report's age, :func:`autopilot.formation.lookout.peer_mask_m`);
2. a follower in FOLLOW: :meth:`Follower.step` gives the helm its set-point (None: keep station),
   its slot error (:attr:`Pilot.slot_error_m`, for NAMED_VALUE_FLOAT ``SLOT_ERR``) and events;
3. the leader in AUTO on a route: :meth:`Leader.look` marks what its sensor found on its chart
   (:attr:`Pilot.planning_chart`); a threat to the route asks the helm to re-plan
   (:meth:`Helm.request_replan`), the old route kept at half speed meanwhile; otherwise its pace
   (:meth:`Leader.cruise_speed_mps`) and the formation's shape (:meth:`Leader.update_shape`);
4. a follower's lost-leader failsafe (:mod:`autopilot.formation.lost_leader`), first: the
   leader's state older than ``FS_LDR_TIMEOUT`` (vessel clock) in FOLLOW takes
   ``FS_LDR_ACTION`` (HOLD and RTL through the helm's modes); heard again, back to FOLLOW;
5. the helm's rudder and throttle, its events and the formation's as STATUSTEXT events: the
   formation's typed events (:mod:`autopilot.formation.events`) travel as :class:`FormationStatus`,
   read like a :class:`HelmEvent` of kind "text", formatted only when the text is asked for.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from autopilot.navigation.chart import Chart
from autopilot.formation.follower import Follower
from autopilot.formation.slots import column_slots_fwd_stbd_m, formation_slots_fwd_stbd_m
from autopilot.formation.events import FormationEvent
from autopilot.navigation.helm import Helm, HelmEvent, HelmOutput
from autopilot.state import NavState, SectorScan
from autopilot.formation.leader import REPLAN_SPEED_FRACTION, Leader
from autopilot.formation.lookout import Lookout, expected_in_slots_xy_m
from autopilot.formation.lost_leader import LostLeaderAction, LostLeaderParams, LostLeaderState, lost_leader_decision
from autopilot.mavlink.modes import Mode
from autopilot.vessel.params import Params
from autopilot.formation.peers import PeerEstimate, PeerTable
from autopilot.scenario import Scenario


@dataclass(frozen=True)
class FormationStatus:
    """A formation event on its way to a STATUSTEXT: ``kind`` "text", ``text`` (the agreed
    format, :func:`autopilot.formation.events.statustext`) and ``severity`` (MAV_SEVERITY) as a
    :class:`HelmEvent` of kind "text" has them; ``event`` the typed event itself."""

    event: FormationEvent
    kind: str = "text"
    seq: int = 0

    @property
    def text(self) -> str:
        return self.event.text

    @property
    def severity(self) -> int:
        return self.event.severity


@dataclass(kw_only=True)
class Pilot:
    """One vessel's helm and formation role. Build with :meth:`for_vessel`."""

    sysid: int
    helm: Helm
    lookout: Lookout
    peers: PeerTable
    follower: Follower | None = None
    leader: Leader | None = None
    #: the follower's latest slot error, m (None: not following, or no leader estimate)
    slot_error_m: float | None = None
    _was_following: bool = field(default=False)
    lost_leader: LostLeaderState = field(default_factory=LostLeaderState)

    @classmethod
    def for_vessel(cls, scenario: Scenario, *, sysid: int, params: Params, helm: Helm,
                   peers: PeerTable | None = None) -> "Pilot":
        """The pilot of vessel ``sysid`` of the scenario (a follower or the leader)."""
        slots = formation_slots_fwd_stbd_m(scenario.formation, [v.sysid for v in scenario.followers])
        column = column_slots_fwd_stbd_m(slots, spacing_m=scenario.formation.spacing_m)
        leader_sysid = scenario.leader.sysid
        lookout = Lookout(chart=scenario.chart, range_m=scenario.sensing.range_m, peer_mask_m=params["PEER_MASK_M"])
        follower = leader = None
        if sysid == leader_sysid:
            leader = Leader(chart=scenario.chart, slots_fwd_stbd_m=slots, tolerance_m=scenario.formation.tolerance_m,
                            params=params, safety_distance_m=scenario.mission.safety_distance_m,
                            column_slots_fwd_stbd_m=column)
        else:
            follower = Follower(sysid=sysid, leader_sysid=leader_sysid,
                                listens_to=tuple(scenario.formation.listens_to.get(sysid, (leader_sysid,))),
                                slots_fwd_stbd_m=slots, column_slots_fwd_stbd_m=column, params=params,
                                chart=scenario.chart)
        return cls(sysid=sysid, helm=helm, lookout=lookout, peers=peers if peers is not None else PeerTable(),
                   follower=follower, leader=leader)

    @property
    def planning_chart(self) -> Chart:
        """The chart routes are planned on: the leader's has the obstacles it found."""
        return self.leader.chart if self.leader is not None else self.lookout.chart

    def set_params(self, params: Params) -> None:
        self.helm.set_params(params)
        self.lookout.peer_mask_m = params["PEER_MASK_M"]
        for part in (self.follower, self.leader):
            if part is not None:
                part.set_params(params)

    def _stale_fleet_mates_expected_xy_m(self, nav: NavState, estimates: Mapping[int, PeerEstimate]) -> list:
        """Where the fleet-mates without a fresh report are expected, in their slots about the
        leader (:func:`autopilot.formation.lookout.expected_in_slots_xy_m`): the leader knows
        itself; a follower uses its estimate of the leader (along its route when stale)."""
        if self.leader is not None:
            slots, leader_sysid = self.leader.shaped_slots_fwd_stbd_m(), self.sysid
            leader_xy, course = nav.xy_m, nav.course_rad
        else:
            follower = self.follower
            slots, leader_sysid = follower.shaped_slots_fwd_stbd_m(nav.time_s), follower.leader_sysid
            fresh = {s: e.state for s, e in estimates.items() if e.valid}
            leader = follower.leader_estimate(nav.time_s, fresh)
            if leader is None:
                return []
            leader_xy, course = leader.xy_m, leader.course_rad
        stale = [s for s in (leader_sysid, *sorted(slots)) if s != self.sysid
                 and not (s in estimates and estimates[s].valid)]
        return expected_in_slots_xy_m(leader_xy_m=leader_xy, leader_course_rad=course, slots_fwd_stbd_m=slots,
                                      sysids=stale, leader_sysid=leader_sysid)

    def _watch_leader(self, nav: NavState) -> list[HelmEvent | FormationStatus]:
        """Step 4 of the module's list: the failsafe's decision, its action and its STATUSTEXT."""
        follower = self.follower
        taken = self.lost_leader.action
        self.lost_leader, event = lost_leader_decision(
            self.lost_leader, leader_age_s=self.peers.age_s(follower.leader_sysid, nav.time_s),
            following=self.helm.mode == Mode.FOLLOW, now_s=nav.time_s,
            params=LostLeaderParams.from_params(self.helm.params))
        if event is None:
            return []
        target = None
        if self.lost_leader.lost:
            target = {LostLeaderAction.HOLD: Mode.HOLD, LostLeaderAction.RTL: Mode.RTL}.get(self.lost_leader.action)
        elif taken in (LostLeaderAction.HOLD, LostLeaderAction.RTL) and self.helm.mode == Mode[taken.name]:
            target = Mode.FOLLOW  # still in the failsafe's mode: nobody chose another meanwhile
        events: list[HelmEvent | FormationStatus] = [FormationStatus(event)]
        if target is not None and self.helm.set_mode(target) is None:
            events.append(HelmEvent(kind="mode", text=target.name))
        return events

    def step(self, nav: NavState, scan: SectorScan | None) -> HelmOutput:
        """Rudder, throttle and events for this navigation state (see the module's list)."""
        params = self.helm.params
        events: list[HelmEvent | FormationStatus] = self._watch_leader(nav) if self.follower is not None else []
        mode = self.helm.mode
        follow = cruise = None
        following = self.follower is not None and mode == Mode.FOLLOW
        if following and not self._was_following:
            self.follower.restart()
        self._was_following = following
        leading = self.leader is not None and mode == Mode.AUTO and self.helm.route_xy_m is not None
        self.slot_error_m = None
        if following or leading:
            # every peer heard, fresh or not: the lookout sizes each mask by the report's age
            estimates = self.peers.estimates(nav.time_s, params["PEER_TIMEOUT_S"])
            heard = estimates.values()
            obstacles = self.lookout.view(scan, time_s=nav.time_s, own_xy_m=nav.xy_m, heading_rad=nav.heading_rad,
                                          peers_xy_m=[e.xy_m for e in heard], peers_age_s=[e.age_s for e in heard],
                                          expected_xy_m=self._stale_fleet_mates_expected_xy_m(nav, estimates))
            if following:
                out = self.follower.step(nav=nav, peers=self.peers, obstacles=obstacles)
                follow, self.slot_error_m = out.setpoint, out.slot_error_m
                events += [FormationStatus(e) for e in out.events]
            else:
                if not self.helm.planning:
                    marks = self.leader.look(nav=nav, obstacles=obstacles, route_xy_m=self.helm.route_xy_m,
                                             segment_index=self.helm.segment_index)
                    events += [FormationStatus(m) for m in marks]
                    if any(m.threat for m in marks):
                        self.helm.request_replan(safety_distance_m=self.leader.replan_safety_distance_m(nav.xy_m))
                events += [FormationStatus(e) for e in self.leader.update_shape(
                    nav=nav, route_xy_m=self.helm.route_xy_m, segment_index=self.helm.segment_index)]
                cruise = self.leader.cruise_speed_mps(nav=nav, peers=self.peers)
                if self.helm.planning:
                    cruise = min(cruise, REPLAN_SPEED_FRACTION * params["CRUISE_SPEED"])
        out = self.helm.step(nav, follow=follow, cruise_speed_mps=cruise)
        return HelmOutput(rudder=out.rudder, throttle=out.throttle, events=tuple(events) + out.events)
