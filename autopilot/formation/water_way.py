"""The water-only way to a slot (issue 13): a follower whose straight way to its slot passes
too close to land goes round by water, down an arrival-time field of the slot's neighbourhood,
instead of leaning on the APF against the coast.

**When** (:meth:`WaterWay.blocked`, :func:`straight_way_clear`): the segment from the follower
to its (safe) slot, or the one its commanded velocity covers in ``ahead_s`` (the slot's own
motion along a coast is not in the consensus's feed-forward: the velocity may point at a
headland while the slot slides round it), passes closer than ``hull_radius_m + margin_m`` to land
(the chart's clearance, :func:`autopilot.navigation.planner.min_clearance_m`).

**The field** (:func:`way_field`): on a window of the chart around the follower and the slot
(their bounding box grown by ``window_pad_m``, or half their distance if more), fast marching
(scikit-fmm, the route planner's marching pass) solves ``|grad T| W = 1`` outward from the slot's
cell over the speed map

    W = clip((d - hull_radius_m) / margin_m, SPEED_FLOOR, 1)   on water,   0 on land,

with ``d`` the distance from a cell centre to land (``EDT - c/2``, as the planner measures it):
full speed from ``hull + margin`` off the coast, slower toward the hull's radius, so the way keeps
the margin where the water allows and never crosses land. A follower the window's water does not
connect to the slot tries a window twice as large, then four times, then the whole chart.

**The direction** (:func:`way_direction`): the planner's gradient descent
(:func:`autopilot.navigation.descent.descend`) of ``T`` from the follower to the slot, and the
point ``lookahead_m`` along that path (nearer if the chord to it cuts a headland); the follower
steers for it.

**The cache** (:class:`WaterWay`, one per follower): the field is recomputed only when the slot
has moved more than ``recompute_cells`` cells from where it was marched from, when it is older
than ``recompute_s``, or when the follower is outside its window or not reached by it.

Local frame, x east, y north, metres; times the vessel's simulation seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.vectors import require, require_positive
from autopilot.navigation.chart import Chart
from autopilot.navigation.descent import descend
from autopilot.navigation.planner import (CLEARANCE_SAMPLE_CELLS, DESCENT_STEP_CELLS, _march, cells_of, clearance_near_m,
                                         sample_polyline_m)

#: Least speed-map value on water (within the hull's radius of land), dimensionless: a way
#: through such water costs 1 / SPEED_FLOOR times free water, so it is taken only if no other is.
SPEED_FLOOR = 0.02
#: Window growth tried when the window's water does not connect the follower to its slot.
WINDOW_GROWTH = (1.0, 2.0, 4.0)


@dataclass(frozen=True, kw_only=True)
class WaterWayParams:
    """The water-only way's geometry and cache rules."""

    #: the hull's radius, m (the simulated vessel's collision radius, 7.5 m)
    hull_radius_m: float = 7.5
    #: the way keeps this beyond the hull's radius from land where it can, m
    margin_m: float = 30.0
    #: the window is the follower's and slot's bounding box grown by this (or half their distance), m
    window_pad_m: float = 300.0
    #: the field is marched again when the slot moved more than this many cells from its goal
    recompute_cells: float = 2.0
    #: ... or when it is this old, s
    recompute_s: float = 5.0
    #: the follower steers for the point this far along the way, m
    lookahead_m: float = 60.0
    #: the way ahead is where the commanded velocity takes the follower in this long, s
    ahead_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("margin_m", "window_pad_m", "recompute_cells", "recompute_s", "lookahead_m", "ahead_s"):
            require_positive(name, getattr(self, name))
        require(math.isfinite(self.hull_radius_m) and self.hull_radius_m >= 0.0,
                f"hull_radius_m must be >= 0 and finite, got {self.hull_radius_m!r}")

    @property
    def keep_clear_m(self) -> float:
        """The straight way is blocked when it passes closer than this to land, m."""
        return self.hull_radius_m + self.margin_m


