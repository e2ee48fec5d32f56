"""The formation leader's global route: the Fast Marching Method (FMM, paper sec. II.A) and the
Fast Marching Square method (FMS, paper sec. II.B) on a :class:`~autopilot.navigation.chart.Chart`.

Both solve the eikonal equation (paper eq. 1)

    |grad T(x, y)| W(x, y) = 1

by fast marching (scikit-fmm) outward from the goal, then descend the arrival time ``T`` from
the start, which has one minimum only, the goal.

* **FMM** (sec. II.A): ``W = 1`` on water, land masked. ``T`` is the geodesic distance to the
  goal and the route is the shortest one; it grazes the coast.
* **FMS** (sec. II.B, steps 1-4): step 1, the chart is the binary grid; step 2, a first pass
  from every land cell gives the distance to land ``d`` and so the speed map
  ``W = min(d / d_sat, 1)``, saturated as the FM2 literature does (Valero-Gomez, Gomez, Garrido
  and Moreno 2013): beyond ``d_sat`` (``safety_distance_m``) the vessel is at full speed, so the
  route keeps clear of land but takes no Voronoi detours; step 3, the second pass from the goal
  over ``W``; step 4, gradient descent from the start.
* **direct**: the straight legs, checked against land.

The first pass is the chart's exact Euclidean distance transform (``Chart.distance_to_land_m``,
scipy's EDT), not a marching pass: measured against ``skfmm.distance`` it is 6-20 times faster
and gives the same route, the two dense paths never more than half a cell apart
(``benchmarks/bench_planner.py`` prints both). ``d`` is taken as the
distance from a cell centre to the nearest land cell's edge, ``EDT - cell/2``, which is what
``skfmm.distance`` measures from a zero contour on the cell faces.

Frames and units. Inputs and outputs are local metres, x east, y north (the scenario's frame).
Inside, the planner works in grid units ``u = (x - x0) / c - 1/2``, ``v = (y - y0) / c - 1/2``
(``(x0, y0)`` the chart's lower-left corner, ``c`` its cell size), so that cell ``[iy, ix]`` has
its centre at ``(u, v) = (ix, iy)``; the marching passes run with ``dx = 1`` and ``T`` is in
cells of free-water travel (multiply by ``c`` for metres, i.e. seconds at a top speed of 1 m/s).

The descent follows ``-grad T`` of the bilinear interpolant of ``T`` between cell centres, in
steps of half a cell, and stays inside the *safe region*: the squares between four reached
water cell centres and the segments between two 4-adjacent ones. Every point of that region is
at least half a cell from land, so the dense path never steps into land. Where the gradient step
would leave the region the path slides along its edge, and failing that takes one step of
discrete steepest descent between cell centres. ``T`` decreases strictly along the path (every
marched cell has a 4-neighbour of smaller ``T``: fast marching freezes cells in increasing
``T``), so the descent ends at the goal from every start that water connects to it, in a
bounded number of steps.

The dense path is then reduced (Douglas-Peucker on clearance rather than on deviation): a
shortcut between two dense points is kept if it crosses no land cell and its clearance stays at
least the least clearance of the dense stretch it replaces, less ``REDUCTION_TOLERANCE_CELLS``.

Pure functions; no module-level mutable state; no plotting here (see ``autopilot.ground.figures``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import skfmm
from scipy import ndimage

from autopilot.navigation.chart import Chart

METHODS = ("fms", "fmm", "direct")

#: FMS saturation distance used when none is given, metres. Beyond it from land the speed map
#: is 1; a V of five at 200 m spacing spreads 200 m either side of the leader's track, so this
#: keeps the whole formation off the coast where the water allows it. README, "Route planner",
#: has the measured length / clearance trade-off for other values.
DEFAULT_SAFETY_DISTANCE_M = 300.0
#: Least speed on water (scikit-fmm masks cells whose speed is below machine epsilon). Water
#: cells are at least half a cell from land, so W >= cell / (2 d_sat) there; the saturation
#: distance is capped at ``cell / (2 W_FLOOR)`` so that W never falls below this.
W_FLOOR = 1e-6
#: Gradient-descent step, cells.
DESCENT_STEP_CELLS = 0.5
#: A descent step is taken only if T falls by at least this fraction of its length (free water
#: falls by the full length or more, since |grad T| = 1 / W >= 1): this bounds the step count.
MIN_DECREASE_FRACTION = 0.1
#: A waypoint shortcut may lose at most this much clearance against the dense path, cells.
REDUCTION_TOLERANCE_CELLS = 0.1
#: Spacing of the clearance samples along a segment, cells.
CLEARANCE_SAMPLE_CELLS = 0.25

_SQRT2 = math.sqrt(2.0)


class PlanInputError(ValueError):
    """Bad input to the planner: a start or goal on land, off the chart or not finite, an unknown
    method, a non-positive safety distance. ``str()`` is one line (the CLI exits 2)."""


class NoRouteError(RuntimeError):
    """Water does not connect the goal to the start, or a ``direct`` leg crosses land (the CLI
    exits 1, "no route")."""


@dataclass(frozen=True, kw_only=True, eq=False)
class Route:
    """A planned route, local metres (x east, y north)."""

    method: str  # "fms" | "fmm" | "direct"
    waypoints_xy_m: np.ndarray  # (K, 2) reduced waypoints; first = start, last = goal
    dense_xy_m: np.ndarray  # (N, 2) the dense gradient-descent path
    length_m: float  # length of the waypoint polyline
    min_clearance_m: float  # least Chart.clearance_m along the waypoint polyline; inf without land
    plan_time_s: float  # wall time the planning took


@dataclass(frozen=True, kw_only=True, eq=False)
class PlanFields:
    """The fields of one marching pass towards ``goal_xy_m``, for pictures and inspection.

    Arrays are indexed ``[iy, ix]`` like ``Chart.land`` (row 0 south).
    """

    method: str  # "fms" or "fmm"
    goal_xy_m: tuple[float, float]
    safety_distance_m: float | None  # d_sat of the FMS speed map; None for FMM
    speed_map: np.ndarray  # W, dimensionless in [0, 1]; 0 on land (FMM: 1 on water)
    arrival_time_s: np.ndarray  # T from the goal, seconds at a top speed of 1 m/s (= metres of
    #                             free-water travel); nan on land and where water does not reach


# ------------------------------------------------------------------------------------------------
# Public API
# ------------------------------------------------------------------------------------------------
def plan_route(
    chart: Chart,
    *,
    start_xy_m,
    goal_xy_m,
    method: str = "fms",
    safety_distance_m: float | None = None,
) -> Route:
    """Plan one leg from ``start_xy_m`` to ``goal_xy_m`` (local metres) on ``chart``.

    ``method`` is "fms" (sec. II.B), "fmm" (sec. II.A) or "direct" (the straight leg).
    ``safety_distance_m`` is the FMS saturation distance d_sat (W = min(d / d_sat, 1)); None
    takes :data:`DEFAULT_SAFETY_DISTANCE_M`. Raises :class:`PlanInputError` for bad input and
    :class:`NoRouteError` when there is no route.
    """
    return plan_mission_route(chart, start_xy_m=start_xy_m, waypoints_xy_m=[goal_xy_m],
                              method=method, safety_distance_m=safety_distance_m)


def plan_mission_route(
    chart: Chart,
    *,
    start_xy_m,
    waypoints_xy_m,
    method: str = "fms",
    safety_distance_m: float | None = None,
) -> Route:
    """Plan the legs start -> wp1 -> wp2 -> ... and join them into one route whose waypoint list
    keeps every mission waypoint (local metres). The speed map is computed once for all legs;
    each leg has its own marching pass from its goal. Errors as :func:`plan_route`; an error
    names the leg's end point ("waypoint 2")."""
    t0 = time.perf_counter()
    method = _check_method(method)
    d_sat_m = _check_safety_distance(safety_distance_m) if method == "fms" else None
    start = _check_point(chart, start_xy_m, "start")
    goals = [_check_point(chart, p, f"waypoint {k + 1}") for k, p in enumerate(_as_points(waypoints_xy_m))]
    if not goals:
        raise PlanInputError("no waypoints: a route needs at least one goal")

    speed = None if method == "direct" else speed_map(chart, method=method, safety_distance_m=d_sat_m)
    wps: list[np.ndarray] = [np.asarray([start])]
    dense: list[np.ndarray] = [np.asarray([start])]
    leg_start = start
    for k, goal in enumerate(goals):
        name = f"waypoint {k + 1}" if len(goals) > 1 else "goal"
        if method == "direct":
            leg_dense_uv = np.array([_to_uv(chart, leg_start), _to_uv(chart, goal)])
            if not _segment_on_water(chart.land, leg_dense_uv[0], leg_dense_uv[1]):
                raise NoRouteError(f"the straight leg to {name} {_fmt(goal)} crosses land; "
                                   "use the fms (or fmm) planner")
            leg_wps_uv = leg_dense_uv
        else:
            leg_dense_uv = _plan_leg_uv(chart, speed, leg_start, goal, name)
            leg_wps_uv = _reduce(chart, leg_dense_uv)
        for out, uv in ((wps, leg_wps_uv), (dense, leg_dense_uv)):
            xy = _to_xy(chart, uv)
            xy[-1] = goal  # exactly the mission point (the grid round trip loses the last bits)
            out.append(xy[1:])
        leg_start = goal
    waypoints = np.concatenate(wps)
    dense_xy = np.concatenate(dense)
    return Route(
        method=method,
        waypoints_xy_m=_readonly(waypoints),
        dense_xy_m=_readonly(dense_xy),
        length_m=polyline_length_m(waypoints),
        min_clearance_m=min_clearance_m(chart, waypoints),
        plan_time_s=time.perf_counter() - t0,
    )


