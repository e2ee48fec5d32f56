"""The route planner (autopilot.navigation.planner): FMM and FMS of paper sec. II, the descent, the waypoint
reduction, the errors; analytic expectations where there are any."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from autopilot.navigation import planner
from autopilot.navigation.chart import Chart
from autopilot.navigation.planner import NoRouteError, PlanInputError, plan_mission_route, plan_route
from autopilot.navigation.route_reduction import REDUCTION_TOLERANCE_CELLS, segment_on_water

ISLANDS_PNG = Path(__file__).resolve().parent.parent / "missions" / "charts" / "paper-islands.png"


def chart_of(land, cell_m: float = 10.0, origin_xy_m=(0.0, 0.0)) -> Chart:
    return Chart(land=np.asarray(land, dtype=bool), cell_m=cell_m, origin_xy_m=origin_xy_m)


def dense_clearance_m(chart: Chart, points_xy_m: np.ndarray, spacing_cells: float = 0.1) -> np.ndarray:
    """Chart.clearance_m along a polyline sampled every ``spacing_cells``."""
    pts = np.asarray(points_xy_m, dtype=float)
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, math.ceil(np.hypot(*(b - a)) / (spacing_cells * chart.cell_m)))
        out.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return chart.clearance_m(np.concatenate(out))


def assert_clear_of_land(chart: Chart, route: planner.Route) -> None:
    """Neither the waypoint polyline nor the dense path touches land."""
    for pts in (route.waypoints_xy_m, route.dense_xy_m):
        clearance = dense_clearance_m(chart, pts)
        assert clearance.min() > 0.0, f"{route.method} route touches land at {pts[np.argmin(clearance)]}"


@pytest.fixture(scope="module")
def island_chart() -> Chart:
    from autopilot.geo import GeoOrigin

    return Chart.from_png(ISLANDS_PNG, cell_m=50.0, origin_xy_m=(-1500.0, -1500.0),
                          geo=GeoOrigin(lat_deg=30.0, lon_deg=122.0))


# ------------------------------------------------------------------------------------------------
# The speed map and the fields (analytic)
# ------------------------------------------------------------------------------------------------
def test_speed_map_is_saturated_distance_over_safety_distance():
    # land in column 0 only: a water cell k columns east is (k - 1/2) cells from the coast
    land = np.zeros((5, 40), dtype=bool)
    land[:, 0] = True
    chart = chart_of(land, cell_m=10.0)
    w = planner.speed_map(chart, method="fms", safety_distance_m=100.0)
    k = np.arange(1, 40)
    expected = np.minimum((k - 0.5) * 10.0 / 100.0, 1.0)
    np.testing.assert_allclose(w[2, 1:], expected, rtol=0, atol=1e-12)
    assert (w[:, 0] == 0.0).all()  # land: zero speed, an obstacle to the march
    assert w[2, 11] == 1.0 and w[2, 10] == pytest.approx(0.95)  # saturates at d = d_sat


def test_speed_map_stays_positive_on_water_for_any_safety_distance():
    land = np.zeros((4, 4), dtype=bool)
    land[0, 0] = True
    w = planner.speed_map(chart_of(land, cell_m=1.0), method="fms", safety_distance_m=1e300)
    assert w[~land].min() >= planner.W_FLOOR > 1e6 * np.finfo(float).eps


def test_speed_map_fmm_and_open_water():
    land = np.zeros((3, 3), dtype=bool)
    land[1, 1] = True
    np.testing.assert_array_equal(planner.speed_map(chart_of(land), method="fmm"), (~land).astype(float))
    assert (planner.speed_map(chart_of(np.zeros((6, 6))), method="fms") == 1.0).all()


def test_arrival_time_on_open_water_is_the_distance_to_the_goal():
    chart = chart_of(np.zeros((60, 60)), cell_m=10.0)
    goal = (305.0, 305.0)
    fields = planner.plan_fields(chart, goal_xy_m=goal, method="fmm")
    ys, xs = chart.cell_centres_m()
    dist = np.hypot(xs - goal[0], ys - goal[1])
    far = dist > 50.0
    # eq. (1) with W = 1: T is the Euclidean distance, to within a cell's size at the source
    err = np.abs(fields.arrival_time_s - dist)[far]
    assert err.max() < 10.0 and err.mean() < 5.0
    assert fields.arrival_time_s[chart.cell_of(goal)] == 0.0


def test_arrival_time_is_nan_on_land_and_where_water_does_not_reach():
    land = np.zeros((20, 20), dtype=bool)
    land[:, 10] = True
    fields = planner.plan_fields(chart_of(land), goal_xy_m=(25.0, 25.0), method="fms", safety_distance_m=30.0)
    assert np.isnan(fields.arrival_time_s[:, 10:]).all()
    assert np.isfinite(fields.arrival_time_s[:, :10]).all()


# ------------------------------------------------------------------------------------------------
# Routes: the judged properties
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("start, goal", [((55.0, 55.0), (905.0, 705.0)), ((913.0, 87.0), (41.0, 962.0)),
                                         ((500.0, 20.0), (503.0, 980.0))])
def test_fmm_on_an_empty_chart_is_the_straight_line(start, goal):
    chart = chart_of(np.zeros((100, 100)), cell_m=10.0)
    route = plan_route(chart, start_xy_m=start, goal_xy_m=goal, method="fmm")
    straight = math.dist(start, goal)
    assert route.length_m <= 1.01 * straight
    assert planner.polyline_length_m(route.dense_xy_m) <= 1.01 * straight
    np.testing.assert_array_equal(route.waypoints_xy_m[0], start)
    np.testing.assert_array_equal(route.waypoints_xy_m[-1], goal)
    assert route.min_clearance_m == math.inf


def channel_chart() -> Chart:
    """A 40-cell-thick land barrier across a 120 x 120 chart (10 m cells) with one straight
    channel through it, 12 cells wide, centre line x = 600 m."""
    land = np.zeros((120, 120), dtype=bool)
    land[40:80, :] = True
    land[40:80, 54:66] = False
    return chart_of(land, cell_m=10.0)


def test_fms_runs_near_the_channel_centre_line_and_fmm_does_not():
    chart = channel_chart()
    start, goal = (150.0, 100.0), (1050.0, 1100.0)
    fms = plan_route(chart, start_xy_m=start, goal_xy_m=goal, method="fms", safety_distance_m=100.0)
    fmm = plan_route(chart, start_xy_m=start, goal_xy_m=goal, method="fmm")

    def offsets_in_channel(route):
        pts = planner.sample_polyline_m(route.waypoints_xy_m, 1.0)
        inside = (pts[:, 1] > 450.0) & (pts[:, 1] < 750.0)  # the channel less 5 cells each end
        return np.abs(pts[inside, 0] - 600.0)

    fms_off, fmm_off = offsets_in_channel(fms), offsets_in_channel(fmm)
    assert fms_off.size and fmm_off.size
    assert fms_off.max() <= 12.0  # within 10 % of the channel's 120 m width of its centre line
    assert fmm_off.max() >= 30.0  # the shortest path cuts the channel corner to corner
    assert fms.min_clearance_m >= 45.0
    assert_clear_of_land(chart, fms)
    assert_clear_of_land(chart, fmm)


def test_fms_on_the_island_chart_doubles_the_clearance_for_little_length(island_chart):
    start, goal = (0.0, 0.0), (7750.0, 7750.0)
    fmm = plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method="fmm")
    for d_sat_m in (None, 400.0):
        fms = plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method="fms", safety_distance_m=d_sat_m)
        assert fms.min_clearance_m >= 2.0 * fmm.min_clearance_m
        assert fms.length_m <= 1.15 * fmm.length_m
        assert_clear_of_land(island_chart, fms)
    assert_clear_of_land(island_chart, fmm)
    # the straight line runs over islands: the route has to weave
    with pytest.raises(NoRouteError, match="fms"):
        plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method="direct")


def test_a_larger_safety_distance_buys_clearance_with_length(island_chart):
    start, goal = (0.0, 0.0), (7750.0, 7750.0)
    routes = [plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, safety_distance_m=d)
              for d in (100.0, 300.0, 500.0)]
    lengths = [r.length_m for r in routes]
    clearances = [r.min_clearance_m for r in routes]
    assert lengths == sorted(lengths) and clearances == sorted(clearances)
    # below d_sat the route's least clearance tracks d_sat (half a cell of sampling aside)
    assert clearances[0] >= 100.0 - 25.0 and clearances[1] >= 300.0 - 25.0


def test_fms_with_a_safety_distance_below_half_a_cell_is_fmm(island_chart):
    # W = 1 on all water then, so the two passes agree: the same route
    start, goal = (0.0, 0.0), (7750.0, 7750.0)
    fmm = plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method="fmm")
    fms = plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method="fms", safety_distance_m=1.0)
    np.testing.assert_allclose(fms.waypoints_xy_m, fmm.waypoints_xy_m)


def test_a_one_cell_corridor_is_followed_along_its_centre():
    land = np.ones((30, 30), dtype=bool)
    land[2:5, 2:28] = False  # a basin in the south
    land[25:28, 2:28] = False  # and one in the north
    land[4:26, 15] = False  # joined by a corridor one cell wide, centre x = 155 m
    chart = chart_of(land, cell_m=10.0)
    for method in ("fmm", "fms"):
        route = plan_route(chart, start_xy_m=(35.0, 35.0), goal_xy_m=(265.0, 265.0), method=method,
                           safety_distance_m=50.0)
        inside = (route.dense_xy_m[:, 1] > 60.0) & (route.dense_xy_m[:, 1] < 240.0)
        np.testing.assert_allclose(route.dense_xy_m[inside, 0], 155.0)
        # half a cell either side; the waypoint shortcuts at the corridor's mouths may give up
        # the reduction's tolerance
        assert dense_clearance_m(chart, route.dense_xy_m).min() == pytest.approx(5.0)
        assert 5.0 - REDUCTION_TOLERANCE_CELLS * 10.0 <= route.min_clearance_m <= 5.0
        assert_clear_of_land(chart, route)


def test_dense_path_is_smooth_in_open_water():
    # sub-cell descent: on open water the dense path's turning angles are tiny
    land = np.zeros((80, 80), dtype=bool)
    land[30:50, 30:50] = True
    chart = chart_of(land, cell_m=10.0)
    route = plan_route(chart, start_xy_m=(55.0, 105.0), goal_xy_m=(745.0, 695.0), safety_distance_m=100.0)
    d = np.diff(route.dense_xy_m, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    turn_deg = np.degrees(np.abs(np.diff(heading)))
    assert np.median(turn_deg) < 1.0
    assert np.percentile(turn_deg, 95) < 10.0
    # steps are half a cell (the first and last legs to and from cell centres aside)
    step_m = np.hypot(d[1:-1, 0], d[1:-1, 1])
    assert np.median(step_m) == pytest.approx(5.0)


def test_reduction_keeps_the_dense_clearance_and_shortens(island_chart):
    start, goal = (0.0, 0.0), (7750.0, 7750.0)
    for method in ("fmm", "fms"):
        route = plan_route(island_chart, start_xy_m=start, goal_xy_m=goal, method=method)
        dense_min = dense_clearance_m(island_chart, route.dense_xy_m, spacing_cells=0.25).min()
        tolerance = (REDUCTION_TOLERANCE_CELLS + 0.5) * island_chart.cell_m  # + EDT-vs-square error
        assert route.min_clearance_m >= dense_min - tolerance
        assert route.length_m <= planner.polyline_length_m(route.dense_xy_m)
        assert len(route.waypoints_xy_m) <= len(route.dense_xy_m) / 10


def test_mission_route_keeps_every_waypoint_and_joins_the_legs(island_chart):
    start = (0.0, 0.0)
    wps = [(3000.0, 500.0), (7500.0, 3000.0), (7750.0, 7750.0)]
    route = plan_mission_route(island_chart, start_xy_m=start, waypoints_xy_m=wps, method="fms")
    for p in [start, *wps]:
        assert np.any(np.all(route.waypoints_xy_m == np.asarray(p), axis=1)), p
    legs = [plan_route(island_chart, start_xy_m=a, goal_xy_m=b) for a, b in zip([start, *wps[:-1]], wps)]
    assert route.length_m == pytest.approx(sum(leg.length_m for leg in legs))
    assert route.min_clearance_m == pytest.approx(min(leg.min_clearance_m for leg in legs))
    assert_clear_of_land(island_chart, route)


def test_direct_is_the_straight_leg_when_it_is_on_water():
    land = np.zeros((50, 50), dtype=bool)
    land[0:10, 40:50] = True
    chart = chart_of(land, cell_m=10.0)
    route = plan_mission_route(chart, start_xy_m=(15.0, 15.0), waypoints_xy_m=[(215.0, 315.0), (15.0, 415.0)],
                               method="direct")
    np.testing.assert_array_equal(route.waypoints_xy_m, [[15.0, 15.0], [215.0, 315.0], [15.0, 415.0]])
    assert route.length_m == pytest.approx(math.hypot(200, 300) + math.hypot(200, 100))
    # the nearest land is the corner (400, 100) of the square [400, 500] x [0, 100]; the first
    # leg passes it closest at its foot of the perpendicular
    a, b, corner = np.array([15.0, 15.0]), np.array([215.0, 315.0]), np.array([400.0, 100.0])
    t = np.dot(corner - a, b - a) / np.dot(b - a, b - a)
    exact = float(np.hypot(*(a + t * (b - a) - corner)))
    sample_error = planner.CLEARANCE_SAMPLE_CELLS * chart.cell_m / 2
    assert exact - 1e-9 <= route.min_clearance_m <= exact + sample_error


def test_route_is_frozen_and_read_only():
    route = plan_route(chart_of(np.zeros((10, 10))), start_xy_m=(5.0, 5.0), goal_xy_m=(95.0, 95.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        route.length_m = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        route.waypoints_xy_m[0, 0] = 1.0
    assert route.plan_time_s > 0.0


# ------------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------------
def test_start_or_goal_on_land_or_off_the_chart_is_bad_input():
    land = np.zeros((20, 20), dtype=bool)
    land[10, 10] = True
    chart = chart_of(land)
    cases = [
        dict(start_xy_m=(105.0, 105.0), goal_xy_m=(15.0, 15.0)),  # start on land
        dict(start_xy_m=(15.0, 15.0), goal_xy_m=(105.0, 105.0)),  # goal on land
        dict(start_xy_m=(-1.0, 15.0), goal_xy_m=(15.0, 25.0)),  # start off the chart
        dict(start_xy_m=(15.0, 15.0), goal_xy_m=(15.0, 200.0)),  # goal off the chart
        dict(start_xy_m=(math.nan, 15.0), goal_xy_m=(15.0, 25.0)),
    ]
    for method in planner.METHODS:
        for case in cases:
            with pytest.raises(PlanInputError) as info:
                plan_route(chart, method=method, **case)
            assert "\n" not in str(info.value)
    with pytest.raises(PlanInputError, match="on land"):
        plan_route(chart, start_xy_m=(105.0, 105.0), goal_xy_m=(15.0, 15.0))
    with pytest.raises(PlanInputError, match="off the chart"):
        plan_route(chart, start_xy_m=(15.0, 15.0), goal_xy_m=(15.0, 200.0))
    with pytest.raises(PlanInputError, match="waypoint 2"):
        plan_mission_route(chart, start_xy_m=(15.0, 15.0), waypoints_xy_m=[(25.0, 25.0), (105.0, 105.0)])


def test_bad_method_and_safety_distance_are_bad_input():
    chart = chart_of(np.zeros((10, 10)))
    with pytest.raises(PlanInputError, match="unknown planner method"):
        plan_route(chart, start_xy_m=(5.0, 5.0), goal_xy_m=(95.0, 95.0), method="astar")
    for bad in (0.0, -5.0, math.inf, math.nan):
        with pytest.raises(PlanInputError, match="safety distance"):
            plan_route(chart, start_xy_m=(5.0, 5.0), goal_xy_m=(95.0, 95.0), safety_distance_m=bad)
    with pytest.raises(PlanInputError, match="at least one goal"):
        plan_mission_route(chart, start_xy_m=(5.0, 5.0), waypoints_xy_m=[])


def test_a_goal_that_water_does_not_connect_is_no_route():
    land = np.zeros((20, 20), dtype=bool)
    land[:, 9] = True  # a wall from south to north
    chart = chart_of(land)
    for method in ("fms", "fmm", "direct"):
        with pytest.raises(NoRouteError) as info:
            plan_route(chart, start_xy_m=(15.0, 15.0), goal_xy_m=(185.0, 185.0), method=method)
        assert "\n" not in str(info.value)


def test_a_diagonal_pinch_does_not_connect():
    # two water basins touching only at a corner: no 4-connected water path, no route
    land = np.ones((10, 10), dtype=bool)
    land[0:5, 0:5] = False
    land[5:10, 5:10] = False
    chart = chart_of(land)
    for method in ("fms", "fmm", "direct"):
        with pytest.raises(NoRouteError):
            plan_route(chart, start_xy_m=(25.0, 25.0), goal_xy_m=(75.0, 75.0), method=method)


# ------------------------------------------------------------------------------------------------
# Helpers with exact answers
# ------------------------------------------------------------------------------------------------
def test_polyline_length():
    assert planner.polyline_length_m(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])) == 11.0
    assert planner.polyline_length_m(np.array([[1.0, 2.0]])) == 0.0


def test_min_clearance_along_a_straight_coast_is_exact():
    land = np.zeros((20, 30), dtype=bool)
    land[:4, :] = True  # coast along y = 40 m
    chart = chart_of(land, cell_m=10.0)
    line = np.array([[12.3, 40.0 + 37.5], [281.0, 40.0 + 37.5]])
    assert planner.min_clearance_m(chart, line) == pytest.approx(37.5)
    assert planner.min_clearance_m(chart, np.array([[12.3, 77.5], [100.0, 35.0]])) == 0.0


def test_clearance_near_matches_chart_clearance():
    rng = np.random.default_rng(3)
    land = ndimage.binary_opening(rng.random((60, 70)) < 0.35)
    chart = chart_of(land, cell_m=7.0, origin_xy_m=(-100.0, 50.0))
    x0, x1, y0, y1 = chart.extent_xy_m
    pts = np.column_stack((rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)))
    exact = chart.clearance_m(pts)
    within = 30.0
    near = planner.clearance_near_m(chart, pts, within_m=within)
    close = exact <= within
    np.testing.assert_allclose(near[close], exact[close], rtol=0, atol=1e-9)
    assert (near[~close] > within).all()


def test_segment_on_water_is_exact_at_corners():
    land = np.zeros((4, 4), dtype=bool)
    land[1, 1] = True  # the square u, v in [0.5, 1.5]
    on_water = segment_on_water
    assert not on_water(land, np.array([0.0, 0.0]), np.array([2.0, 2.0]))  # through the land cell
    assert not on_water(land, np.array([-0.5, 2.5]), np.array([2.5, -0.5]))  # through its corner point
    assert on_water(land, np.array([0.0, 2.0]), np.array([3.0, 2.0]))  # a row of water above it
    assert on_water(land, np.array([-0.4, 1.6]), np.array([1.6, 3.0]))  # beside it, clear


# ------------------------------------------------------------------------------------------------
# The descent ends at the goal from every reachable start (property test over random charts)
# ------------------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    ny=st.integers(4, 28),
    nx=st.integers(4, 28),
    land_fraction=st.floats(0.0, 0.55),
    smooth=st.booleans(),
    method=st.sampled_from(["fms", "fmm"]),
    safety_cells=st.floats(0.3, 8.0),
)
def test_descent_reaches_the_goal_from_every_reachable_start(seed, ny, nx, land_fraction, smooth, method, safety_cells):
    rng = np.random.default_rng(seed)
    noise = rng.random((ny, nx))
    if smooth:
        noise = ndimage.gaussian_filter(noise, 1.5)
    land = noise < np.quantile(noise, land_fraction) if land_fraction > 0 else np.zeros((ny, nx), bool)
    water = np.argwhere(~land)
    if len(water) < 2:
        return
    cell_m = 10.0
    chart = chart_of(land, cell_m=cell_m, origin_xy_m=(-37.0, 11.0))
    labels, _ = ndimage.label(~land)  # 4-connected water bodies
    (siy, six), (giy, gix) = water[rng.choice(len(water), 2, replace=False)]

    def point_in(iy, ix):
        return chart.centre_of(iy, ix)[0] + rng.uniform(-0.45, 0.45) * cell_m, \
            chart.centre_of(iy, ix)[1] + rng.uniform(-0.45, 0.45) * cell_m

    start, goal = point_in(siy, six), point_in(giy, gix)
    if labels[siy, six] != labels[giy, gix]:
        with pytest.raises(NoRouteError):
            plan_route(chart, start_xy_m=start, goal_xy_m=goal, method=method)
        return
    route = plan_route(chart, start_xy_m=start, goal_xy_m=goal, method=method,
                       safety_distance_m=safety_cells * cell_m)
    assert tuple(route.dense_xy_m[0]) == start and tuple(route.dense_xy_m[-1]) == goal
    assert tuple(route.waypoints_xy_m[0]) == start and tuple(route.waypoints_xy_m[-1]) == goal
    assert_clear_of_land(chart, route)
    # every step of the dense path is at most half a cell, or one cell centre to the next
    steps = np.hypot(*np.diff(route.dense_xy_m, axis=0).T)
    assert steps.max() <= math.sqrt(2.0) * cell_m + 1e-9


@pytest.mark.parametrize("method", ["fms", "fmm"])
def test_descent_reaches_the_goal_from_every_water_cell_of_a_chart(method):
    # exhaustive on one irregular chart: every water cell is a start, from a point off its centre
    rng = np.random.default_rng(11)
    land = ndimage.gaussian_filter(rng.random((24, 26)), 1.2) < 0.45
    labels, _ = ndimage.label(~land)
    chart = chart_of(land, cell_m=10.0)
    goal_cell = tuple(np.argwhere(labels == np.bincount(labels.ravel())[1:].argmax() + 1)[0])
    goal = chart.centre_of(*goal_cell)
    reached = 0
    for iy, ix in np.argwhere(~land):
        start = (chart.centre_of(iy, ix)[0] + 3.1, chart.centre_of(iy, ix)[1] - 2.3)
        if labels[iy, ix] != labels[goal_cell]:
            with pytest.raises(NoRouteError):
                plan_route(chart, start_xy_m=start, goal_xy_m=goal, method=method, safety_distance_m=40.0)
            continue
        route = plan_route(chart, start_xy_m=start, goal_xy_m=goal, method=method, safety_distance_m=40.0)
        assert tuple(route.dense_xy_m[-1]) == goal and tuple(route.waypoints_xy_m[-1]) == goal
        inner = route.dense_xy_m[1:-1]  # all in the safe region: half a cell or more from land
        assert not len(inner) or chart.clearance_m(inner).min() >= 5.0 - 1e-9
        reached += 1
    assert reached > 100
