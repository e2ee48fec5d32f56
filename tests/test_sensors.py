"""The range sensor: the right sector and distance for obstacles, land, the chart's edge and
other vessels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.navigation.chart import Chart
from autopilot.geo import GeoOrigin
from sim.sensors import LandScanner, RangeSensorParams, add_range_noise_m, circle_ranges_m

GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)


def _brute_circle_sectors(obs, centre, radius, range_m, rays_per_sector=2001):
    """Reference: march many rays through each sector and intersect each with the circle."""
    out = np.full(72, np.inf)
    dx, dy = centre[0] - obs[0], centre[1] - obs[1]
    for i in range(72):
        b = np.radians(i * 5.0 + np.linspace(-2.5, 2.5, rays_per_sector))
        ex, ey = np.sin(b), np.cos(b)
        along = dx * ex + dy * ey
        perp2 = dx * dx + dy * dy - along**2
        ok = (perp2 <= radius**2) & (along > 0)
        hits = along[ok] - np.sqrt(radius**2 - perp2[ok])
        if hits.size and hits.min() <= range_m:
            out[i] = hits.min()
    return out


def _at(bearing_deg, dist_m, origin=(0.0, 0.0)):
    b = math.radians(bearing_deg)
    return (origin[0] + dist_m * math.sin(b), origin[1] + dist_m * math.cos(b))


def test_obstacle_at_a_known_bearing_is_in_its_sector_at_its_edge_distance():
    centre = _at(47.0, 100.0)
    ranges = circle_ranges_m(np.array([[0.0, 0.0]]), np.array([centre]), np.array([10.0]), range_m=200.0)[0]
    # bearing 47 deg is in sector 9 (42.5..47.5 deg): the nearest point of the circle, 100 - 10 m
    assert ranges[9] == pytest.approx(90.0)
    assert int(np.argmin(ranges)) == 9
    # the circle spans 47 +- asin(10/100) = 41.3..52.7 deg, touching sectors 8 to 11 (52.5..57.5 by 0.2 deg)
    assert np.flatnonzero(np.isfinite(ranges)).tolist() == [8, 9, 10, 11]
    np.testing.assert_allclose(ranges, _brute_circle_sectors((0.0, 0.0), centre, 10.0, 200.0), atol=2e-3)


@settings(max_examples=40, deadline=None)
@given(bearing=st.floats(0.0, 359.99), dist=st.floats(20.0, 260.0), radius=st.floats(1.0, 60.0),
       ox=st.floats(-500.0, 500.0), oy=st.floats(-500.0, 500.0))
def test_circle_sectors_match_brute_force_rays(bearing, dist, radius, ox, oy):
    if dist <= radius:
        dist = radius + 1.0
    centre = _at(bearing, dist, origin=(ox, oy))
    got = circle_ranges_m(np.array([[ox, oy]]), np.array([centre]), np.array([radius]), range_m=200.0)[0]
    ref = _brute_circle_sectors((ox, oy), centre, radius, 200.0, rays_per_sector=401)
    both = np.isfinite(got) & np.isfinite(ref)
    assert not (np.isfinite(ref) & ~np.isfinite(got)).any()  # exact: every sampled ray's hit is seen
    # a sector only the exact method sees is grazed between the sampled rays: near the tangent
    grazed = np.isfinite(got) & ~np.isfinite(ref)
    np.testing.assert_allclose(got[grazed], math.sqrt(dist**2 - radius**2), rtol=0.05)
    np.testing.assert_allclose(got[both], ref[both], atol=0.05 + 1e-3 * dist)
    if dist - radius <= 200.0:
        assert np.min(got) == pytest.approx(dist - radius, abs=1e-6)  # the sector holding the bearing


def test_beyond_range_is_inf_and_inside_is_zero():
    far = circle_ranges_m(np.array([[0.0, 0.0]]), np.array([[0.0, 260.0]]), np.array([50.0]), range_m=200.0)[0]
    assert np.isinf(far).all()
    edge = circle_ranges_m(np.array([[0.0, 0.0]]), np.array([[0.0, 245.0]]), np.array([50.0]), range_m=200.0)[0]
    assert edge[0] == pytest.approx(195.0)
    inside = circle_ranges_m(np.array([[0.0, 0.0]]), np.array([[5.0, 5.0]]), np.array([50.0]), range_m=200.0)[0]
    assert (inside == 0.0).all()


def test_an_observer_does_not_see_what_it_is_told_to_exclude():
    pts = np.array([[0.0, 0.0], *[_at(200.0, 50.0)]])
    ranges = circle_ranges_m(pts, pts, np.array([7.5, 7.5]), range_m=200.0, exclude=np.eye(2, dtype=bool))
    assert ranges[0, 40] == pytest.approx(42.5)  # the other hull at 200 deg: sector 40
    assert ranges[1, 4] == pytest.approx(42.5)   # and back at 20 deg: sector 4
    # nothing else: an observer inside its own hull circle would otherwise see 0 everywhere
    # (the hull spans 200 +- asin(7.5 / 50) = 191.4..208.6 deg: sectors 38 to 42)
    assert np.flatnonzero(np.isfinite(ranges[0])).tolist() == [38, 39, 40, 41, 42]
    assert np.flatnonzero(np.isfinite(ranges[1])).tolist() == [2, 3, 4, 5, 6]


def _chart_with_land(cells_xy: list[tuple[int, int]], *, n=40, cell_m=25.0) -> Chart:
    land = np.zeros((n, n), dtype=bool)
    for ix, iy in cells_xy:
        land[iy, ix] = True
    return Chart(land=land, cell_m=cell_m, origin_xy_m=(-500.0, -500.0), geo=GEO)


def test_land_east_of_the_vessel_is_at_the_coast_in_the_east_sector():
    # a north-south strip of land at x in [100, 125) m: columns ix = (100 + 500) / 25 = 24
    chart = _chart_with_land([(24, iy) for iy in range(40)])
    scanner = LandScanner(chart, range_m=200.0)
    ranges = scanner.ranges_m(np.array([[0.0, 10.0]]))[0]
    assert ranges[18] == pytest.approx(100.0)  # due east, 90 deg
    assert int(np.argmin(ranges)) == 18
    # a flat coast 100 m away: a ray at bearing 90 +- b meets it at 100 / cos(b)
    for i in (16, 17, 19, 20):
        off = math.radians(abs(i * 5.0 - 90.0) - 2.5)  # the sector edge nearest east
        assert ranges[i] == pytest.approx(100.0 / math.cos(off), rel=1e-9)
    assert np.isinf(ranges[36]) and np.isinf(ranges[0])  # west and north: open water


def test_a_land_block_at_45_degrees():
    # one cell covering x, y in [100, 125): nearest corner (100, 100) at bearing 45 deg
    chart = _chart_with_land([(24, 24)])
    ranges = LandScanner(chart, range_m=200.0).ranges_m(np.array([[0.0, 0.0]]))[0]
    assert int(np.argmin(ranges)) == 9
    assert ranges[9] == pytest.approx(100.0 * math.sqrt(2.0), abs=1e-9)
    assert np.isfinite(ranges).sum() <= 3


def test_the_charts_edge_is_seen_as_land_and_far_from_it_costs_nothing():
    chart = _chart_with_land([])  # all water, x and y in [-500, 500)
    scanner = LandScanner(chart, range_m=200.0)
    ranges = scanner.ranges_m(np.array([[0.0, 380.0], [0.0, 0.0]]))
    assert ranges[0, 0] == pytest.approx(120.0)  # north edge at y = 500
    assert np.isinf(ranges[1]).all()
    on_land = LandScanner(_chart_with_land([(20, 20)]), range_m=200.0).ranges_m(np.array([[10.0, 10.0]]))
    assert (on_land == 0.0).all()


def test_noise_is_seeded_and_leaves_empty_sectors_empty():
    clean = np.full((2, 72), np.inf)
    clean[0, :10] = 100.0
    a = add_range_noise_m(clean, noise_std_m=2.0, range_m=200.0, rng=np.random.default_rng(7))
    b = add_range_noise_m(clean, noise_std_m=2.0, range_m=200.0, rng=np.random.default_rng(7))
    assert np.array_equal(a, b)
    assert np.isinf(a[1]).all() and np.isinf(a[0, 10:]).all()
    assert 0.0 < np.std(a[0, :10] - 100.0) < 6.0
    assert add_range_noise_m(clean, noise_std_m=0.0, range_m=200.0, rng=np.random.default_rng(0)) is clean


def test_sensor_parameters_are_checked():
    with pytest.raises(ValueError, match="range_m"):
        RangeSensorParams(range_m=0.0)
    with pytest.raises(ValueError, match="noise_std_m"):
        RangeSensorParams(noise_std_m=-1.0)