def speed_map(chart: Chart, *, method: str = "fms", safety_distance_m: float | None = None) -> np.ndarray:
    """The speed map W ``[iy, ix]``, dimensionless, 0 on land.

    FMS (sec. II.B step 2): ``W = min(d / d_sat, 1)`` with ``d`` the distance from the cell centre
    to the nearest land cell's edge (``Chart.distance_to_land_m - cell/2``) and ``d_sat`` =
    ``safety_distance_m`` (None: :data:`DEFAULT_SAFETY_DISTANCE_M`); on water
    ``W >= W_FLOOR``. FMM: 1 on water. A chart with no land has W = 1 everywhere.
    """
    method = _check_method(method)
    if method == "fmm":
        return np.logical_not(chart.land).astype(np.float64)
    if method != "fms":
        raise PlanInputError(f"method {method!r} has no speed map")
    d_sat_m = min(_check_safety_distance(safety_distance_m), 0.5 * chart.cell_m / W_FLOOR)
    # W = clip((EDT - c/2) / d_sat, 0, 1): land (EDT = 0) clips to 0, water to >= c / (2 d_sat)
    w = np.multiply(chart.distance_to_land_m, 1.0 / d_sat_m)
    np.subtract(w, 0.5 * chart.cell_m / d_sat_m, out=w)
    np.clip(w, 0.0, 1.0, out=w)
    return w


