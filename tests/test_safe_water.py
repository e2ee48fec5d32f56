"""Slots moved to safe water (autopilot.formation.safe_water): analytic cases on a straight
coast, and properties on random channel charts (every projected slot at least the asked
clearance from land, within the method's tolerance; a slot already safe is not moved)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.formation.safe_water import SafeWater, pushed_out_of_discs_xy_m, safe_slot_xy_m
from autopilot.navigation.chart import Chart

#: the method's tolerance (module docstring): a safe cell's centre is at least
#: D - (sqrt(2) - 1) c / 2 from land
TOLERANCE_CELLS = (math.sqrt(2.0) - 1.0) / 2.0


def coast_chart(cell_m: float = 10.0) -> Chart:
    """Land west of x = 100 m (columns 0-9), water east to 1000 m, 60 rows."""
    land = np.zeros((60, 100), dtype=bool)
    land[:, :10] = True
    return Chart(land=land, cell_m=cell_m)


def channel_chart(seed: int, *, cell_m: float) -> Chart:
    """A winding channel running north through a 90 x 70-cell chart: water where
    |x - centre(y)| < half_width(y), both smooth random curves, plus one random islet."""
    rng = np.random.default_rng(seed)
    ny, nx = 90, 70
    iy = np.arange(ny)[:, None]
    ix = np.arange(nx)[None, :]
    phase, amp = rng.uniform(0, 2 * math.pi, 2), rng.uniform(3.0, 12.0, 2)
    centre = nx / 2 + amp[0] * np.sin(2 * math.pi * iy / ny + phase[0])
    half = rng.uniform(12.0, 20.0) + amp[1] / 3.0 * np.sin(4 * math.pi * iy / ny + phase[1])
    land = np.abs(ix - centre) >= half
    cy, cx, r = rng.uniform(10, ny - 10), rng.uniform(25, nx - 25), rng.uniform(1.0, 4.0)
    land |= (iy - cy) ** 2 + (ix - cx) ** 2 <= r * r
    return Chart(land=land, cell_m=cell_m, origin_xy_m=(-350.0, -200.0))


# ------------------------------------------------------------------------------------------------
# analytic
# ------------------------------------------------------------------------------------------------
def test_a_slot_near_a_straight_coast_moves_straight_out_to_the_clearance():
    chart = coast_chart()
    safe = SafeWater(chart=chart, clearance_m=60.0)
    # 20 m off the coast (x = 120 m): straight out to 60 m from it
    xy, moved = safe_slot_xy_m(safe, (120.0, 303.0))
    assert moved
    np.testing.assert_allclose(xy, (160.0, 303.0))
    assert float(chart.clearance_m(xy[None])[0]) >= 60.0
    # on land: to the nearest safe cell's centre, the first column whose centre is 60 m from the
    # coast's face (x = 160..170 m: 165 m), the row's centre
    xy, moved = safe_slot_xy_m(safe, (40.0, 303.0))
    assert moved
    np.testing.assert_allclose(xy, (165.0, 305.0))


def test_a_safe_slot_is_not_moved_and_off_the_chart_nothing_is_known():
    safe = SafeWater(chart=coast_chart(), clearance_m=60.0)
    for p in ((161.0, 10.0), (500.0, 300.0), (999.0, 599.0), (-50.0, 10.0), (2000.0, 10.0)):
        xy, moved = safe_slot_xy_m(safe, p)
        assert not moved and tuple(xy) == p


def test_open_water_is_all_safe():
    chart = Chart(land=np.zeros((10, 10), dtype=bool), cell_m=25.0)
    safe = SafeWater(chart=chart, clearance_m=500.0)
    xy, moved = safe_slot_xy_m(safe, (12.0, 13.0))
    assert not moved and tuple(xy) == (12.0, 13.0)


def test_the_table_is_computed_on_first_use_and_kept():
    safe = SafeWater(chart=coast_chart(), clearance_m=60.0)
    assert "nearest_safe_cell" not in safe.__dict__
    safe_slot_xy_m(safe, (500.0, 300.0))  # safe: no table needed
    assert "nearest_safe_cell" not in safe.__dict__
    safe_slot_xy_m(safe, (110.0, 300.0))  # straight out: the nearest land only
    assert "nearest_safe_cell" not in safe.__dict__
    land = safe.__dict__["nearest_land_cell"]
    safe_slot_xy_m(safe, (50.0, 300.0))  # on land: the table
    table = safe.__dict__["nearest_safe_cell"]
    safe_slot_xy_m(safe, (55.0, 200.0))
    safe_slot_xy_m(safe, (115.0, 200.0))
    assert safe.__dict__["nearest_safe_cell"] is table and safe.__dict__["nearest_land_cell"] is land


def test_in_a_bay_narrower_than_twice_the_clearance_it_goes_to_the_nearest_safe_cell():
    # a bay 60 m wide cut 200 m into the coast: straight out from one side is too near the other
    land = np.zeros((60, 100), dtype=bool)
    land[:, :30] = True
    land[30:33, 10:30] = False  # the bay, x 100..300, y 300..330
    chart = Chart(land=land, cell_m=10.0)
    xy, moved = safe_slot_xy_m(SafeWater(chart=chart, clearance_m=60.0), (150.0, 315.0))
    assert moved and float(chart.clearance_m(xy[None])[0]) >= 60.0 - TOLERANCE_CELLS * 10.0
    assert xy[0] > 300.0  # out of the bay


def test_nowhere_safe_goes_to_the_farthest_water():
    land = np.zeros((5, 7), dtype=bool)
    land[:, 0] = land[:, -1] = True
    chart = Chart(land=land, cell_m=10.0)
    xy, moved = safe_slot_xy_m(SafeWater(chart=chart, clearance_m=200.0), (12.0, 12.0))
    assert moved and xy[0] == pytest.approx(35.0)  # the middle column, farthest from both coasts


def test_a_disc_pushes_radially_out_to_its_edge_plus_the_clearance():
    xy, moved = pushed_out_of_discs_xy_m((130.0, 0.0), discs_xy_m=[(100.0, 0.0)], discs_radius_m=[20.0],
                                         clearance_m=60.0)
    assert moved
    np.testing.assert_allclose(xy, (180.0, 0.0))
    xy, moved = pushed_out_of_discs_xy_m((100.0, 0.0), discs_xy_m=[(100.0, 0.0)], discs_radius_m=[20.0],
                                         clearance_m=60.0)
    np.testing.assert_allclose(xy, (180.0, 0.0))  # on the centre: east
    xy, moved = pushed_out_of_discs_xy_m((100.0, 81.0), discs_xy_m=[(100.0, 0.0)], discs_radius_m=[20.0],
                                         clearance_m=60.0)
    assert not moved and tuple(xy) == (100.0, 81.0)
    with pytest.raises(ValueError, match="radii"):
        pushed_out_of_discs_xy_m((0.0, 0.0), discs_xy_m=[(1.0, 1.0)], discs_radius_m=[], clearance_m=1.0)


def test_a_disc_near_the_coast_then_the_chart_has_the_last_word():
    chart = coast_chart()
    safe = SafeWater(chart=chart, clearance_m=60.0)
    # an obstacle 150 m off the coast; the slot west of it is pushed toward the coast, then back
    xy, moved = safe_slot_xy_m(safe, (230.0, 300.0), discs_xy_m=[(250.0, 300.0)], discs_radius_m=[10.0])
    assert moved
    assert float(chart.clearance_m(xy[None])[0]) >= 60.0 - TOLERANCE_CELLS * chart.cell_m
    # east of it, pushed into open water: both kept
    xy, moved = safe_slot_xy_m(safe, (270.0, 300.0), discs_xy_m=[(250.0, 300.0)], discs_radius_m=[10.0])
    np.testing.assert_allclose(xy, (320.0, 300.0))


def test_bad_clearance_is_refused():
    with pytest.raises(ValueError, match="clearance_m"):
        SafeWater(chart=coast_chart(), clearance_m=-1.0)


# ------------------------------------------------------------------------------------------------
# properties on random channel charts
# ------------------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), cell_m=st.sampled_from([10.0, 15.0, 20.0, 25.0]),
       clearance_m=st.floats(0.0, 120.0),
       slots=st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)), min_size=1, max_size=8))
def test_every_projected_slot_is_in_safe_water(seed, cell_m, clearance_m, slots):
    chart = channel_chart(seed, cell_m=cell_m)
    safe = SafeWater(chart=chart, clearance_m=clearance_m)
    if not safe.safe_cells.any():
        return  # nowhere safe: tested on its own
    x_min, x_max, y_min, y_max = chart.extent_xy_m
    for u, v in slots:
        p = (x_min + u * (x_max - x_min - 1e-6), y_min + v * (y_max - y_min - 1e-6))
        before = float(chart.clearance_m(np.array([p]))[0])
        xy, moved = safe_slot_xy_m(safe, p)
        after = float(chart.clearance_m(xy[None])[0])
        assert after >= clearance_m - TOLERANCE_CELLS * cell_m - 1e-9, (p, xy, after)
        if before >= clearance_m:
            assert not moved and tuple(xy) == p  # already safe: not moved
        else:
            assert moved
            # to the nearest safe water, give or take the cell it was in
            iy, ix = np.nonzero(safe.safe_cells)
            ys, xs = chart.cell_centres_m()
            nearest_m = float(np.hypot(xs[0, ix] - p[0], ys[iy, 0] - p[1]).min())
            assert math.dist(xy, p) <= nearest_m + math.sqrt(2.0) * cell_m + 1e-9


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), clearance_m=st.floats(0.0, 100.0),
       slot=st.tuples(st.floats(-300.0, 300.0), st.floats(-300.0, 300.0)))
def test_slots_keep_clear_of_discs_in_open_water(seed, clearance_m, slot):
    rng = np.random.default_rng(seed)
    # discs far enough apart that no slot can be too near two: each push settles it for good
    k = int(rng.integers(1, 4))
    centres = np.column_stack((np.arange(k) * 600.0 - 600.0, rng.uniform(-100.0, 100.0, k)))
    radii = rng.uniform(5.0, 80.0, k)
    chart = Chart(land=np.zeros((40, 40), dtype=bool), cell_m=50.0, origin_xy_m=(-1000.0, -1000.0))
    xy, moved = safe_slot_xy_m(SafeWater(chart=chart, clearance_m=clearance_m), slot, discs_xy_m=centres,
                               discs_radius_m=radii)
    edges = np.hypot(*(xy - centres).T) - radii
    assert edges.min() >= clearance_m - 1e-9
    was_clear = (np.hypot(*(np.asarray(slot) - centres).T) - radii).min() >= clearance_m
    assert moved != was_clear
    if was_clear:
        assert tuple(xy) == slot
