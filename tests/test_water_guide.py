"""A follower in confined water (autopilot.formation.water_guide and its hook in Follower.step):
its slot on a spit of land goes to safe water, its straight way across the spit is replaced by
the water way round it, and the chart's land is left out of its APF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.formation.follower import Follower
from autopilot.formation.lookout import Obstacles
from autopilot.formation.peers import PeerState, PeerTable
from autopilot.formation.lookout import charted, without_charted_land
from autopilot.formation.water_guide import WaterGuide
from autopilot.navigation.chart import Chart
from autopilot.state import NavState
from autopilot.vessel.params import Params

#: a slot 100 m astern of the leader
SLOTS = {2: (-100.0, 0.0)}
SPEED_MPS = 5.0


def spit_chart() -> Chart:
    """1.5 x 1.2 km of 10-m cells; a spit 40 m wide from the west edge to x = 800 m, y 480..520 m."""
    land = np.zeros((120, 150), dtype=bool)
    land[48:52, :80] = True
    return Chart(land=land, cell_m=10.0)


def nav(t_s: float, xy, vel=(0.0, SPEED_MPS)) -> NavState:
    return NavState(time_s=t_s, xy_m=tuple(xy), heading_rad=math.atan2(vel[0], vel[1]), vel_xy_mps=tuple(vel),
                    yaw_rate_radps=0.0, water_speed_mps=math.hypot(*vel), lat_deg=0.0, lon_deg=0.0)


def leader_at(t_s: float, xy) -> PeerTable:
    peers = PeerTable()
    peers.update(PeerState.from_course_speed(sysid=1, xy_m=tuple(xy), course_rad=0.0, speed_mps=SPEED_MPS,
                                             time_s=t_s))
    return peers


def follower(chart: Chart | None) -> Follower:
    return Follower(sysid=2, leader_sysid=1, listens_to=(1,), slots_fwd_stbd_m=SLOTS, params=Params.defaults(),
                    chart=chart)


def test_a_slot_on_the_spit_goes_to_safe_water():
    chart = spit_chart()
    guide = WaterGuide(chart=chart, land_safe_m=60.0)
    out = guide.guide(t_s=0.0, own_xy_m=(1000.0, 300.0), goal_xy_m=(300.0, 500.0),
                      goal_velocity_xy_mps=(0.0, 0.0), obstacles=Obstacles())
    assert out.moved
    assert float(chart.clearance_m(out.goal_xy_m[None])[0]) >= 60.0 - 0.21 * chart.cell_m
    assert abs(out.goal_xy_m[0] - 300.0) <= 10.0  # straight off the spit (north or south)


def test_the_follower_goes_round_the_spit_instead_of_across_it():
    f = follower(spit_chart())
    # the leader at (300, 700) heading north: the slot is (300, 600), north of the spit; the
    # follower south of it at (300, 300)
    out = f.step(nav=nav(10.0, (300.0, 300.0)), peers=leader_at(10.0, (300.0, 700.0)), obstacles=Obstacles())
    v = out.velocity_xy_mps
    assert v[0] > 0.9 * math.hypot(*v)  # east, toward the spit's tip
    assert math.hypot(*v) >= f._apf.min_speed_mps
    assert out.slot_error_m == math.dist((300.0, 300.0), (300.0, 600.0))  # the error is to the slot
    # without the chart it would head north for its slot, across the spit
    bare = follower(None).step(nav=nav(10.0, (300.0, 300.0)), peers=leader_at(10.0, (300.0, 700.0)),
                               obstacles=Obstacles())
    assert bare.velocity_xy_mps[1] > 0.9 * math.hypot(*bare.velocity_xy_mps)


def test_a_clear_way_is_the_straight_one():
    out = follower(spit_chart()).step(nav=nav(10.0, (1200.0, 300.0)), peers=leader_at(10.0, (1200.0, 700.0)),
                                      obstacles=Obstacles())
    v = out.velocity_xy_mps
    assert v[1] > 0.99 * math.hypot(*v)


def test_open_water_has_no_guide():
    assert follower(None)._water is None
    assert follower(Chart(land=np.zeros((10, 10), dtype=bool), cell_m=50.0))._water is None
    assert follower(spit_chart())._water is not None


def test_the_charts_land_is_left_out_of_the_apf():
    chart = spit_chart()
    # a chart land point, a return on the spit's edge, one off the chart, and a buoy in open water
    obstacles = Obstacles(xy_m=np.array([[405.0, 515.0], [405.0, 521.0], [-20.0, 300.0], [1000.0, 900.0]]),
                          radii_m=np.array([7.07, 0.0, 0.0, 0.0]),
                          returns_xy_m=np.array([[405.0, 521.0], [-20.0, 300.0], [1000.0, 900.0], [1004.0, 902.0]]))
    np.testing.assert_array_equal(charted(chart, obstacles.xy_m), [True, True, True, False])
    seen = without_charted_land(chart, obstacles)
    np.testing.assert_array_equal(seen.xy_m, [[1000.0, 900.0]])
    np.testing.assert_array_equal(seen.radii_m, [0.0])
    np.testing.assert_array_equal(seen.returns_xy_m, [[1000.0, 900.0], [1004.0, 902.0]])


def test_a_found_obstacle_pushes_the_slot_out():
    chart = spit_chart()
    guide = WaterGuide(chart=chart, land_safe_m=60.0)
    returns = np.array([[1000.0, 900.0], [1010.0, 900.0]])  # a 10-m object seen from the south
    out = guide.guide(t_s=0.0, own_xy_m=(1005.0, 700.0), goal_xy_m=(1005.0, 910.0), goal_velocity_xy_mps=(0.0, 0.0),
                      obstacles=Obstacles(xy_m=returns[:1], radii_m=np.zeros(1), returns_xy_m=returns))
    assert out.moved
    # the disc: radius 5 m, centre 5 m behind the nearest return (1005 is nearer: (1000, 900)
    # and (1010, 900) are equally near, the first is taken)
    assert min(math.dist(out.goal_xy_m, r) for r in returns) >= 60.0 - 10.0


def test_a_new_land_safe_distance_makes_the_table_again():
    guide = WaterGuide(chart=spit_chart(), land_safe_m=60.0)
    first = guide.safe
    guide.set_land_safe(60.0)
    assert guide.safe is first
    guide.set_land_safe(100.0)
    assert guide.safe is not first and guide.safe.clearance_m == 100.0
    f = follower(spit_chart())
    f.set_params(Params.defaults().with_values({"FORM_LAND_SAFE": 120.0}))
    assert f._water.safe.clearance_m == 120.0


def test_a_velocity_that_would_run_aground_is_turned_along_the_water_way():
    guide = WaterGuide(chart=spit_chart(), land_safe_m=60.0)
    # south of the spit's tip heading north at 6 m/s: aground within 10 s
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(780.0, 440.0), goal_xy_m=(1000.0, 700.0), velocity_xy_mps=(0.0, 6.0),
                            moving_xy_mps=(0.0, 0.0), push_mps=2.0)
    assert math.hypot(*v) == pytest.approx(6.0)
    assert v[0] > 0.5 * 6.0  # round the tip, east
    # heading east, clear: unchanged
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(780.0, 440.0), goal_xy_m=(1000.0, 700.0), velocity_xy_mps=(6.0, 0.0),
                            moving_xy_mps=(0.0, 0.0), push_mps=2.0)
    assert tuple(v) == (6.0, 0.0)
    # slow, 50 m off the spit heading for it: the way ahead is at least the look-ahead (60 m)
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(400.0, 430.0), goal_xy_m=(300.0, 300.0), velocity_xy_mps=(0.0, 2.0),
                            moving_xy_mps=(0.0, 0.0), push_mps=2.0)
    assert v[1] < 1.0


def test_within_the_margin_of_land_nothing_closes_on_it():
    guide = WaterGuide(chart=spit_chart(), land_safe_m=60.0)
    # 17.5 m south of the spit's face (y = 480 m): half-way into the margin (37.5 m)
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(400.0, 462.5), goal_xy_m=(400.0, 470.0), velocity_xy_mps=(3.0, 4.0),
                            moving_xy_mps=(0.0, 0.0), push_mps=2.0)
    # the northward part goes; pushed south at 2 m/s * 20/30; the slot north of it is no way to go
    assert v[1] == pytest.approx(-2.0 * 20.0 / 30.0, abs=0.5)


def test_a_slot_sliding_along_the_coast_moves_with_it():
    guide = WaterGuide(chart=spit_chart(), land_safe_m=60.0)
    # a slot 20 m south of the spit moving east along it: projected 60 m off, it moves east too
    out = guide.guide(t_s=0.0, own_xy_m=(300.0, 300.0), goal_xy_m=(300.0, 460.0), goal_velocity_xy_mps=(5.0, 0.0),
                      obstacles=Obstacles())
    np.testing.assert_allclose(out.goal_xy_m, (300.0, 420.0), atol=1e-3)
    np.testing.assert_allclose(out.goal_velocity_xy_mps, (5.0, 0.0), atol=1e-3)
    # moving north into the spit: the safe slot stays put (its velocity 0); far from land the
    # slot's own velocity
    out = guide.guide(t_s=0.0, own_xy_m=(300.0, 300.0), goal_xy_m=(300.0, 430.0), goal_velocity_xy_mps=(0.0, 5.0),
                      obstacles=Obstacles())
    np.testing.assert_allclose(out.goal_velocity_xy_mps, (0.0, 0.0), atol=1e-3)
    out = guide.guide(t_s=0.0, own_xy_m=(300.0, 300.0), goal_xy_m=(300.0, 200.0), goal_velocity_xy_mps=(1.0, 2.0),
                      obstacles=Obstacles())
    assert not out.moved and tuple(out.goal_velocity_xy_mps) == (1.0, 2.0)


def test_a_vessel_carrying_its_way_toward_land_turns_slowly():
    guide = WaterGuide(chart=spit_chart(), land_safe_m=60.0)
    # 80 m south of the spit, still moving north at 6 m/s while told to go east at 8 m/s
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(400.0, 400.0), goal_xy_m=(900.0, 300.0), velocity_xy_mps=(8.0, 0.0),
                            moving_xy_mps=(0.0, 6.0), push_mps=2.0)
    np.testing.assert_allclose(v, (2.0, 0.0))
    v = guide.keep_off_land(t_s=0.0, own_xy_m=(400.0, 400.0), goal_xy_m=(900.0, 300.0), velocity_xy_mps=(8.0, 0.0),
                            moving_xy_mps=(6.0, 0.0), push_mps=2.0)
    np.testing.assert_allclose(v, (8.0, 0.0))