def plan_fields(
    chart: Chart, *, goal_xy_m, method: str = "fms", safety_distance_m: float | None = None
) -> PlanFields:
    """The speed map and the arrival-time field of the marching pass from ``goal_xy_m`` (paper
    figures 12 and 14): for pictures; :func:`plan_route` does not need it."""
    method = _check_method(method)
    if method == "direct":
        raise PlanInputError("the direct method has no marching fields")
    d_sat_m = _check_safety_distance(safety_distance_m) if method == "fms" else None
    goal = _check_point(chart, goal_xy_m, "goal")
    w = speed_map(chart, method=method, safety_distance_m=d_sat_m)
    t_cells, valid = _march(w, chart.cell_of(goal))
    # T of the march starts at -1/(2 W) in the goal cell: shift it so that T(goal) = 0
    giy, gix = chart.cell_of(goal)
    arrival = np.where(valid, (t_cells - t_cells[giy, gix]) * chart.cell_m, np.nan)
    return PlanFields(method=method, goal_xy_m=goal, safety_distance_m=d_sat_m,
                      speed_map=_readonly(w), arrival_time_s=_readonly(arrival))


def polyline_length_m(points_xy_m: np.ndarray) -> float:
    """Length of a polyline (N x 2, metres)."""
    pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


def min_clearance_m(chart: Chart, points_xy_m: np.ndarray) -> float:
    """Least clearance to land along a polyline (N x 2, local metres): ``Chart.clearance_m``
    (distance to the nearest land cell's square, 0 on land) sampled every
    ``CLEARANCE_SAMPLE_CELLS`` cells and at the vertices; inf on a chart without land.

    Only samples that can hold the minimum are measured: with ``D`` the distance from a sample's
    cell centre to the nearest land cell centre (the EDT) and ``c`` the cell size, the clearance
    lies in ``[D - sqrt(2) c, D + (sqrt(2) - 1) c / 2]``; samples whose lower bound exceeds the
    least upper bound are skipped, and the others are measured exactly against the land cells
    near them (:func:`clearance_near_m`). The result equals measuring every sample.
    """
    if not chart.land.any():
        return math.inf
    samples = _sample_polyline(np.asarray(points_xy_m, dtype=float).reshape(-1, 2),
                               CLEARANCE_SAMPLE_CELLS * chart.cell_m)
    iy, ix = _cells_of(chart, samples)
    d = chart.distance_to_land_m[iy, ix]
    least_upper_m = float((d + (0.5 * _SQRT2 - 0.5) * chart.cell_m).min())
    candidates = samples[d - _SQRT2 * chart.cell_m <= least_upper_m]
    return float(clearance_near_m(chart, candidates, within_m=least_upper_m).min())


