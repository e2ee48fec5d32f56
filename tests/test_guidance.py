"""Lookahead-based LOS guidance (Fossen 2021, sec. 12.4): the course law on a straight segment,
switching by passing the segment's end and by the circle of acceptance, and the aim point on
a polyline."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, strategies as st

from autopilot.navigation.guidance import advance_segment, los_command, point_along_route, route_length_m, segment_frame

NORTH = [(0.0, 0.0), (0.0, 1000.0)]
EAST = [(0.0, 0.0), (1000.0, 0.0)]


def test_segment_frame_along_and_cross_track():
    frame = segment_frame((0.0, 0.0), (0.0, 100.0), (10.0, 50.0))
    assert frame.along_m == pytest.approx(50.0)
    assert frame.cross_m == pytest.approx(10.0)  # east of a northbound path is starboard
    assert frame.path_rad == pytest.approx(0.0)
    frame = segment_frame((0.0, 0.0), (100.0, 0.0), (50.0, 10.0))
    assert frame.path_rad == pytest.approx(math.pi / 2)
    assert frame.cross_m == pytest.approx(-10.0)  # north of an eastbound path is port


@pytest.mark.parametrize("route, xy, expected_deg", [
    (NORTH, (0.0, 100.0), 0.0),             # on the path: along it
    (NORTH, (80.0, 100.0), -45.0),          # y_e = Delta to starboard: 45 deg to port
    (NORTH, (-80.0, 100.0), 45.0),
    (EAST, (100.0, 80.0), 90.0 + 45.0),     # north (port) of an eastbound path: turn starboard
])
def test_los_course_is_fossen_law_on_a_straight_segment(route, xy, expected_deg):
    cmd = los_command(route, 0, xy, lookahead_m=80.0, acceptance_radius_m=50.0)
    assert math.degrees(cmd.course_rad) == pytest.approx(expected_deg)


@given(st.floats(min_value=-2000.0, max_value=2000.0), st.floats(min_value=0.0, max_value=400.0),
       st.floats(min_value=5.0, max_value=500.0))
def test_los_course_closes_the_cross_track_error(x, y, lookahead):
    cmd = los_command(NORTH, 0, (x, y), lookahead_m=lookahead, acceptance_radius_m=10.0)
    assert abs(cmd.course_rad) < math.pi / 2  # always makes way along the path
    assert abs(math.tan(cmd.course_rad) + x / lookahead) < 1e-6  # chi = -atan(y_e / Delta)


def test_switching_by_passing_the_end_and_by_acceptance():
    route = [(0.0, 0.0), (0.0, 100.0), (100.0, 100.0)]
    assert advance_segment(route, 0, (0.0, 50.0), acceptance_radius_m=10.0) == (0, False)
    assert advance_segment(route, 0, (5.0, 101.0), acceptance_radius_m=10.0) == (1, False)  # passed vertex 1
    assert advance_segment(route, 0, (95.0, 100.0), acceptance_radius_m=10.0) == (1, True)  # inside the circle
    assert advance_segment(route, 1, (150.0, 120.0), acceptance_radius_m=10.0) == (1, True)  # passed the end


def test_aim_point_walks_across_vertices_and_turns_early():
    route = [(0.0, 0.0), (0.0, 100.0), (100.0, 100.0)]
    assert point_along_route(route, 0, 150.0) == pytest.approx((50.0, 100.0))
    assert point_along_route(route, 0, 1e6) == (100.0, 100.0)
    cmd = los_command(route, 0, (0.0, 90.0), lookahead_m=50.0, acceptance_radius_m=10.0)
    # aim point (40, 100): the bearing from (0, 90)
    assert cmd.course_rad == pytest.approx(math.atan2(40.0, 10.0))
    assert cmd.segment_index == 0 and not cmd.finished
    assert route_length_m(route) == pytest.approx(200.0)


def test_near_the_end_it_aims_at_the_end():
    cmd = los_command(NORTH, 0, (30.0, 960.0), lookahead_m=80.0, acceptance_radius_m=10.0)
    assert cmd.course_rad == pytest.approx(math.atan2(-30.0, 40.0))
    assert cmd.distance_to_end_m == pytest.approx(50.0)
