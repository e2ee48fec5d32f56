"""The confined-water scenarios of issue 13 (missions/confined-strait.toml,
missions/harbour-entrance.toml): their charts are what missions/charts/make_confined_charts.py
draws, the water is as wide as the files say (measured on the charts), the fleet is the paper's
V starting in its slots, and the leader's FMS route exists and keeps off the coast."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from autopilot.formation.slots import formation_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.navigation import planner
from autopilot.scenario import load_scenario

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
CONFINED = ("confined-strait", "harbour-entrance")
PAPER_GRAPH = {2: (1,), 3: (1, 2), 4: (2,), 5: (3, 4)}  # eq. (19)
#: the V's full width at 200 m spacing and 60 deg between its wings, and what every slot keeps
#: off land (FORM_LAND_SAFE's default): the water the whole V, and the V at FORM_SCL_MIN's
#: default 0.5, need
V_WIDTH_M = 400.0
LAND_SAFE_M = 60.0
V_NEEDS_M = V_WIDTH_M + 2 * LAND_SAFE_M
HALF_V_NEEDS_M = 0.5 * V_WIDTH_M + 2 * LAND_SAFE_M
#: where the strait's neck lies along x (missions/confined-strait.toml), m
NECK_X_M = (4500.0, 5300.0)


def _charts_module():
    path = MISSIONS / "charts" / "make_confined_charts.py"
    spec = importlib.util.spec_from_file_location("make_confined_charts", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def charts():
    return _charts_module()


@pytest.fixture(scope="module", params=CONFINED)
def scenario(request):
    return load_scenario(MISSIONS / f"{request.param}.toml")


def water_width_m(chart, xy_m, normal_xy) -> float:
    """The width of water through ``xy_m`` along ``normal_xy`` (both ways to the first land), m,
    measured in 2-m steps."""
    n = np.asarray(normal_xy, float) / np.hypot(*normal_xy)
    total = 0.0
    for sign in (1.0, -1.0):
        d = 0.0
        while chart.contains(ahead := tuple(xy_m + sign * (d + 2.0) * n)) and not chart.is_land(ahead):
            d += 2.0
        total += d
    return total


def strait_widths_m(scenario, charts, xs_m) -> np.ndarray:
    """The strait's width at each x, across the centreline's normal."""
    out = []
    for x in xs_m:
        y = float(charts.strait_centreline_y_m(np.array([x]))[0])
        ahead, behind = charts.strait_centreline_y_m(np.array([x + 1.0, x - 1.0]))
        slope = float(ahead - behind) / 2.0
        out.append(water_width_m(scenario.chart, np.array([x, y]), (-slope, 1.0)))
    return np.array(out)


# ------------------------------------------------------------------------------------------------
def test_the_charts_are_what_their_script_draws(charts):
    drawn = {"confined-strait.png": charts.strait_land_mask(), "harbour-entrance.png": charts.harbour_land_mask()}
    for name, mask in drawn.items():
        with Image.open(MISSIONS / "charts" / name) as im:
            png_land = np.asarray(im.convert("L")) <= 127
        np.testing.assert_array_equal(png_land, mask, err_msg=name)
        assert 0.02 < png_land.mean() < 0.5


def test_the_paper_fleet_starts_in_its_v_slots(scenario):
    assert [v.sysid for v in scenario.vessels] == [1, 2, 3, 4, 5] and scenario.leader.sysid == 1
    assert dict(scenario.formation.listens_to) == PAPER_GRAPH
    assert scenario.formation.shape == "V" and scenario.formation.wing_angle_deg == 60.0
    assert scenario.formation.spacing_m == 200.0 and scenario.sensing.range_m == 200.0
    assert scenario.mission.planner == "fms"
    slots = formation_slots_fwd_stbd_m(scenario.formation, [v.sysid for v in scenario.followers])
    for v in scenario.followers:
        assert v.course_rad == scenario.leader.course_rad
        expected = np.asarray(scenario.leader.xy_m) + slot_offset_xy_m(slots[v.sysid], scenario.leader.course_rad)
        assert math.dist(v.xy_m, expected) < 1.0
    assert 0.0 < math.hypot(*scenario.world.current_mps) <= 0.3  # a light current


def test_starts_goals_and_obstacles_are_in_open_water(scenario):
    chart = scenario.chart
    points = [v.xy_m for v in scenario.vessels] + list(scenario.mission.waypoints_xy_m)
    assert chart.clearance_m(np.array(points)).min() > 300.0
    assert 2 <= len(scenario.obstacles) <= 4
    for o in scenario.obstacles:
        assert chart.clearance_m(np.array([o.xy_m]))[0] > o.collision_radius_m
        for v in scenario.vessels:  # nobody starts inside an obstacle's sensing range
            assert math.dist(o.xy_m, v.xy_m) > o.collision_radius_m + scenario.sensing.range_m


def test_the_leaders_fms_route_exists_keeps_off_the_coast_and_the_mission_is_short(scenario):
    route = planner.plan_mission_route(
        scenario.chart, start_xy_m=scenario.leader.xy_m, waypoints_xy_m=scenario.mission.waypoints_xy_m,
        method="fms", safety_distance_m=scenario.mission.safety_distance_m,
    )
    assert route.min_clearance_m >= 100.0
    cruise_s = route.length_m / scenario.mission.cruise_speed_mps
    assert cruise_s <= 1400.0  # the suite's budget: at most about 1500 s of simulation
    assert scenario.mission.time_limit_s >= 1.35 * cruise_s


def test_the_strait_is_open_then_narrower_than_the_v_then_narrower_than_the_half_v_then_open(charts):
    s = load_scenario(MISSIONS / "confined-strait.toml")
    assert s.chart.cell_m == 20.0 and s.chart.shape == (200, 600)
    open_in = strait_widths_m(s, charts, np.arange(-800.0, 500.0, 100.0))
    passage = strait_widths_m(s, charts, np.arange(1300.0, 4200.0, 50.0))
    neck = strait_widths_m(s, charts, np.arange(4550.0, 5300.0, 50.0))
    open_out = strait_widths_m(s, charts, np.arange(7000.0, 10000.0, 250.0))
    assert open_in.min() > 2 * V_NEEDS_M and open_out.min() > 2 * V_NEEDS_M
    # the passage: about as wide as the whole V needs on a straight reach (so its bends and its
    # headland, which narrows it by about 80 m, need a scaled V), wider than the V at scale 0.5
    # needs everywhere
    assert 500.0 <= np.median(passage) <= V_NEEDS_M and passage.max() < V_NEEDS_M + 40.0
    assert 420.0 <= passage.min() <= 460.0
    assert passage.min() > HALF_V_NEEDS_M + 100.0
    # the neck: even the V at scale 0.5 does not fit, the column (its slots on the leader's
    # track) does, FORM_LAND_SAFE either side; and it is straight (a rigid column cuts corners)
    assert 250.0 <= neck.min() and neck.max() <= 305.0 and neck.max() < HALF_V_NEEDS_M
    assert neck.min() > 2 * LAND_SAFE_M + 100.0
    neck_xs = np.arange(*NECK_X_M, 10.0)
    assert np.degrees(np.abs(np.arctan(np.gradient(charts.strait_centreline_y_m(neck_xs), neck_xs)))).max() < 5.0
    # the passage winds: its centreline heads more than 12.5 deg off the strait's axis each way
    xs = np.arange(1200.0, 4300.0, 10.0)
    heading_deg = np.degrees(np.arctan(np.gradient(charts.strait_centreline_y_m(xs), xs)))
    assert heading_deg.max() > 12.5 and heading_deg.min() < -12.5
    # no obstacle near the neck
    for o in s.obstacles:
        assert not NECK_X_M[0] - 500.0 < o.xy_m[0] < NECK_X_M[1] + 500.0


def test_the_harbour_entrance_is_narrower_than_the_half_v_and_the_basin_holds_the_goal(charts):
    s = load_scenario(MISSIONS / "harbour-entrance.toml")
    assert s.chart.cell_m == 15.0
    entrance_m = water_width_m(s.chart, np.array([0.0, charts.BREAKWATER_Y_M]), (1.0, 0.0))
    assert 285.0 <= entrance_m <= 315.0 and entrance_m < HALF_V_NEEDS_M
    # the entrance is a channel between the jetties, 200 m long: as narrow at its seaward end
    channel_m = [water_width_m(s.chart, np.array([0.0, charts.BREAKWATER_Y_M - d]), (1.0, 0.0))
                 for d in (50.0, 100.0, 150.0)]
    assert np.allclose(channel_m, entrance_m, atol=20.0)
    assert water_width_m(s.chart, np.array([0.0, charts.BREAKWATER_Y_M - 300.0]), (1.0, 0.0)) > 2000.0
    # the breakwaters close the basin: along y = 0 the entrance is the only water
    xs = np.arange(-charts.BASIN_HALF_WIDTH_M, charts.BASIN_HALF_WIDTH_M, 5.0)
    water = [not s.chart.is_land((x, charts.BREAKWATER_Y_M)) for x in xs]
    assert math.isclose(sum(water) * 5.0, entrance_m, abs_tol=30.0)
    goal = s.mission.waypoints_xy_m[-1]
    assert charts.BREAKWATER_Y_M < goal[1] < charts.QUAY_Y_M and abs(goal[0]) < charts.BASIN_HALF_WIDTH_M
    assert s.leader.xy_m[1] < charts.BREAKWATER_Y_M - 4000.0  # room to fold the V before the entrance
    # the moored vessels are inside the basin
    for o in s.obstacles:
        assert charts.BREAKWATER_Y_M < o.xy_m[1] < charts.QUAY_Y_M and abs(o.xy_m[0]) < charts.BASIN_HALF_WIDTH_M
