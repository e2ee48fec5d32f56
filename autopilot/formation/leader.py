"""The formation's leader, beyond flying its route (issue 5 items 7 and 8): what its own sensor
finds goes on its chart, and an obstacle that threatens the route makes it re-plan; and its
pace eases while the followers are far from their slots. Synchronous and deterministic (no
sockets, no clock): the vessel process calls it each navigation state in AUTO and carries out
what it asks (re-plan on :attr:`Leader.chart`, send the new route to the followers).

**Found obstacles** (:meth:`Leader.look`): the range sensor's returns, the peers already taken
out (:mod:`autopilot.formation.lookout`), are grouped into objects (:func:`autopilot.formation.lookout.sensed_objects`:
a disc behind the nearest return with half the returns' extent as radius). An object not
already on the chart is marked as land, a disc of its radius plus ``RPL_MARGIN``
(:meth:`autopilot.navigation.chart.Chart.with_land_discs`; each mark a
:class:`autopilot.formation.events.MarkedObstacle` event), never reaching the leader itself; if the rest
of the route (from the leader's position on) passes within ``RPL_DIST`` of its edge, the leader
re-plans from where it is around everything marked so far (``RPL_DIST = 0``: never). The paper
leaves the leader's own obstacles open (sec. V.B); the default ``RPL_DIST`` is the influence
distance, so the leader re-plans for what would make its followers avoid.

**Shape** (:meth:`Leader.update_shape`, issue 13): the formation's scale and blend to a column
from :mod:`autopilot.formation.shape_schedule`, on the scenario's chart with the found objects
as discs of their sensed extent, along the route it sails; :attr:`Leader.shape` is what it
commands (the vessel broadcasts it: :mod:`autopilot.vessel.shape_link`), and its slots
(:meth:`Leader.shaped_slots_fwd_stbd_m`) are the shaped ones.

**Pace** (:meth:`Leader.cruise_speed_mps`): ``CRUISE_SPEED`` times
:func:`autopilot.formation.consensus.leader_pace_factor` of the fresh followers' slot errors (their
positions from the peer table against their slots about the leader), with ``FORM_PACE`` per
km beyond the formation's tolerance, never below ``FORM_PACE_MIN`` of the cruise speed.

Local frame x east, y north, metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.navigation.chart import Chart
from autopilot.formation.consensus import leader_pace_factor
from autopilot.formation.events import FormationShapeChanged, MarkedObstacle
from autopilot.formation.shape_schedule import ShapeParams, ShapeSchedule
from autopilot.state import NavState
from autopilot.formation.slots import (FormationShape, column_at_first_rank_fwd_stbd_m, shaped_slot_fwd_stbd_m,
                                       slot_offset_xy_m)
from autopilot.formation.lookout import CLUSTER_LINK_M, Obstacles, SensedObject, charted, sensed_objects
from autopilot.scenario import ParamValues
from autopilot.formation.peers import PeerTable

Point = tuple[float, float]
#: While a re-plan is under way the leader keeps its route at this fraction of its speed.
REPLAN_SPEED_FRACTION = 0.5


def distance_to_polyline_m(point_xy_m: Point, polyline_xy_m: Sequence[Point]) -> float:
    """Least distance from a point to a polyline (local metres); inf for no vertex."""
    pts = np.asarray(polyline_xy_m, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return math.inf
    p = np.asarray(point_xy_m, dtype=float)
    if len(pts) == 1:
        return float(np.hypot(*(p - pts[0])))
    a, b = pts[:-1], pts[1:]
    ab = b - a
    length2 = (ab * ab).sum(axis=1)
    u = np.clip(((p - a) * ab).sum(axis=1) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
    feet = a + u[:, None] * ab
    return float(np.hypot(*(feet - p).T).min())


@dataclass(kw_only=True)
class Leader:
    """The leader's chart (as its sensor has grown it) and what it marked on it."""

    chart: Chart
    #: every follower's slot (forward_m, starboard_m) in the leader's frame
    slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    #: the formation's tolerance, m: errors within it do not slow the leader
    tolerance_m: float
    params: ParamValues
    #: the mission's FMS saturation distance, m (None: the planner's default)
    safety_distance_m: float | None = None
    marked: list[MarkedObstacle] = field(default_factory=list)
    #: every follower's slot in the column (line ahead; None: at the V's first rank's distance)
    column_slots_fwd_stbd_m: Mapping[int, tuple[float, float]] | None = None
    #: the found objects as the sensor showed them: (centre_xy_m, radius_m), without RPL_MARGIN
    found: list[tuple[Point, float]] = field(default_factory=list)
    schedule: ShapeSchedule = field(init=False)

    def __post_init__(self) -> None:
        if self.column_slots_fwd_stbd_m is None:
            self.column_slots_fwd_stbd_m = column_at_first_rank_fwd_stbd_m(self.slots_fwd_stbd_m)
        # the scenario's chart: found objects come as discs of their own extent (not RPL_MARGIN's)
        self.schedule = ShapeSchedule(chart=self.chart, v_slots_fwd_stbd_m=self.slots_fwd_stbd_m,
                                      column_slots_fwd_stbd_m=self.column_slots_fwd_stbd_m,
                                      params=ShapeParams.from_params(self.params))

    def set_params(self, params: ParamValues) -> None:
        self.params = params
        self.schedule.set_params(ShapeParams.from_params(params))

    @property
    def shape(self) -> FormationShape:
        """The shape the leader commands now (:mod:`autopilot.formation.shape_schedule`)."""
        return self.schedule.shape

    def shaped_slots_fwd_stbd_m(self) -> dict[int, tuple[float, float]]:
        """Every follower's slot under :attr:`shape` (leader frame, m)."""
        return {s: shaped_slot_fwd_stbd_m(v, self.column_slots_fwd_stbd_m[s], self.shape)
                for s, v in self.slots_fwd_stbd_m.items()}

    def update_shape(self, *, nav: NavState, route_xy_m: Sequence[Point], segment_index: int
                     ) -> tuple[FormationShapeChanged, ...]:
        """One step of the shape schedule on the route being sailed; its events."""
        return self.schedule.step(time_s=nav.time_s, xy_m=nav.xy_m, route_xy_m=route_xy_m,
                                  segment_index=segment_index, speed_mps=self.params["CRUISE_SPEED"],
                                  discs_xy_m=[c for c, _ in self.found], discs_radius_m=[r for _, r in self.found])

    def cruise_speed_mps(self, *, nav: NavState, peers: PeerTable) -> float:
        """The speed to sail the route at now (the pace; see the module's docstring), m/s."""
        p = self.params
        cruise = p["CRUISE_SPEED"]
        if p["FORM_PACE"] <= 0.0:
            return cruise
        fresh = peers.fresh(nav.time_s, p["PEER_TIMEOUT_S"])
        own = np.asarray(nav.xy_m, dtype=float)
        slots = self.shaped_slots_fwd_stbd_m()
        errors = [float(np.hypot(*(state.predicted_xy_m(nav.time_s) - own
                                   - slot_offset_xy_m(slots[s], nav.course_rad))))
                  for s, state in fresh.items() if s in slots]
        factor = leader_pace_factor(slot_errors_m=errors, pace_per_m=p["FORM_PACE"] / 1000.0,
                                    min_factor=p["FORM_PACE_MIN"], tolerance_m=self.tolerance_m)
        return cruise * factor

    def look(self, *, nav: NavState, obstacles: Obstacles, route_xy_m: Sequence[Point] | None,
             segment_index: int) -> tuple[MarkedObstacle, ...]:
        """Mark on :attr:`chart` every object the sensor shows that is not on it yet (a return the
        chart explains, within two cells of its land or off it, is the coast, not an object); returns
        the new marks (a ``threat`` one asks for a re-plan: the route ahead, from the
        leader's position through vertex ``segment_index + 1`` on, passes within ``RPL_DIST``
        of its edge)."""
        # the coast the chart shows is no obstacle to mark: in a strait every return is of it
        returns = obstacles.returns_xy_m[~charted(self.chart, obstacles.returns_xy_m)]
        if len(returns) == 0:
            return ()
        new = [o for o in sensed_objects(returns, own_xy_m=nav.xy_m) if not self._known(o)]
        if not new:
            return ()
        within_m = self.params["RPL_DIST"]
        ahead = [nav.xy_m] + list(route_xy_m[segment_index + 1:]) if route_xy_m else []
        marks = []
        for o in new:
            distance_m = math.dist(o.centre_xy_m, nav.xy_m)
            # never as far as the leader itself (the planner starts from where it is)
            radius = min(o.radius_m + self.params["RPL_MARGIN"], distance_m - 2.0 * self.chart.cell_m)
            radius = max(radius, o.radius_m)
            threat = within_m > 0.0 and bool(ahead) and (
                distance_to_polyline_m(o.centre_xy_m, ahead) - o.radius_m <= within_m)
            marks.append(MarkedObstacle(centre_xy_m=o.centre_xy_m, radius_m=radius, t_s=nav.time_s, threat=threat))
            self.found.append((o.centre_xy_m, o.radius_m))
        self.chart = self.chart.with_land_discs(np.array([m.centre_xy_m for m in marks]),
                                                np.array([m.radius_m for m in marks]))
        self.marked.extend(marks)
        return tuple(marks)

    def replan_safety_distance_m(self, xy_m: Point) -> float:
        """The FMS saturation distance for a re-plan from ``xy_m``: the mission's, but at most
        80 % of the clearance from there to the nearest marked obstacle's edge. The speed map is
        then 1 where the leader is, so the new route goes round the obstacle from here instead
        of first running from it (back the way it came), m."""
        from autopilot.navigation.planner import DEFAULT_SAFETY_DISTANCE_M

        mission = self.safety_distance_m if self.safety_distance_m is not None else DEFAULT_SAFETY_DISTANCE_M
        clearance = min((math.dist(xy_m, m.centre_xy_m) - m.radius_m for m in self.marked), default=math.inf)
        return max(2.0 * self.chart.cell_m, min(mission, 0.8 * clearance))

    def _known(self, o: SensedObject) -> bool:
        return any(math.dist(o.nearest_xy_m, m.centre_xy_m) <= m.radius_m + CLUSTER_LINK_M for m in self.marked)