@dataclass(frozen=True, kw_only=True, eq=False)
class WayField:
    """An arrival-time field toward ``slot_xy_m`` on a window of the chart: cells ``[iy, ix]``
    of the window, its lower-left corner ``origin_xy_m``, ``t_cells`` (T in cells of free-water
    travel; meaningful where ``valid``), made at ``t_s``."""

    slot_xy_m: tuple[float, float]
    origin_xy_m: tuple[float, float]
    cell_m: float
    t_cells: np.ndarray
    valid: np.ndarray
    t_s: float

    def uv_of(self, xy_m: ArrayLike) -> np.ndarray:
        """Window grid units (cell ``[iy, ix]`` centred at ``(ix, iy)``) of a local point."""
        p = np.asarray(xy_m, dtype=float).reshape(2)
        return np.array([(p[0] - self.origin_xy_m[0]) / self.cell_m - 0.5,
                         (p[1] - self.origin_xy_m[1]) / self.cell_m - 0.5])

    def reaches(self, xy_m: ArrayLike) -> bool:
        """True if the point is in the window on a cell the march reached."""
        u, v = self.uv_of(xy_m)
        ix, iy = int(math.floor(u + 0.5)), int(math.floor(v + 0.5))
        ny, nx = self.valid.shape
        return 0 <= ix < nx and 0 <= iy < ny and bool(self.valid[iy, ix])


def straight_way_clear(chart: Chart, from_xy_m: ArrayLike, to_xy_m: ArrayLike, *, clearance_m: float) -> bool:
    """True if the segment keeps at least ``clearance_m`` from land (always on a chart
    without land)."""
    if not chart.land.any():
        return True
    pts = np.array([np.asarray(from_xy_m, dtype=float).reshape(2), np.asarray(to_xy_m, dtype=float).reshape(2)])
    # a predicate, not the least clearance: only samples whose distance-field lower bound
    # (EDT - sqrt(2) cells) is below the threshold are measured, and only within it (the exact
    # least clearance of a long clear way costs milliseconds, many times per step)
    samples = sample_polyline_m(pts, CLEARANCE_SAMPLE_CELLS * chart.cell_m)
    iy, ix = cells_of(chart, samples)
    lower_m = chart.distance_to_land_m[iy, ix] - math.sqrt(2.0) * chart.cell_m
    close = samples[lower_m < clearance_m]
    if not len(close):
        return True
    return bool(clearance_near_m(chart, close, within_m=clearance_m).min() >= clearance_m)


def way_speed_map(distance_to_land_m: np.ndarray, *, cell_m: float, params: WaterWayParams) -> np.ndarray:
    """The speed map W of the module's docstring from the chart's distance field (a window of
    it), dimensionless."""
    d = distance_to_land_m - 0.5 * cell_m
    w = np.clip((d - params.hull_radius_m) / params.margin_m, SPEED_FLOOR, 1.0)
    w[distance_to_land_m <= 0.0] = 0.0
    return w


def way_field(chart: Chart, *, from_xy_m: ArrayLike, slot_xy_m: ArrayLike, params: WaterWayParams,
              t_s: float) -> WayField | None:
    """The field toward the slot on the smallest window (:data:`WINDOW_GROWTH`, then the whole
    chart) whose water connects ``from_xy_m`` to it; None if the slot is off the chart or on land
    or no window connects them."""
    a = np.asarray(from_xy_m, dtype=float).reshape(2)
    b = np.asarray(slot_xy_m, dtype=float).reshape(2)
    if not chart.contains((b[0], b[1])) or chart.is_land((b[0], b[1])):
        return None
    ny, nx = chart.shape
    pad = max(params.window_pad_m, 0.5 * math.dist(a, b))
    windows = []
    for growth in WINDOW_GROWTH:
        lo, hi = np.minimum(a, b) - growth * pad, np.maximum(a, b) + growth * pad
        iy0, ix0 = chart.cell_of((lo[0], lo[1]))
        iy1, ix1 = chart.cell_of((hi[0], hi[1]))
        windows.append((max(iy0, 0), max(ix0, 0), min(iy1 + 1, ny), min(ix1 + 1, nx)))
    windows.append((0, 0, ny, nx))
    tried = set()
    for window in windows:
        if window in tried:
            continue
        tried.add(window)
        iy0, ix0, iy1, ix1 = window
        speed = way_speed_map(chart.distance_to_land_m[iy0:iy1, ix0:ix1], cell_m=chart.cell_m, params=params)
        giy, gix = chart.cell_of((b[0], b[1]))
        t_cells, valid = _march(speed, (giy - iy0, gix - ix0))
        x0, y0 = chart.origin_xy_m
        marched = WayField(slot_xy_m=(float(b[0]), float(b[1])),
                         origin_xy_m=(x0 + ix0 * chart.cell_m, y0 + iy0 * chart.cell_m),
                         cell_m=chart.cell_m, t_cells=t_cells, valid=valid, t_s=t_s)
        if marched.reaches(a):
            return marched
    return None


