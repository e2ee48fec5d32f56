"""The water-only way to a slot (autopilot.formation.water_way): a peninsula between a follower
and its slot; the way goes round by water and never brings the hull onto land; the field is
marched again only when the slot moves or it is old."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.formation.water_way import (
    WaterWay, WaterWayParams, straight_way_clear, way_direction, way_field, way_path_xy_m, way_speed_map,
)
from autopilot.navigation.chart import Chart

PARAMS = WaterWayParams()


def peninsula_chart() -> Chart:
    """1.5 km x 1.2 km of 10-m cells; a spit of land 40 m wide runs east from the west edge to
    x = 800 m along y = 480..520 m."""
    land = np.zeros((120, 150), dtype=bool)
    land[48:52, :80] = True
    return Chart(land=land, cell_m=10.0)


FOLLOWER_XY_M = (300.0, 300.0)
SLOT_XY_M = (300.0, 700.0)


def sail(chart: Chart, way: WaterWay, *, start, slot, speed_mps: float = 5.0, step_s: float = 1.0,
         duration_s: float = 600.0) -> np.ndarray:
    """A point mass steered by the water way (straight for the slot when the way is clear)."""
    x = np.array(start, dtype=float)
    track = [x.copy()]
    for k in range(int(duration_s / step_s)):
        to = np.asarray(slot) - x
        if math.hypot(*to) < 5.0:
            break
        d = way.direction(t_s=k * step_s, own_xy_m=x, slot_xy_m=slot) if way.blocked(own_xy_m=x, slot_xy_m=slot) \
            else None
        if d is None:
            d = to / math.hypot(*to)
        x = x + step_s * min(speed_mps, math.hypot(*to) / step_s) * d
        track.append(x.copy())
    return np.array(track)


def dense(points: np.ndarray, spacing_m: float = 1.0) -> np.ndarray:
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, math.ceil(math.dist(a, b) / spacing_m))
        out.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.concatenate(out)


def test_the_straight_way_across_the_peninsula_is_blocked():
    chart = peninsula_chart()
    assert not straight_way_clear(chart, FOLLOWER_XY_M, SLOT_XY_M, clearance_m=PARAMS.keep_clear_m)
    assert straight_way_clear(chart, (1000.0, 300.0), (1000.0, 700.0), clearance_m=PARAMS.keep_clear_m)
    # passing 30 m off the spit's tip: clear of land, not of the hull plus the margin
    assert not straight_way_clear(chart, (830.0, 300.0), (830.0, 700.0), clearance_m=PARAMS.keep_clear_m)
    assert straight_way_clear(Chart(land=np.zeros((4, 4), dtype=bool), cell_m=10.0), (0, 0), (1e4, 1e4),
                              clearance_m=1e3)


def test_the_speed_map_ramps_from_the_hull_to_the_margin():
    # a coast at column 0: water cell k is (k - 1/2) cells from it
    distance = np.arange(12, dtype=float)[None, :] * 10.0
    w = way_speed_map(distance, cell_m=10.0, params=PARAMS)
    assert w[0, 0] == 0.0  # land
    d = distance[0, 1:] - 5.0
    np.testing.assert_allclose(w[0, 1:], np.clip((d - 7.5) / 30.0, 0.02, 1.0))
    assert w[0, -1] == 1.0


def test_the_way_goes_round_the_peninsula_clear_of_land():
    chart = peninsula_chart()
    field = way_field(chart, from_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M, params=PARAMS, t_s=0.0)
    assert field is not None and field.reaches(FOLLOWER_XY_M)
    path = way_path_xy_m(field, FOLLOWER_XY_M)
    np.testing.assert_allclose(path[0], FOLLOWER_XY_M)
    np.testing.assert_allclose(path[-1], SLOT_XY_M)
    assert path[:, 0].max() > 800.0  # round the tip, east of it
    clearance = chart.clearance_m(dense(path))
    assert clearance.min() >= PARAMS.hull_radius_m + 0.5 * PARAMS.margin_m
    # the first step leads toward the tip (east), not north into the spit
    d = way_direction(field, FOLLOWER_XY_M, chart=chart, params=PARAMS)
    assert d[0] > 0.9


def test_a_follower_steered_by_the_way_reaches_its_slot_and_its_hull_never_touches_land():
    chart = peninsula_chart()
    way = WaterWay(chart=chart)
    track = sail(chart, way, start=FOLLOWER_XY_M, slot=SLOT_XY_M)
    assert math.dist(track[-1], SLOT_XY_M) < 5.0
    clearance = chart.clearance_m(dense(track))
    assert clearance.min() > PARAMS.hull_radius_m + 0.5 * PARAMS.margin_m
    assert track[:, 0].max() > 800.0


def test_the_window_grows_when_its_water_does_not_connect_them():
    # a spit reaching 1.2 km east of the pair: the first window (300 m pad) holds no way round
    land = np.zeros((120, 250), dtype=bool)
    land[48:52, :150] = True
    chart = Chart(land=land, cell_m=10.0)
    field = way_field(chart, from_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M, params=PARAMS, t_s=0.0)
    assert field is not None
    assert field.valid.shape[1] * field.cell_m > 1500.0
    track = sail(chart, WaterWay(chart=chart), start=FOLLOWER_XY_M, slot=SLOT_XY_M, duration_s=1200.0)
    assert math.dist(track[-1], SLOT_XY_M) < 5.0
    assert chart.clearance_m(dense(track)).min() > PARAMS.hull_radius_m


def test_no_way_when_the_slot_is_on_land_or_walled_off():
    chart = peninsula_chart()
    assert way_field(chart, from_xy_m=FOLLOWER_XY_M, slot_xy_m=(300.0, 500.0), params=PARAMS, t_s=0.0) is None
    land = np.zeros((120, 150), dtype=bool)
    land[48:52, :] = True  # the spit reaches across: no water way
    walled = Chart(land=land, cell_m=10.0)
    assert way_field(walled, from_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M, params=PARAMS, t_s=0.0) is None
    assert WaterWay(chart=walled).direction(t_s=0.0, own_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M) is None


def test_blocked_by_the_straight_way_or_by_the_way_ahead():
    way = WaterWay(chart=peninsula_chart())
    assert way.blocked(own_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M)
    assert not way.blocked(own_xy_m=(1000.0, 300.0), slot_xy_m=(1000.0, 700.0))
    # slot clear ahead, but heading north-west at 7 m/s: in 10 s into the spit's tip
    assert way.blocked(own_xy_m=(850.0, 440.0), slot_xy_m=(1000.0, 700.0), velocity_xy_mps=(-4.0, 6.0))
    assert not way.blocked(own_xy_m=(850.0, 440.0), slot_xy_m=(1000.0, 700.0), velocity_xy_mps=(4.0, 6.0))
    assert not way.blocked(own_xy_m=(850.0, 440.0))


def test_the_field_is_marched_again_only_when_the_slot_moves_or_it_is_old():
    chart = peninsula_chart()
    way = WaterWay(chart=chart, params=WaterWayParams(recompute_cells=2.0, recompute_s=5.0))
    assert way.direction(t_s=0.0, own_xy_m=FOLLOWER_XY_M, slot_xy_m=SLOT_XY_M) is not None
    first = way.way
    assert first.t_s == 0.0
    way.direction(t_s=1.0, own_xy_m=(310.0, 300.0), slot_xy_m=(315.0, 700.0))  # 1.5 cells
    assert way.way is first
    way.direction(t_s=2.0, own_xy_m=(310.0, 300.0), slot_xy_m=(330.0, 700.0))  # 3 cells
    second = way.way
    assert second is not first and second.slot_xy_m == (330.0, 700.0)
    way.direction(t_s=6.9, own_xy_m=(310.0, 300.0), slot_xy_m=(330.0, 700.0))
    assert way.way is second
    way.direction(t_s=7.0, own_xy_m=(310.0, 300.0), slot_xy_m=(330.0, 700.0))
    assert way.way is not second
    # the follower outside the window
    way.direction(t_s=7.5, own_xy_m=(1450.0, 300.0), slot_xy_m=(330.0, 700.0))
    assert way.way.reaches((1450.0, 300.0))


@pytest.mark.parametrize("kwargs", [{"margin_m": 0.0}, {"hull_radius_m": -1.0}, {"recompute_s": math.inf}])
def test_params_are_validated(kwargs):
    with pytest.raises(ValueError):
        WaterWayParams(**kwargs)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1400.0), st.floats(0.0, 1000.0), st.floats(0.0, 1400.0), st.floats(0.0, 1000.0),
       st.floats(0.0, 120.0))
def test_the_straight_way_predicate_is_the_least_clearance_against_the_threshold(x0, y0, x1, y1, clearance_m):
    from autopilot.navigation.planner import min_clearance_m

    chart = peninsula_chart()
    pts = np.array([[x0, y0], [x1, y1]])
    assert straight_way_clear(chart, pts[0], pts[1], clearance_m=clearance_m) == (
        min_clearance_m(chart, pts) >= clearance_m)
