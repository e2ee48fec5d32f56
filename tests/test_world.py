"""Ground truth: collisions of each kind detected once at the right time, slot errors, the
sensor's view of the other vessels, clearances and the recorded files."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from autopilot.navigation.chart import Chart
from autopilot.formation.slots import formation_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.scenario import load_scenario
from autopilot.units import KNOT_MPS
from sim.sensors import RangeSensorParams
from sim.world import TRAJECTORY_COLUMNS, EventLog, TrajectoryWriter, World

U_MPS = 15.0 * KNOT_MPS
STEP_S = 0.1


def _scenario(write_scenario, vessels: str, extra: str = ""):
    return load_scenario(write_scenario(f"""
        name = "world-test"
        [world]
        origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
        {extra}
        [mission]
        waypoints_xy_m = [[0.0, 3000.0]]
        {vessels}
    """))


LEADER_NORTH = """
    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]
    speed_kn = 15.0
    course_deg = 0.0
"""


def _run_until(world: World, seconds: float):
    events = []
    for _ in range(round(seconds / world.step_s)):
        events += world.step()
    return events


def _check_time(event_t_s: float, exact_t_s: float):
    """Detected at the first step at or after the exact instant."""
    assert exact_t_s - 1e-6 <= event_t_s < exact_t_s + STEP_S + 1e-6


def test_an_obstacle_collision_is_reported_once_when_it_begins(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH + """
        [[obstacles]]
        xy_m = [0.0, 300.0]
        collision_radius_m = 50.0
        [[obstacles]]
        xy_m = [10.0, 600.0]
        collision_radius_m = 40.0
    """)
    world = World(sc)
    events = _run_until(world, 100.0)  # straight through both circles
    assert [(e.sysid, e.with_) for e in events] == [(1, "obstacle 1"), (1, "obstacle 2")]
    _check_time(events[0].t_s, 250.0 / U_MPS)  # enters the first circle at y = 250 m
    _check_time(events[1].t_s, (600.0 - math.sqrt(40.0**2 - 10.0**2)) / U_MPS)
    assert world.min_obstacle_clearance_m < 0  # it went right through: negative is inside
    assert world.collisions == events


def test_land_and_leaving_the_chart_are_land_collisions(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH)
    land = np.zeros((80, 40), dtype=bool)  # x in [-500, 500), y in [-500, 1500), 25 m cells
    land[40:42, :] = True  # y in [500, 550)
    sc = dataclasses.replace(sc, chart=Chart(land=land, cell_m=25.0, origin_xy_m=(-500.0, -500.0), geo=sc.chart.geo))
    world = World(sc)
    events = _run_until(world, 250.0)
    assert [(e.sysid, e.with_) for e in events] == [(1, "land"), (1, "land")]
    _check_time(events[0].t_s, (500.0 - world.params.hull_radius_m) / U_MPS)  # the hull touches the coast
    _check_time(events[1].t_s, 1500.0 / U_MPS)  # the centre leaves the chart at its north edge
    assert world.min_obstacle_clearance_m == 0.0
    assert world.min_land_clearance_m == 0.0  # aground


def test_two_hulls_closer_than_their_radii_collide_once(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH + """
        [[vessels]]
        sysid = 2
        xy_m = [0.0, 200.0]
        speed_kn = 15.0
        course_deg = 180.0
    """)
    world = World(sc)
    events = _run_until(world, 30.0)  # head-on, then through each other and apart
    hull_m = world.params.hull_radius_m
    assert [(e.sysid, e.with_) for e in events] == [(1, "vessel 2")]
    _check_time(events[0].t_s, (200.0 - 2 * hull_m) / (2 * U_MPS))
    assert world.min_vessel_separation_m < 2 * hull_m


def test_a_vessel_starting_inside_an_obstacle_collides_at_t0(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH + """
        [[obstacles]]
        xy_m = [0.0, 10.0]
        collision_radius_m = 50.0
    """)
    world = World(sc)
    assert [(c.sysid, c.with_, c.t_s) for c in world.initial_collisions()] == [(1, "obstacle 1", 0.0)]
    assert _run_until(world, 5.0) == []


def test_vessels_hold_their_initial_speed_and_course_until_commanded(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH.replace("course_deg = 0.0", "course_deg = 45.0"))
    world = World(sc)
    _run_until(world, 10.0)
    nav = world.nav_states()[1]
    assert nav.speed_mps == pytest.approx(U_MPS)
    assert math.degrees(nav.course_rad) == pytest.approx(45.0)
    assert nav.xy_m == pytest.approx((10 * U_MPS / math.sqrt(2), 10 * U_MPS / math.sqrt(2)))
    world.set_controls(1, rudder=0.0, throttle=0.0)
    _run_until(world, 60.0)
    assert world.nav_states()[1].speed_mps < 0.01


FORMATION = LEADER_NORTH.replace("course_deg = 0.0", "course_deg = 30.0") + """
    [[vessels]]
    sysid = 2
    xy_m = [{x2}, {y2}]
    speed_kn = 15.0
    course_deg = 30.0
    [[vessels]]
    sysid = 3
    xy_m = [-300.0, -100.0]
    speed_kn = 15.0
    course_deg = 30.0
