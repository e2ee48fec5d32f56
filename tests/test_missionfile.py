"""Mission files: both formats read to the same items, round trips, one-line errors naming the
file and the line or key, and the mission built from a scenario."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_items import MissionItemInt
from autopilot.ground.missionfile import (
    MissionFileError, MissionFileItem, format_plan, format_waypoints, from_wire, to_wire,
    parse_plan, parse_waypoints, read_mission_file, scenario_mission, write_mission_file,
)
from autopilot.scenario import load_scenario

WPL_LINE = "{i}\t0\t3\t16\t0.000000\t50.000000\t0.000000\t0.000000\t30.01\t122.01\t0.000000\t1"


def test_the_example_files_hold_the_same_mission(missions_dir):
    wpl = read_mission_file(missions_dir / "island-crossing.waypoints")
    plan = read_mission_file(missions_dir / "island-crossing.plan")
    assert wpl == plan
    home = wpl[0]
    assert (home.seq, home.command, home.frame) == (0, mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL)
    assert (home.lat_deg, home.lon_deg) == (30.0, 122.0)
    waypoints = [it for it in wpl[1:] if it.is_nav_waypoint]
    assert len(waypoints) == 5 and all(it.params[1] == 50.0 for it in waypoints)
    assert [it.seq for it in wpl] == list(range(len(wpl)))


def test_the_island_crossing_is_on_the_water_of_the_island_chart(missions_dir):
    """missions/island-crossing.* is a route across missions/paper-fms-route.toml's chart."""
    scenario = load_scenario(missions_dir / "paper-fms-route.toml")
    for it in read_mission_file(missions_dir / "island-crossing.plan"):
        xy = scenario.chart.local_of(it.lat_deg, it.lon_deg)
        assert scenario.chart.contains(xy) and scenario.chart.clearance_m(xy)[0] > 300.0


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_the_paper_obstacles_mission_files_are_that_scenarios_mission(missions_dir, suffix):
    """What ``fleetpilot gcs upload`` sends after ``fleetpilot up missions/paper-obstacles.toml``
    is what ``fleetpilot run`` would send."""
    ours = read_mission_file(missions_dir / f"paper-obstacles{suffix}")
    expected = scenario_mission(load_scenario(missions_dir / "paper-obstacles.toml"))
    assert [(it.seq, it.frame, it.command, it.params) for it in ours] == \
        [(it.seq, it.frame, it.command, it.params) for it in expected]
    for a, b in zip(ours, expected):
        assert (a.lat_deg, a.lon_deg) == (pytest.approx(b.lat_deg, abs=1e-7), pytest.approx(b.lon_deg, abs=1e-7))


def test_an_item_without_a_position(tmp_path):
    path = tmp_path / "speed.waypoints"
    path.write_text("QGC WPL 110\n" + WPL_LINE.format(i=0) + "\n1\t0\t2\t178\t0\t5.0\t-1\t0\t0\t0\t0\t1\n")
    speed = read_mission_file(path)[1]
    assert (speed.command_name, speed.has_position, speed.params[1]) == ("MAV_CMD_DO_CHANGE_SPEED", False, 5.0)
    path.write_text("QGC WPL 110\n" + WPL_LINE.format(i=0) + "\n1\t0\t2\t178\t0\t5.0\t-1\t0\t30\t0\t0\t1\n")
    with pytest.raises(MissionFileError, match="line 3: an item in frame 2 has no position"):
        read_mission_file(path)


def test_pymavlink_reads_our_waypoints_file_alike(missions_dir):
    ours = read_mission_file(missions_dir / "island-crossing.waypoints")
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(missions_dir / "island-crossing.waypoints")) == len(ours)
    for it in ours:
        w = loader.wp(it.seq)
        assert (w.command, w.frame, w.x, w.y) == (it.command, it.frame, pytest.approx(it.lat_deg),
                                                  pytest.approx(it.lon_deg))


def test_plan_home_is_planned_home_position_and_null_params_are_nan(tmp_path):
    plan = {"fileType": "Plan", "version": 1, "mission": {
        "plannedHomePosition": [30.5, 122.5, 2.0],
        "items": [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": False,
                   "params": [0, 25, 0, None, 30.6, 122.6, 0]}]}}
    items = parse_plan(json.dumps(plan), path=tmp_path / "x.plan")
    assert [(it.seq, it.lat_deg, it.lon_deg) for it in items] == [(0, 30.5, 122.5), (1, 30.6, 122.6)]
    assert items[0].alt_m == 2.0 and math.isnan(items[1].params[3]) and not items[1].autocontinue


@pytest.mark.parametrize("suffix", [".waypoints", ".plan"])
def test_round_trip_through_a_file(tmp_path, missions_dir, suffix):
    items = read_mission_file(missions_dir / "island-crossing.plan")
    path = tmp_path / f"copy{suffix}"
    write_mission_file(path, items)
    assert read_mission_file(path) == items