def clearance_near_m(chart: Chart, points_xy_m: np.ndarray, *, within_m: float) -> np.ndarray:
    """``Chart.clearance_m`` of points (N x 2, local metres), exact where it is at most
    ``within_m``; larger clearances come back as some value > ``within_m`` (possibly inf).

    Measures the distance to every land cell square within ``within_m`` + 1.5 cells of each
    point's cell: no spatial index to build, so it is cheap for few points on a large chart.
    """
    pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
    ny, nx = chart.shape
    c = chart.cell_m
    x0, y0 = chart.origin_xy_m
    r = int(math.ceil(within_m / c + 1.5))
    offsets = np.arange(-r, r + 1)
    out = np.empty(len(pts))
    chunk = max(1, 200_000 // len(offsets) ** 2)
    for s in range(0, len(pts), chunk):
        p = pts[s:s + chunk]
        iy, ix = _cells_of(chart, p)
        wy, wx = iy[:, None] + offsets, ix[:, None] + offsets  # (n, w) window rows and columns
        inside_y, inside_x = (wy >= 0) & (wy < ny), (wx >= 0) & (wx < nx)
        land = chart.land[np.clip(wy, 0, ny - 1)[:, :, None], np.clip(wx, 0, nx - 1)[:, None, :]]
        land &= inside_y[:, :, None] & inside_x[:, None, :]
        gap_y = np.maximum(np.abs(p[:, 1:2] - (y0 + (wy + 0.5) * c)) - 0.5 * c, 0.0)
        gap_x = np.maximum(np.abs(p[:, 0:1] - (x0 + (wx + 0.5) * c)) - 0.5 * c, 0.0)
        d2 = np.where(land, gap_y[:, :, None] ** 2 + gap_x[:, None, :] ** 2, np.inf)
        out[s:s + chunk] = np.sqrt(d2.min(axis=(1, 2)))
    return out


# ------------------------------------------------------------------------------------------------
# Input checks
# ------------------------------------------------------------------------------------------------
def _check_method(method: str) -> str:
    if method not in METHODS:
        raise PlanInputError(f"unknown planner method {method!r}: one of {', '.join(METHODS)}")
    return method


def _check_safety_distance(safety_distance_m: float | None) -> float:
    if safety_distance_m is None:
        return DEFAULT_SAFETY_DISTANCE_M
    d = float(safety_distance_m)
    if not (math.isfinite(d) and d > 0.0):
        raise PlanInputError(f"safety distance must be a positive number of metres, got {safety_distance_m!r}")
    return d


def _as_points(points) -> list:
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return []
    if arr.ndim == 1 and arr.size == 2:
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PlanInputError(f"waypoints must be a list of [x_east_m, y_north_m] points, got shape {arr.shape}")
    return list(arr)


def _fmt(p) -> str:
    return f"({p[0]:.1f}, {p[1]:.1f}) m"


def _check_point(chart: Chart, xy_m, name: str) -> tuple[float, float]:
    try:
        x, y = (float(c) for c in np.asarray(xy_m, dtype=float).reshape(2))
    except (TypeError, ValueError):
        raise PlanInputError(f"{name} must be a point [x_east_m, y_north_m], got {xy_m!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise PlanInputError(f"{name} must be finite, got ({x}, {y})")
    if not chart.contains((x, y)):
        x_min, x_max, y_min, y_max = chart.extent_xy_m
        raise PlanInputError(f"{name} {_fmt((x, y))} is off the chart (x {x_min:g}..{x_max:g} m, "
                             f"y {y_min:g}..{y_max:g} m)")
    if chart.is_land((x, y)):
        raise PlanInputError(f"{name} {_fmt((x, y))} is on land (chart cell {chart.cell_of((x, y))})")
    return (x, y)


# ------------------------------------------------------------------------------------------------
# Frames
# ------------------------------------------------------------------------------------------------
def _to_uv(chart: Chart, xy_m) -> np.ndarray:
    x0, y0 = chart.origin_xy_m
    return np.array([(xy_m[0] - x0) / chart.cell_m - 0.5, (xy_m[1] - y0) / chart.cell_m - 0.5])


def _to_xy(chart: Chart, uv: np.ndarray) -> np.ndarray:
    x0, y0 = chart.origin_xy_m
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    return np.column_stack((x0 + (uv[:, 0] + 0.5) * chart.cell_m, y0 + (uv[:, 1] + 0.5) * chart.cell_m))


def _cells_of(chart: Chart, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(iy, ix) of the cells holding points (N x 2, metres), clipped onto the grid."""
    ny, nx = chart.shape
    x0, y0 = chart.origin_xy_m
    ix = np.clip(np.floor((xy_m[:, 0] - x0) / chart.cell_m).astype(np.intp), 0, nx - 1)
    iy = np.clip(np.floor((xy_m[:, 1] - y0) / chart.cell_m).astype(np.intp), 0, ny - 1)
    return iy, ix


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _sample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """The vertices of a polyline and points between them at most ``spacing`` apart."""
    if len(points) < 2:
        return points
    seg = np.diff(points, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing).astype(np.intp))
    k = np.repeat(np.arange(len(seg)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.concatenate((points[k] + frac[:, None] * seg[k], points[-1:]))


# ------------------------------------------------------------------------------------------------
# Marching and descent
# ------------------------------------------------------------------------------------------------
def _march(speed: np.ndarray, goal_cell: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Arrival time from the goal cell over ``speed`` (eq. 1, dx = 1 cell): ``(T, valid)``.

    The zero contour is the goal cell's boundary; cells of zero speed (land) are obstacles.
    ``T`` of the goal cell itself is set to ``-1 / (2 W)``, the value a plane front through its
    centre would have, so that it is the unique minimum. ``valid`` is False on land and where
    water does not reach.
    """
    ny, nx = speed.shape
    giy, gix = goal_cell
    if not any(0 <= iy < ny and 0 <= ix < nx and speed[iy, ix] > 0.0
               for iy, ix in ((giy - 1, gix), (giy + 1, gix), (giy, gix - 1), (giy, gix + 1))):
        # a goal cell walled in by land: water reaches no other cell (and scikit-fmm finds no
        # zero contour to start from)
        valid = np.zeros(speed.shape, dtype=bool)
        valid[goal_cell] = True
        t_cells = np.zeros(speed.shape)
    else:
        phi = np.ones(speed.shape)
        phi[goal_cell] = -1.0
        t = skfmm.travel_time(phi, speed, dx=1.0)
        valid = ~np.ma.getmaskarray(t)
        t_cells = np.ma.getdata(t)
    t_cells[goal_cell] = -0.5 / speed[goal_cell]
    return t_cells, valid


def _plan_leg_uv(chart: Chart, speed: np.ndarray, start, goal, name: str) -> np.ndarray:
    """March from ``goal`` and descend from ``start``: the dense path in grid units (N x 2)."""
    goal_cell = chart.cell_of(goal)
    start_cell = chart.cell_of(start)
    start_uv, goal_uv = _to_uv(chart, start), _to_uv(chart, goal)
    if start_cell == goal_cell:
        return np.array([start_uv, goal_uv])
    t_cells, valid = _march(speed, goal_cell)
    if not valid[start_cell]:
        raise NoRouteError(f"water does not connect the {name} {_fmt(goal)} to the start {_fmt(start)}")
    return _descend(t_cells, valid, start_uv, goal_uv, DESCENT_STEP_CELLS)


def _descend(t_cells: np.ndarray, valid: np.ndarray, start_uv, goal_uv, step: float) -> np.ndarray:
    """Gradient descent of ``T`` (sec. II.B step 4) from ``start_uv`` to ``goal_uv``, grid units.

    Moves in the safe region only (module docstring): a point is either a reached water cell
    centre or lies in a closed *open quad*, the square between four reached cell centres. Each
    move is one of
      1. a step of ``step`` cells along ``-grad T`` of the bilinear interpolant of the quad
         (sub-cell accuracy), kept if it ends in an open quad reachable without leaving open
         quads and lowers T by at least ``MIN_DECREASE_FRACTION * step``;
      2. else the same step along one axis only (sliding along the region's edge);
      3. else a discrete step to the lowest-T cell centre among the corners of the open quads
         holding the point and, at a centre, its reached 4-neighbours.
    T falls along the path (strictly between two visits of a centre), so no centre is visited
    twice and the step count is bounded; exceeding the bound would be a bug and raises.
    Returns the dense path (N x 2), first the start, last the goal.
    """
    ny, nx = t_cells.shape
    tv = memoryview(np.ascontiguousarray(t_cells, dtype=np.float64).reshape(-1))
    ok = memoryview(np.ascontiguousarray(valid, dtype=bool).reshape(-1))
    gu_goal, gv_goal = float(goal_uv[0]), float(goal_uv[1])
    gi, gj = int(math.floor(gu_goal + 0.5)), int(math.floor(gv_goal + 0.5))
    floor = math.floor

    def quad_open(i: int, j: int) -> bool:
        if i < 0 or j < 0 or i >= nx - 1 or j >= ny - 1:
            return False
        k = j * nx + i
        return ok[k] and ok[k + 1] and ok[k + nx] and ok[k + nx + 1]

    def bilinear(i: int, j: int, fu: float, fv: float) -> float:
        k = j * nx + i
        t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
        return (t00 * (1.0 - fu) + t10 * fu) * (1.0 - fv) + (t01 * (1.0 - fu) + t11 * fu) * fv

    def quads_holding(u: float, v: float) -> list[tuple[int, int]]:
        i0, j0 = floor(u), floor(v)
        cands = [(i0, j0)]
        if u == i0:
            cands.append((i0 - 1, j0))
        if v == j0:
            cands.append((i0, j0 - 1))
            if u == i0:
                cands.append((i0 - 1, j0 - 1))
        return [q for q in cands if quad_open(*q)]

    def value_if_reachable(i: int, j: int, qu: float, qv: float) -> float | None:
        """T at q if q lies in an open quad and the segment from quad (i, j) to it stays in
        open quads (same, 4-adjacent, or diagonal with both side quads open)."""
        qi, qj = floor(qu), floor(qv)
        di, dj = qi - i, qj - j
        if di < -1 or di > 1 or dj < -1 or dj > 1 or not quad_open(qi, qj):
            return None
        if di and dj and not (quad_open(i + di, j) and quad_open(i, j + dj)):
            return None
        return bilinear(qi, qj, qu - qi, qv - qj)

    def value_at(u: float, v: float) -> float:
        quads = quads_holding(u, v)
        if quads:
            i, j = quads[0]
            return bilinear(i, j, u - i, v - j)
        return tv[int(v) * nx + int(u)]  # a cell centre

    def goal_in_quad_of(u: float, v: float) -> bool:
        """True if an open quad holding the point holds the goal too (the last segment stays in it)."""
        return any(i <= gu_goal <= i + 1 and j <= gv_goal <= j + 1 for i, j in quads_holding(u, v))

    def general_move(u: float, v: float, t_here: float) -> tuple[float, float, float] | None:
        """Moves 1-3 from any point of the safe region: (T, u, v) of the next point."""
        quads = quads_holding(u, v)
        best = None  # (T, u, v)
        grad = None
        for i, j in quads:  # 1. gradient step
            fu, fv = u - i, v - j
            k = j * nx + i
            t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
            gu = (1.0 - fv) * (t10 - t00) + fv * (t11 - t01)
            gv = (1.0 - fu) * (t01 - t00) + fu * (t11 - t10)
            gn = math.hypot(gu, gv)
            if gn == 0.0:
                continue
            if grad is None:
                grad = (i, j, gu, gv)
            qu, qv = u - step * gu / gn, v - step * gv / gn
            tq = value_if_reachable(i, j, qu, qv)
            if tq is not None and tq <= t_here - min_drop and (best is None or tq < best[0]):
                best = (tq, qu, qv)
        if best is None and grad is not None:  # 2. slide along one axis
            i, j, gu, gv = grad
            axes = ((-math.copysign(step, gu), 0.0), (0.0, -math.copysign(step, gv)))
            for du, dv in (axes if abs(gu) >= abs(gv) else axes[::-1]):
                tq = value_if_reachable(i, j, u + du, v + dv)
                if tq is not None and tq <= t_here - min_drop:
                    return (tq, u + du, v + dv)
        if best is None:  # 3. discrete steepest descent between cell centres
            at_centre = u == floor(u) and v == floor(v)
            targets = [(i + a, j + b) for i, j in quads for a in (0, 1) for b in (0, 1)]
            if at_centre:
                ci, cj = int(u), int(v)
                targets += [(ci + a, cj + b) for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))
                            if 0 <= ci + a < nx and 0 <= cj + b < ny and ok[(cj + b) * nx + ci + a]]
            for ti, tj in targets:
                tq = tv[tj * nx + ti]
                if (tq < t_here or (tq == t_here and not at_centre)) and (best is None or tq < best[0]):
                    best = (tq, float(ti), float(tj))
        return best

    us, vs = [float(start_uv[0])], [float(start_uv[1])]
    u, v = us[0], vs[0]
    if not quads_holding(u, v):  # the start lies outside the safe region: go to its cell centre
        u, v = float(floor(u + 0.5)), float(floor(v + 0.5))
        us.append(u)
        vs.append(v)
    t_here = value_at(u, v)
    min_drop = MIN_DECREASE_FRACTION * step
    max_moves = int(10.0 * max(t_here, 1.0) / (MIN_DECREASE_FRACTION * step)) + nx * ny + 10
    qi_cached = qj_cached = -1
    t00 = t10 = t01 = t11 = 0.0
    for _ in range(max_moves):
        if abs(u - gu_goal) <= 0.5 and abs(v - gv_goal) <= 0.5:
            break  # in the goal's cell: the last segment stays in that square
        i, j = floor(u), floor(v)
        fu, fv = u - i, v - j
        if fu > 0.0 and fv > 0.0:
            # fast path: inside one open quad (the only one holding the point); its corner
            # values stay cached while the path crosses it
            if i <= gu_goal <= i + 1 and j <= gv_goal <= j + 1:
                break
            if i != qi_cached or j != qj_cached:
                qi_cached, qj_cached = i, j
                k = j * nx + i
                t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
            gu = (1.0 - fv) * (t10 - t00) + fv * (t11 - t01)
            gv = (1.0 - fu) * (t01 - t00) + fu * (t11 - t10)
            gn = math.hypot(gu, gv)
            if gn > 0.0:
                qu, qv = u - step * gu / gn, v - step * gv / gn
                qu_f, qv_f = qu - i, qv - j
                if 0.0 <= qu_f < 1.0 and 0.0 <= qv_f < 1.0:
                    tq = (t00 * (1.0 - qu_f) + t10 * qu_f) * (1.0 - qv_f) + (t01 * (1.0 - qu_f) + t11 * qu_f) * qv_f
                else:
                    tq = value_if_reachable(i, j, qu, qv)
                if tq is not None and tq <= t_here - min_drop:
                    t_here, u, v = tq, qu, qv
                    us.append(u)
                    vs.append(v)
                    continue
        elif goal_in_quad_of(u, v):
            break
        best = general_move(u, v, t_here)
        if best is None:
            raise RuntimeError(f"gradient descent stuck at grid ({u:.3f}, {v:.3f}) with T = {t_here:.4g}")
        t_here, u, v = best
        us.append(u)
        vs.append(v)
    else:
        raise RuntimeError(f"gradient descent did not reach the goal in {max_moves} moves")
    us.append(gu_goal)
    vs.append(gv_goal)
    return np.column_stack((us, vs))


# ------------------------------------------------------------------------------------------------
# Waypoint reduction
# ------------------------------------------------------------------------------------------------
def _bilinear_field(field: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a cell-centre field ``[iy, ix]`` at grid points (N x 2), the
    border values held beyond the outermost cell centres."""
    return ndimage.map_coordinates(field, (uv[:, 1], uv[:, 0]), order=1, mode="nearest", prefilter=False)


def _segment_on_water(land: np.ndarray, a_uv: np.ndarray, b_uv: np.ndarray) -> bool:
    """True if the segment a-b (grid units) passes through water cells only and touches no land
    cell, not even at a corner. Exact: every cell the segment enters is looked at."""
    ny, nx = land.shape
    a = np.asarray(a_uv, dtype=float) + 0.5  # cell edges at integers, cell index = floor
    d = np.asarray(b_uv, dtype=float) + 0.5 - a
    crossings = [np.array([0.0, 1.0])]
    for axis in (0, 1):
        if d[axis] != 0.0:
            lo, hi = sorted((a[axis], a[axis] + d[axis]))
            lines = np.arange(math.floor(lo) + 1, math.ceil(hi))
            crossings.append((lines - a[axis]) / d[axis])
    t = np.sort(np.concatenate(crossings))
    t = t[np.concatenate(([True], np.diff(t) > 1e-12))]
    mids = a + (0.5 * (t[:-1] + t[1:]))[:, None] * d
    ix, iy = np.floor(mids[:, 0]).astype(np.intp), np.floor(mids[:, 1]).astype(np.intp)
    if ix.min() < 0 or iy.min() < 0 or ix.max() >= nx or iy.max() >= ny or land[iy, ix].any():
        return False
    # a pass exactly through a lattice point touches the four cells around it
    pts = a + t[:, None] * d
    at_corner = (np.abs(pts - np.round(pts)) < 1e-9).all(axis=1)
    for cx, cy in np.round(pts[at_corner]).astype(np.intp):
        block = land[max(cy - 1, 0):cy + 1, max(cx - 1, 0):cx + 1]
        if block.any():
            return False
    return True


def _clear_by_bound(dist_m: np.ndarray, samples_uv: np.ndarray, cell_m: float) -> bool:
    """True if samples at most ``CLEARANCE_SAMPLE_CELLS`` apart prove their segment clear of land:
    a sample's clearance is at least the EDT of its cell less sqrt(2) cells, and clearance is
    1-Lipschitz, so a lower bound above half the spacing everywhere leaves no gap."""
    ny, nx = dist_m.shape
    ix = np.clip(np.floor(samples_uv[:, 0] + 0.5).astype(np.intp), 0, nx - 1)
    iy = np.clip(np.floor(samples_uv[:, 1] + 0.5).astype(np.intp), 0, ny - 1)
    return float(dist_m[iy, ix].min()) - _SQRT2 * cell_m > 0.5 * CLEARANCE_SAMPLE_CELLS * cell_m


def _chord_samples(a: np.ndarray, chord: np.ndarray, length: float, spacing: float) -> np.ndarray:
    """Points from ``a`` to ``a + chord`` (grid units), both ends included, at most ``spacing`` apart."""
    n = max(2, math.ceil(length / spacing) + 1)
    return a + (np.arange(n) / (n - 1))[:, None] * chord


def _reduce(chart: Chart, dense_uv: np.ndarray) -> np.ndarray:
    """The dense path's waypoints (grid units): Douglas-Peucker where a shortcut i -> j is kept if
    it crosses no land and its clearance, sampled every ``CLEARANCE_SAMPLE_CELLS`` cells, stays
    >= the least clearance of dense points i..j minus ``REDUCTION_TOLERANCE_CELLS``; otherwise the
    stretch is split at its point farthest from the shortcut. Clearance here is the bilinear
    interpolant of the EDT less half a cell (close to ``Chart.clearance_m``, and cheap); a
    shortcut is first screened on samples two cells apart, which rejects most at little cost."""
    n = len(dense_uv)
    if n <= 2:
        return dense_uv
    if not chart.land.any():
        return dense_uv[[0, -1]]
    dist_m = chart.distance_to_land_m
    tol_m = REDUCTION_TOLERANCE_CELLS * chart.cell_m
    clear_m = _bilinear_field(dist_m, dense_uv)  # + c/2 on both sides of every comparison
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i <= 1:
            continue
        a, b = dense_uv[i], dense_uv[j]
        chord = b - a
        length = math.hypot(chord[0], chord[1])
        threshold = clear_m[i:j + 1].min() - tol_m
        accepted = False
        if _bilinear_field(dist_m, _chord_samples(a, chord, length, 2.0)).min() >= threshold:
            fine = _chord_samples(a, chord, length, CLEARANCE_SAMPLE_CELLS)
            accepted = _bilinear_field(dist_m, fine).min() >= threshold and (
                _clear_by_bound(dist_m, fine, chart.cell_m) or _segment_on_water(chart.land, a, b))
        if accepted:
            continue
        inner = dense_uv[i + 1:j] - a
        if length > 0.0:
            dev = np.abs(inner[:, 0] * chord[1] - inner[:, 1] * chord[0]) / length
        else:
            dev = np.hypot(inner[:, 0], inner[:, 1])
        k = i + 1 + int(np.argmax(dev)) if dev.max() > 0.0 else (i + j) // 2
        keep[k] = True
        stack.append((i, k))
        stack.append((k, j))
    return dense_uv[keep]
