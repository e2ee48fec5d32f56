"""The scenario files under missions/: they load, they say what the paper says, every vessel
and waypoint is on water, the time limits leave margin, and the island chart is reproducible."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from autopilot.navigation import planner
from autopilot.scenario import load_scenario
from autopilot.units import KNOT_MPS

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
PAPER_SCENARIOS = ("paper-formation", "paper-obstacles", "paper-multi-obstacle", "paper-fms-route")
TABLE_1_KM = {1: (0.0, 0.0), 2: (-0.2, -0.8), 3: (-1.2, -0.9), 4: (-0.6, 0.5), 5: (-1.4, 1.2)}
TABLE_3_KM = {1: (0.8, 0.8), 2: (0.75, 0.4), 3: (0.6, 0.0), 4: (0.4, 0.9), 5: (0.0, 0.6)}
PAPER_GRAPH = {2: (1,), 3: (1, 2), 4: (2,), 5: (3, 4)}  # eq. (19)


def positions_km(scenario) -> dict[int, tuple[float, float]]:
    return {v.sysid: (v.xy_m[0] / 1000.0, v.xy_m[1] / 1000.0) for v in scenario.vessels}


@pytest.fixture(scope="module", params=PAPER_SCENARIOS)
def scenario(request):
    return load_scenario(MISSIONS / f"{request.param}.toml")


def test_every_scenario_file_loads():
    names = sorted(p.stem for p in MISSIONS.glob("*.toml"))
    assert set(PAPER_SCENARIOS) <= set(names)
    for name in names:
        assert load_scenario(MISSIONS / f"{name}.toml").name == name


def test_the_paper_formation_and_fleet(scenario):
    assert [v.sysid for v in scenario.vessels] == [1, 2, 3, 4, 5]
    assert scenario.leader.sysid == 1
    assert dict(scenario.formation.listens_to) == PAPER_GRAPH
    assert scenario.formation.shape == "V" and scenario.formation.wing_angle_deg == 60.0
    expected_spacing_m = 500.0 if scenario.name == "paper-multi-obstacle" else 200.0
    assert scenario.formation.spacing_m == expected_spacing_m
    for v in scenario.vessels:
        assert v.speed_mps == pytest.approx(15.0 * KNOT_MPS)
        assert math.degrees(v.course_rad) == pytest.approx(45.0)
    assert scenario.sensing.range_m == 200.0
    assert scenario.mission.cruise_speed_mps == pytest.approx(15.0 * KNOT_MPS)


def test_table_positions_goals_and_obstacles():
    formation = load_scenario(MISSIONS / "paper-formation.toml")
    assert positions_km(formation) == TABLE_1_KM
    assert formation.mission.waypoints_xy_m == ((5000.0, 5000.0),)
    assert formation.world.chart_path is None and not formation.obstacles

    obstacles = load_scenario(MISSIONS / "paper-obstacles.toml")
    assert positions_km(obstacles) == TABLE_1_KM  # Table 2 is lost: Table 1 reused, as the file says
    assert "Table 2" in (MISSIONS / "paper-obstacles.toml").read_text()
    assert [o.xy_m for o in obstacles.obstacles] == [(400.0, 800.0), (-500.0, 1000.0), (3100.0, 3400.0)]
    assert all(o.collision_radius_m == 50.0 for o in obstacles.obstacles)
    assert obstacles.mission.waypoints_xy_m == ((5000.0, 5000.0),)

    multi = load_scenario(MISSIONS / "paper-multi-obstacle.toml")
    assert positions_km(multi) == TABLE_3_KM
    assert multi.mission.waypoints_xy_m == ((9000.0, 9000.0),)
    assert 6 <= len(multi.obstacles) <= 10
    pts = np.array([o.xy_m for o in multi.obstacles])
    assert (pts >= 2900.0).all() and (pts <= 7000.0).all()  # about the diagonal, 3 to 7 km
    lateral_m = np.abs(pts[:, 0] - pts[:, 1]) / math.sqrt(2.0)
    assert (lateral_m >= 200.0).all() and (lateral_m <= 600.0).all()  # where the wings pass, off the leader's track
    gaps_m = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    assert gaps_m[np.triu_indices(len(pts), 1)].min() >= 400.0  # room to weave


def test_every_start_waypoint_and_obstacle_is_on_water(scenario):
    chart = scenario.chart
    points = [v.xy_m for v in scenario.vessels] + list(scenario.mission.waypoints_xy_m)
    for p in points:
        assert chart.contains(p) and not chart.is_land(p), p
    assert chart.clearance_m(np.array(points)).min() > 100.0  # and not hard by the coast
    for o in scenario.obstacles:
        assert chart.contains(o.xy_m) and not chart.is_land(o.xy_m)
        for v in scenario.vessels:  # nobody starts inside an obstacle's sensing range
            assert math.dist(o.xy_m, v.xy_m) > o.collision_radius_m + scenario.sensing.range_m


def test_time_limits_leave_margin_over_the_route(scenario):
    route = planner.plan_mission_route(
        scenario.chart, start_xy_m=scenario.leader.xy_m, waypoints_xy_m=scenario.mission.waypoints_xy_m,
        method=scenario.mission.planner, safety_distance_m=scenario.mission.safety_distance_m,
    )
    cruise_s = route.length_m / scenario.mission.cruise_speed_mps
    assert scenario.mission.time_limit_s >= 1.5 * cruise_s


def test_the_fms_route_scenario_crosses_the_island_chart():
    s = load_scenario(MISSIONS / "paper-fms-route.toml")
    assert s.world.chart_path == MISSIONS / "charts" / "paper-islands.png"
    assert s.chart.shape == (200, 200) and s.chart.cell_m == 50.0
    assert s.mission.planner == "fms"
    start, goal = s.leader.xy_m, s.mission.waypoints_xy_m[-1]
    with pytest.raises(planner.NoRouteError):  # the straight line runs over islands
        planner.plan_route(s.chart, start_xy_m=start, goal_xy_m=goal, method="direct")
    fms = planner.plan_route(s.chart, start_xy_m=start, goal_xy_m=goal, safety_distance_m=s.mission.safety_distance_m)
    # the V spreads 200 m either side of the leader's track: the route leaves it that much water
    assert fms.min_clearance_m >= 2.0 * s.formation.spacing_m * math.sin(math.radians(30.0))
    # the followers start in their V slots
    from autopilot.formation.slots import formation_slots_fwd_stbd_m, slot_offset_xy_m

    slots = formation_slots_fwd_stbd_m(s.formation, [v.sysid for v in s.followers])
    for v in s.followers:
        expected = np.asarray(start) + slot_offset_xy_m(slots[v.sysid], s.leader.course_rad)
        assert math.dist(v.xy_m, expected) < 1.0


def test_the_island_chart_is_what_its_script_draws():
    spec = importlib.util.spec_from_file_location("make_paper_islands", MISSIONS / "charts" / "make_paper_islands.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with Image.open(MISSIONS / "charts" / "paper-islands.png") as im:
        assert im.size == (200, 200)
        png_land = np.asarray(im.convert("L")) <= 127
    np.testing.assert_array_equal(png_land, module.land_mask())
    assert 0.1 < png_land.mean() < 0.4  # several islands, mostly water