_latitudes = st.floats(-90, 90, allow_nan=False)
_longitudes = st.floats(-180, 180, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(points=st.lists(st.tuples(_latitudes, _longitudes, st.floats(0, 500)), min_size=1, max_size=8),
       radius_m=st.floats(0, 1000))
def test_any_mission_survives_both_formats_and_the_wire(points, radius_m):
    items = tuple(MissionFileItem(seq=i, frame=3, command=16, params=(0.0, radius_m, 0.0, 0.0),
                              lat_deg=lat, lon_deg=lon, alt_m=alt) for i, (lat, lon, alt) in enumerate(points))
    wpl = parse_waypoints(format_waypoints(items), path=None)
    for a, b in zip(wpl, items):
        assert a.lat_deg == pytest.approx(b.lat_deg, abs=1e-8) and a.lon_deg == pytest.approx(b.lon_deg, abs=1e-8)
        assert a.params[1] == pytest.approx(b.params[1], abs=1e-6)
    plan = parse_plan(format_plan(items), path=None)
    assert [(it.lat_deg, it.lon_deg) for it in plan] == [(it.lat_deg, it.lon_deg) for it in items]
    for it in items:  # MISSION_ITEM_INT carries degE7: 1e-7 deg, about a centimetre
        back = from_wire(MissionItemInt.from_message(to_wire(it).to_message(target_system=1, target_component=1)))
        assert back.lat_deg == pytest.approx(it.lat_deg, abs=1e-7) and back.seq == it.seq
        assert from_wire(MissionItemInt.from_message(to_wire(it).to_message(target_system=1, target_component=1, as_int=False))).command == 16


@pytest.mark.parametrize("text, where, problem", [
    ("", "line 1", "header"),
    ("QGC WPL 100\n", "line 1", "expected the header 'QGC WPL 110'"),
    ("QGC WPL 110\n", "line 2", "no mission items"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0) + "\n0\t0\t3\t16\n", "line 3", "expected 12 fields"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0) + "\n" + WPL_LINE.format(i=2), "line 3", "INDEX 2 is out of sequence"),
    ("QGC WPL 110\n# a comment\n" + WPL_LINE.format(i=0).replace("50.000000", "fifty"), "line 3",
     "P2 must be a number, got 'fifty'"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0).replace("\t3\t16", "\t1\t16"), "line 2", "frame 1 (MAV_FRAME_LOCAL_NED)"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0).replace("\t3\t16", "\t3\t9999"), "line 2", "command 9999 is not a MAV_CMD"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0).replace("30.01", "95.0"), "line 2", "not a latitude/longitude"),
    ("QGC WPL 110\n" + WPL_LINE.format(i=0)[:-1] + "7", "line 2", "AUTOCONTINUE must be 0 or 1"),
    ("mission:\n  - 1\n", "line 1", "not a mission file"),
])
def test_bad_waypoints_files_name_the_line(tmp_path, text, where, problem):
    path = tmp_path / "bad.waypoints"
    path.write_text(text)
    with pytest.raises(MissionFileError) as info:
        read_mission_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {where}: ") and problem in message and "\n" not in message


def _plan(**mission) -> str:
    body = {"plannedHomePosition": [30.0, 122.0, 0.0],
            "items": [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
                       "params": [0, 50, 0, 0, 30.01, 122.01, 0]}]}
    body.update(mission)
    return json.dumps({"fileType": "Plan", "version": 1, "mission": body}, indent=2)


@pytest.mark.parametrize("text, where, problem", [
    ('{"fileType": "Plan",\n "mission": {,}}', "line 2", "not valid JSON"),
    ('{"fileType": "Mission", "mission": {}}', "fileType", "must be 'Plan'"),
    ('{"fileType": "Plan"}', "mission", "is required"),
    (_plan(plannedHomePosition=[30.0]), "mission.plannedHomePosition", "must be [lat_deg, lon_deg, alt_m]"),
    (_plan(items=[{"type": "ComplexItem", "complexItemType": "survey"}]), "mission.items[0].type", "not supported"),
    (_plan(items=[{"command": "16", "frame": 3, "params": [0] * 7}]), "mission.items[0].command", "integer"),
    (_plan(items=[{"command": 16, "frame": 3, "params": [0] * 6}]), "mission.items[0].params", "7 numbers"),
    (_plan(items=[{"command": 16, "frame": 3, "params": [0] * 7, "autoContinue": 1}]),
     "mission.items[0].autoContinue", "true or false"),
    (_plan(items=[{"command": 16, "frame": 8, "params": [0] * 7}]), "mission.items[0]", "frame 8"),
])
def test_bad_plan_files_name_the_key(tmp_path, text, where, problem):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(MissionFileError) as info:
        read_mission_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {where}: ") and problem in message and "\n" not in message


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(MissionFileError, match="file not found"):
        read_mission_file(tmp_path / "nope.plan")
    with pytest.raises(MissionFileError, match="is a directory"):
        read_mission_file(tmp_path)


def test_scenario_mission_is_home_then_the_goals(write_scenario):
    path = write_scenario("""
        name = "two-goals"
        [world]
        origin = { lat_deg = 30.0, lon_deg = 122.0 }
        [[vessels]]
        sysid = 1
        role = "leader"
        xy_m = [100.0, -200.0]
        [mission]
        waypoints_xy_m = [[1000.0, 0.0], [1000.0, 1000.0]]
        acceptance_radius_m = 40.0
    """)
    scenario = load_scenario(path)
    items = scenario_mission(scenario)
    assert [it.seq for it in items] == [0, 1, 2]
    assert all(it.command == mavlink.MAV_CMD_NAV_WAYPOINT for it in items)
    geo = scenario.world.origin
    for it, xy in zip(items, [(100.0, -200.0), (1000.0, 0.0), (1000.0, 1000.0)]):
        x_m, y_m = geo.to_local_m(it.lat_deg, it.lon_deg)
        assert (x_m, y_m) == (pytest.approx(xy[0], abs=1e-6), pytest.approx(xy[1], abs=1e-6))
    assert items[0].frame == mavlink.MAV_FRAME_GLOBAL
    assert [it.params[1] for it in items[1:]] == [40.0, 40.0]