def way_path_xy_m(way: WayField, from_xy_m: ArrayLike) -> np.ndarray:
    """The descent of the field's T from ``from_xy_m`` (reached by it) to its slot, N x 2 local
    metres (first the start, last the slot)."""
    uv = descend(way.t_cells, way.valid, way.uv_of(from_xy_m), way.uv_of(way.slot_xy_m),
                 DESCENT_STEP_CELLS)
    x0, y0 = way.origin_xy_m
    return np.column_stack((x0 + (uv[:, 0] + 0.5) * way.cell_m, y0 + (uv[:, 1] + 0.5) * way.cell_m))


def way_direction(way: WayField, own_xy_m: ArrayLike, *, chart: Chart, params: WaterWayParams) -> np.ndarray | None:
    """Unit vector (east, north) from the follower toward the point ``lookahead_m`` along its
    way (the slot if nearer), or half as far, a quarter ..., down to one cell, if the chord to it
    would pass closer than ``keep_clear_m`` to land (round a headland the chord cuts the corner);
    None if the field does not reach the follower or it is at the slot."""
    if not way.reaches(own_xy_m):
        return None
    own = np.asarray(own_xy_m, dtype=float).reshape(2)
    path = way_path_xy_m(way, own)
    arc = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))))
    ahead_m = params.lookahead_m
    while True:
        target = path[min(int(np.searchsorted(arc, ahead_m)), len(path) - 1)]
        if ahead_m <= way.cell_m or straight_way_clear(chart, own, target, clearance_m=params.keep_clear_m):
            break
        ahead_m *= 0.5
    to = target - own
    norm = float(np.hypot(*to))
    return to / norm if norm > 1e-9 else None


@dataclass(kw_only=True)
class WaterWay:
    """A follower's water-only way: the chart, the parameters and the field in use, ``way`` (see
    the module's docstring for when it is marched again)."""

    chart: Chart
    params: WaterWayParams = field(default_factory=WaterWayParams)
    way: WayField | None = None

    def blocked(self, *, own_xy_m: ArrayLike, slot_xy_m: ArrayLike | None = None,
                velocity_xy_mps: ArrayLike | None = None) -> bool:
        """True if the straight way to the slot, or the way ahead at the velocity, passes within
        ``keep_clear_m`` of land (either None: not checked)."""
        p, own = self.params, np.asarray(own_xy_m, dtype=float).reshape(2)
        ends = [] if slot_xy_m is None else [np.asarray(slot_xy_m, dtype=float).reshape(2)]
        if velocity_xy_mps is not None:
            ends.append(own + p.ahead_s * np.asarray(velocity_xy_mps, dtype=float).reshape(2))
        return any(not straight_way_clear(self.chart, own, end, clearance_m=p.keep_clear_m) for end in ends)

    def direction(self, *, t_s: float, own_xy_m: ArrayLike, slot_xy_m: ArrayLike) -> np.ndarray | None:
        """Where to steer by water for the slot (a unit vector, east/north; the field marched
        again as the module's docstring says); None if no water way is known or the follower
        is at the slot."""
        p = self.params
        f = self.way
        if (f is None or t_s - f.t_s >= p.recompute_s or not f.reaches(own_xy_m)
                or math.dist(f.slot_xy_m, np.asarray(slot_xy_m, dtype=float)) > p.recompute_cells * self.chart.cell_m):
            f = self.way = way_field(self.chart, from_xy_m=own_xy_m, slot_xy_m=slot_xy_m, params=p, t_s=t_s)
        if f is None:
            return None
        return way_direction(f, own_xy_m, chart=self.chart, params=p)