"""


def test_slot_error_is_from_ground_truth_and_empty_for_the_leader(write_scenario):
    sc0 = _scenario(write_scenario, FORMATION.format(x2=0.0, y2=-100.0))
    slots = formation_slots_fwd_stbd_m(sc0.formation, [2, 3])
    x2, y2 = slot_offset_xy_m(slots[2], math.radians(30.0))  # follower 2 exactly in its slot
    sc = _scenario(write_scenario, FORMATION.format(x2=x2, y2=y2))
    world = World(sc)
    rows = world.trajectory_rows({1: "AUTO", 2: "FOLLOW"})
    assert [r[1] for r in rows] == [1, 2, 3]
    assert rows[0][6] is None and rows[0][7] == "AUTO"
    assert rows[1][6] == pytest.approx(0.0, abs=1e-6) and rows[1][7] == "FOLLOW"
    x3, y3 = slot_offset_xy_m(slots[3], math.radians(30.0))
    assert rows[2][6] == pytest.approx(math.hypot(-300.0 - x3, -100.0 - y3)) and rows[2][7] == "UNKNOWN"
    assert rows[0][4] == pytest.approx(30.0) and rows[0][5] == pytest.approx(U_MPS)


def test_the_sensor_sees_the_other_vessels_not_itself(write_scenario):
    b = math.radians(200.0)
    sc = _scenario(write_scenario, LEADER_NORTH + f"""
        [[vessels]]
        sysid = 2
        xy_m = [{50 * math.sin(b)}, {50 * math.cos(b)}]
    """)
    ranges = World(sc).scan_ranges_m()
    hull_m = World(sc).params.hull_radius_m
    assert ranges[0, 40] == pytest.approx(50.0 - hull_m)  # vessel 2 at 200 deg
    assert ranges[1, 4] == pytest.approx(50.0 - hull_m)   # vessel 1 at 20 deg
    assert int(np.argmin(ranges[0])) == 40 and np.isinf(ranges[0, :30]).all()


def test_the_same_seed_gives_the_same_noisy_scans(write_scenario):
    sc = _scenario(write_scenario, LEADER_NORTH + """
        [[obstacles]]
        xy_m = [0.0, 150.0]
        collision_radius_m = 20.0
    """)
    noisy = RangeSensorParams(noise_std_m=3.0)
    a, b = World(sc, sensor_params=noisy, seed=4), World(sc, sensor_params=noisy, seed=4)
    for _ in range(5):
        a.step(), b.step()
        assert np.array_equal(a.scan_ranges_m(), b.scan_ranges_m())
    assert not np.array_equal(World(sc, sensor_params=noisy, seed=5).scan_ranges_m(),
                              World(sc, sensor_params=noisy, seed=4).scan_ranges_m())


def test_trajectory_and_event_files(tmp_path, write_scenario):
    world = World(_scenario(write_scenario, FORMATION.format(x2=100.0, y2=-100.0)))
    writer = TrajectoryWriter(tmp_path / "trajectory.csv")
    writer.write(world.trajectory_rows({}))
    _run_until(world, 1.0)
    writer.write(world.trajectory_rows({}))
    # flushed: readable before close, as a killed run leaves it
    with (tmp_path / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    writer.close()
    assert tuple(rows[0]) == TRAJECTORY_COLUMNS
    assert [r["t_s"] for r in rows] == ["0.000"] * 3 + ["1.000"] * 3
    assert rows[0]["slot_error_m"] == "" and float(rows[1]["slot_error_m"]) > 0
    assert 0.0 <= float(rows[0]["course_deg"]) < 360.0
    log = EventLog(tmp_path / "sim-events.jsonl")
    log.write({"kind": "collision", "sysid": 2, "with": "obstacle 1", "t_s": 1.5})
    assert json.loads((tmp_path / "sim-events.jsonl").read_text()) == {
        "kind": "collision", "sysid": 2, "with": "obstacle 1", "t_s": 1.5}
    log.close()


def test_advance_then_check_contacts_is_a_step(write_scenario):
    """The simulator integrates (advance) before it sends, and checks the instant's contacts
    after: the same collisions and clearances as step(), each instant checked once."""
    text = LEADER_NORTH + """
        [[obstacles]]
        xy_m = [0.0, 250.0]
        collision_radius_m = 40.0
    """
    stepped, split = World(_scenario(write_scenario, text)), World(_scenario(write_scenario, text))
    events_a, events_b = [], []
    while stepped.time_s < 40.0:
        events_a += stepped.step()
        split.advance()
        events_b += split.check_contacts()
        assert split.check_contacts() == []  # once per instant
        assert np.array_equal(stepped.scan_ranges_m(), split.scan_ranges_m())
    assert events_a == events_b and [e.with_ for e in events_a] == ["obstacle 1"]
    assert stepped.min_obstacle_clearance_m == split.min_obstacle_clearance_m < 0
