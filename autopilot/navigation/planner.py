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

The descent (:mod:`autopilot.navigation.descent`) follows ``-grad T`` of the bilinear interpolant of ``T`` between cell centres, in
steps of half a cell, and stays inside the *safe region*: the squares between four reached
water cell centres and the segments between two 4-adjacent ones. Every point of that region is
at least half a cell from land, so the dense path never steps into land. Where the gradient step
would leave the region the path slides along its edge, and failing that takes one step of
discrete steepest descent between cell centres. ``T`` decreases strictly along the path (every
marched cell has a 4-neighbour of smaller ``T``: fast marching freezes cells in increasing
``T``), so the descent ends at the goal from every start that water connects to it, in a
bounded number of steps.

The dense path is then reduced (:mod:`autopilot.navigation.route_reduction`; Douglas-Peucker on
clearance rather than on deviation): a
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

from autopilot.navigation.chart import Chart
from autopilot.navigation.descent import descend
from autopilot.navigation.route_reduction import CLEARANCE_SAMPLE_CELLS, reduce_route, segment_on_water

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
            if not segment_on_water(chart.land, leg_dense_uv[0], leg_dense_uv[1]):
                raise NoRouteError(f"the straight leg to {name} {_fmt(goal)} crosses land; "
                                   "use the fms (or fmm) planner")
            leg_wps_uv = leg_dense_uv
        else:
            leg_dense_uv = _plan_leg_uv(chart, speed, leg_start, goal, name)
            leg_wps_uv = reduce_route(chart, leg_dense_uv)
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
    samples = sample_polyline_m(np.asarray(points_xy_m, dtype=float).reshape(-1, 2),
                               CLEARANCE_SAMPLE_CELLS * chart.cell_m)
    iy, ix = cells_of(chart, samples)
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
        iy, ix = cells_of(chart, p)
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


def cells_of(chart: Chart, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(iy, ix) of the cells holding points (N x 2, metres), clipped onto the grid."""
    ny, nx = chart.shape
    x0, y0 = chart.origin_xy_m
    ix = np.clip(np.floor((xy_m[:, 0] - x0) / chart.cell_m).astype(np.intp), 0, nx - 1)
    iy = np.clip(np.floor((xy_m[:, 1] - y0) / chart.cell_m).astype(np.intp), 0, ny - 1)
    return iy, ix


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def sample_polyline_m(points: np.ndarray, spacing: float) -> np.ndarray:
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
    return descend(t_cells, valid, start_uv, goal_uv, DESCENT_STEP_CELLS)
