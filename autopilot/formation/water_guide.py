"""A follower's guide in confined water (issue 13): its slot moved to safe water, the way to it
by water when the straight way is blocked, and the APF left to the obstacles the chart does not
show. One :class:`WaterGuide` per follower on a chart with land (on open water there is
nothing to guide and the follower does as before); :meth:`WaterGuide.guide` each step, right
after the slot is known.

1. **The safe slot** (:func:`autopilot.formation.safe_water.safe_slot_xy_m`): at least
   ``FORM_LAND_SAFE`` from land, and from the edges of the objects the follower's own sensor
   shows now (:func:`autopilot.formation.lookout.sensed_objects` of the returns the chart does
   not explain). Its velocity, fed forward to the consensus, is that of the safe slot:
   ``(safe(x + v tau) - safe(x)) / tau`` with ``x, v`` the slot and its velocity and ``tau`` =
   :data:`SLOT_RATE_TAU_S` (a slot sliding round a headland turns with the coast), at most
   twice the slot's own speed.
2. **The water way** (:class:`autopilot.formation.water_way.WaterWay`, :meth:`WaterGuide.way_unit_xy`):
   when the straight way to the safe slot, or the consensus velocity's way ahead, passes within
   the hull plus a margin of land, a unit vector along the way round.
3. **Land has the last word** (:meth:`WaterGuide.keep_off_land`): a commanded velocity whose way
   ahead (at least ``lookahead_m`` of it, however slow) passes within the hull plus the margin of
   land (the APF's or the peers' push) is turned along the water way, at its speed; and within
   the hull plus the margin of land it has no component toward the nearest land (it slides along
   the coast), plus ``APF_SPD_MIN`` away from it scaled by how far inside it is. While the
   vessel's own motion (its velocity over ground, which lags the command in a turn) heads within
   that of land, the commanded speed is at most ``APF_SPD_MIN``, so that it turns tightly
   instead of carrying its way onto the coast.
4. **The APF's obstacles**: the chart's land and the sensor's returns on it (within
   :data:`CHARTED_RETURN_CELLS` cells of land, or off the chart, whose edge the sensor sees as a
   coast) are taken out: land is kept off by the safe slot and the water way, which know where it
   is; left in, its repulsion (about 20 m/s 60 m from a coast) would hold the follower far from a
   slot that the water allows.

Local frame, x east, y north, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autopilot.formation.lookout import Obstacles, charted, sensed_objects, without_charted_land
from autopilot.formation.safe_water import SafeWater, safe_slot_xy_m
from autopilot.formation.water_way import WaterWay, WaterWayParams
from autopilot.navigation.chart import Chart
#: The safe slot's velocity is its motion over this time ahead, s (a few cells at cruise speed:
#: the projection is smooth along a coast, a cell's step where it takes the nearest safe cell).
SLOT_RATE_TAU_S = 5.0


@dataclass(frozen=True, kw_only=True, eq=False)
class WaterGuidance:
    """One step's guidance: ``goal_xy_m`` the safe slot (``moved`` if it is not the slot), its
    velocity ``goal_velocity_xy_mps`` (m/s; the slot's when neither it nor where it is going is
    moved), and the ``obstacles`` for the APF (the chart's land taken out)."""

    goal_xy_m: np.ndarray
    moved: bool
    goal_velocity_xy_mps: np.ndarray
    obstacles: Obstacles


@dataclass(kw_only=True)
class WaterGuide:
    """One follower's safe water (per ``FORM_LAND_SAFE``, built on first use) and water way."""

    chart: Chart
    land_safe_m: float
    way_params: WaterWayParams = field(default_factory=WaterWayParams)
    _safe: SafeWater | None = None
    _way: WaterWay | None = None

    def __post_init__(self) -> None:
        self._way = WaterWay(chart=self.chart, params=self.way_params)

    def set_land_safe(self, land_safe_m: float) -> None:
        """A new FORM_LAND_SAFE: the safe-water table is made again when next needed."""
        if land_safe_m != self.land_safe_m:
            self.land_safe_m, self._safe = land_safe_m, None

    @property
    def safe(self) -> SafeWater:
        """The chart's safe water at ``land_safe_m`` (its table computed on first use)."""
        if self._safe is None:
            self._safe = SafeWater(chart=self.chart, clearance_m=self.land_safe_m)
        return self._safe

    def guide(self, *, t_s: float, own_xy_m, goal_xy_m, goal_velocity_xy_mps, obstacles: Obstacles) -> WaterGuidance:
        """The module's steps 1 and 4 for the follower at ``own_xy_m`` whose slot is ``goal_xy_m``
        moving at ``goal_velocity_xy_mps`` (m/s)."""
        seen = without_charted_land(self.chart, obstacles)
        discs = sensed_objects(seen.returns_xy_m, own_xy_m=(float(own_xy_m[0]), float(own_xy_m[1])))
        centres, radii = [d.centre_xy_m for d in discs], [d.radius_m for d in discs]
        goal, moved = safe_slot_xy_m(self.safe, goal_xy_m, discs_xy_m=centres, discs_radius_m=radii)
        v = np.asarray(goal_velocity_xy_mps, dtype=float)
        ahead, ahead_moved = safe_slot_xy_m(self.safe, np.asarray(goal_xy_m, dtype=float) + SLOT_RATE_TAU_S * v,
                                            discs_xy_m=centres, discs_radius_m=radii)
        if moved or ahead_moved:
            rate = (ahead - goal) / SLOT_RATE_TAU_S
            speed, cap = float(np.hypot(*rate)), 2.0 * float(np.hypot(*v))
            v = rate if speed <= cap else rate * (cap / speed)
        return WaterGuidance(goal_xy_m=goal, moved=moved, goal_velocity_xy_mps=v, obstacles=seen)

    def way_unit_xy(self, *, t_s: float, own_xy_m, goal_xy_m, velocity_xy_mps) -> np.ndarray | None:
        """Step 2: the water way's direction when the straight way to the (safe) slot or the way
        ahead at ``velocity_xy_mps`` (m/s) is blocked; None when both are clear."""
        if not self._way.blocked(own_xy_m=own_xy_m, slot_xy_m=goal_xy_m, velocity_xy_mps=velocity_xy_mps):
            return None
        return self._way.direction(t_s=t_s, own_xy_m=own_xy_m, slot_xy_m=goal_xy_m)

    def keep_off_land(self, *, t_s: float, own_xy_m, goal_xy_m, velocity_xy_mps, moving_xy_mps,
                      push_mps: float) -> np.ndarray:
        """Step 3: the commanded velocity (m/s) kept off land; ``moving_xy_mps`` the vessel's
        velocity over ground now, ``push_mps`` the speed away from land at the hull's radius
        from it and the speed to turn at (the APF's least speed)."""
        v = np.asarray(velocity_xy_mps, dtype=float)
        own = np.asarray(own_xy_m, dtype=float).reshape(2)
        p = self.way_params
        speed = float(np.hypot(*v))
        if self._way.blocked(own_xy_m=own, velocity_xy_mps=self._ahead(v)):
            way = self._way.direction(t_s=t_s, own_xy_m=own, slot_xy_m=goal_xy_m)
            v = v if way is None else way * speed
        if speed > push_mps and self._way.blocked(own_xy_m=own, velocity_xy_mps=self._ahead(moving_xy_mps)):
            v = v * (push_mps / speed)
        land = self.safe.nearest_land_xy_m(own)
        if land is None:
            return v
        away = own - land
        clearance = float(np.hypot(*away))
        if clearance >= p.keep_clear_m or clearance <= 0.0:
            return v
        n = away / clearance
        closing = float(v @ n)
        if closing < 0.0:
            v = v - closing * n
        inside = min((p.keep_clear_m - clearance) / p.margin_m, 1.0)
        return v + push_mps * inside * n

    def _ahead(self, velocity_xy_mps) -> np.ndarray:
        """The velocity whose ``ahead_s`` is the way ahead: itself, or stretched to cover at
        least ``lookahead_m`` however slow."""
        p = self.way_params
        v = np.asarray(velocity_xy_mps, dtype=float)
        speed = float(np.hypot(*v))
        return v if speed * p.ahead_s >= p.lookahead_m or speed <= 0.0 else v * (p.lookahead_m / (speed * p.ahead_s))

    def safe_slot_xy_m(self, xy_m) -> np.ndarray:
        """Another vessel's slot in safe water, the chart only (for the consensus's neighbours)."""
        return safe_slot_xy_m(self.safe, xy_m)[0]
