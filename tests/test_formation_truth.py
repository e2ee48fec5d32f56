"""The ground truth of a formation in confined water (issue 13): a hull aground is a collision,
the least land clearance from the hull's edge, the shape the simulator overhears from the leader
(its slot errors are to the shaped slots, both simulators), trajectory.csv's shape columns, the
in-tolerance fraction, the FORM events in metrics.json and on the pictures."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.events import EventKind
from autopilot.formation.slots import FormationShape, shaped_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.ground.formation_metrics import HULL_RADIUS_M, formation_in_tolerance, min_land_clearance_m
from autopilot.ground.pictures import draw_formation_error, draw_trajectory, shape_varies
from autopilot.ground.report import (Episode, FormationEvent, Track, build_metrics, formation_changes,
                                     parse_event_text, read_trajectory)
from autopilot.mavlink.telemetry import named_value_float
from autopilot.navigation.chart import Chart
from autopilot.scenario import load_scenario
from autopilot.vessel.output import CoreOutput, Link, To, Transmit
from autopilot.mavlink.telemetry import FORM_COLUMN_NAME, FORM_SCALE_NAME
from sim.formation_shape import overhear_shape
from sim.world import TRAJECTORY_COLUMNS, TrajectoryWriter, World

CELL_M = 10.0
COAST_X_M = 100.0  # land east of x = 100 m


def _scenario(write_scenario, *, leader_x_m: float = 0.0, follower: str = ""):
    """A leader (sysid 1) stopped at (leader_x_m, 0) heading north, land east of x = 100 m on a
    chart of 10 m cells, and any follower given."""
    sc = load_scenario(write_scenario(f"""
        name = "truth-test"
        [world]
        origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
        [formation]
        spacing_m = 200.0
        tolerance_m = 20.0
        [mission]
        waypoints_xy_m = [[0.0, 3000.0]]
        [[vessels]]
        sysid = 1
        role = "leader"
        xy_m = [{leader_x_m}, 0.0]
        speed_kn = 0.0
        course_deg = 0.0
        {follower}
    """))
    land = np.zeros((200, 200), dtype=bool)  # x, y in [-1000, 1000)
    land[:, int((COAST_X_M + 1000.0) / CELL_M):] = True
    return dataclasses.replace(sc, chart=Chart(land=land, cell_m=CELL_M, origin_xy_m=(-1000.0, -1000.0),
                                               geo=sc.chart.geo))


# ------------------------------------------------------------------------------------------------
# Grounding: the hull circle, not the centre
# ------------------------------------------------------------------------------------------------
def test_a_hull_whose_centre_is_5_m_from_land_is_aground(write_scenario):
    world = World(_scenario(write_scenario, leader_x_m=COAST_X_M - 5.0))  # hull radius 7.5 m > 5 m
    assert [(c.sysid, c.with_, c.t_s) for c in world.initial_collisions()] == [(1, "land", 0.0)]
    assert world.min_land_clearance_m == 0.0  # aground: clamped at 0
    assert world.min_obstacle_clearance_m == pytest.approx(5.0)  # the centre's clearance, as before


def test_a_hull_whose_centre_is_10_m_from_land_is_afloat_2_5_m_clear(write_scenario):
    world = World(_scenario(write_scenario, leader_x_m=COAST_X_M - 10.0))
    assert world.initial_collisions() == []
    assert world.min_land_clearance_m == pytest.approx(10.0 - world.params.hull_radius_m)
    for _ in range(20):
        assert world.step() == []  # stopped: it stays afloat
    assert world.min_land_clearance_m == pytest.approx(2.5)


def _open_water(sc):
    return dataclasses.replace(sc, chart=Chart.open_water(min_xy_m=(-1000.0, -1000.0), max_xy_m=(1000.0, 1000.0),
                                                          cell_m=CELL_M, geo=sc.chart.geo))


def test_without_land_the_land_clearance_is_unbounded(write_scenario):
    sc = _open_water(_scenario(write_scenario))
    world = World(sc)
    world.step()
    assert world.min_land_clearance_m == math.inf  # null in sim-summary.json
    assert min_land_clearance_m(sc, {}) == math.inf


def test_min_land_clearance_from_the_tracks_is_from_the_hull_edge(write_scenario):
    sc = _scenario(write_scenario)
    t = np.arange(3.0)
    track = Track(sysid=1, t_s=t, xy_m=np.array([[0.0, 0.0], [80.0, 0.0], [90.0, 0.0]]), course_deg=np.zeros(3),
                  speed_mps=np.zeros(3), slot_error_m=np.full(3, math.nan), modes=("AUTO",) * 3)
    assert min_land_clearance_m(sc, {1: track}) == pytest.approx(10.0 - HULL_RADIUS_M)
    aground = dataclasses.replace(track, xy_m=np.array([[0.0, 0.0], [95.0, 0.0], [150.0, 0.0]]))
    assert min_land_clearance_m(sc, {1: aground}) == 0.0


# ------------------------------------------------------------------------------------------------
# The shape the simulator overhears
# ------------------------------------------------------------------------------------------------
FOLLOWER_2 = """
        [[vessels]]
        sysid = 2
        xy_m = [50.0, -86.6025]
        speed_kn = 0.0
        course_deg = 0.0
"""


def _from(sysid: int, name: str, value: float) -> mavlink.MAVLink_message:
    """A NAMED_VALUE_FLOAT as vessel ``sysid`` sends it (packed, so its header names the sender)."""
    msg = named_value_float(name=name, value=value, time_s=1.0)
    msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))
    return msg


def _open_world(write_scenario) -> World:
    """Leader at the origin heading north, on open water; follower 2 at its V slot scaled by 0.5
    (the V's rank-1 starboard slot, (-173.2, 100) m forward/starboard: at half, 50 m east and
    86.6 m south of the leader)."""
    return World(_open_water(_scenario(write_scenario, follower=FOLLOWER_2)))


def _expected_error_m(world: World, shape: FormationShape) -> float:
    slot = shaped_slots_fwd_stbd_m(world.scenario.formation, [2], shape)[2]
    off = slot_offset_xy_m(slot, 0.0)
    return math.dist(world.nav_states()[2].xy_m, (off[0], off[1]))


def test_the_overheard_scale_and_column_move_the_ground_truth_slot(write_scenario):
    world = _open_world(write_scenario)
    v_error_m = world.slot_errors_m(world.nav_states())[2]
    assert v_error_m == pytest.approx(_expected_error_m(world, FormationShape()))
    assert v_error_m > 100.0  # the whole V's slot is 200 m out; it sits at half
    assert overhear_shape(world, 1, _from(1, FORM_SCALE_NAME, 0.5))
    assert world.shape == FormationShape(scale=0.5)
    assert world.slot_errors_m(world.nav_states())[2] == pytest.approx(0.0, abs=0.01)  # on its half-scale slot
    assert overhear_shape(world, 1, _from(1, FORM_COLUMN_NAME, 1.0))
    column_error_m = world.slot_errors_m(world.nav_states())[2]  # the column's slot: (-0.5 * 200, 0)
    assert column_error_m == pytest.approx(math.dist((50.0, -86.6025), (0.0, -100.0)), abs=0.01)


def test_only_the_leaders_own_shape_values_in_range_count(write_scenario):
    world = _open_world(write_scenario)
    assert not overhear_shape(world, 2, _from(2, FORM_SCALE_NAME, 0.5))  # a follower's
    assert not overhear_shape(world, 1, _from(1, "SLOT_ERR", 0.5))  # another value
    assert not overhear_shape(world, 1, _from(1, FORM_SCALE_NAME, 1.0))  # no change
    assert not overhear_shape(world, 1, _from(1, FORM_SCALE_NAME, 1.5))  # out of range: refused, counted
    assert not overhear_shape(world, 1, _from(1, FORM_COLUMN_NAME, math.nan))
    assert world.shape == FormationShape() and world.shape_refused == 2


def test_both_simulators_overhear_the_leader_on_the_air(write_scenario, tmp_path):
    from sim.inprocess import InProcessFleet
    from sim.lockstep import LockstepParams, LockstepSimulator

    sim = LockstepSimulator(_open_world(write_scenario), params=LockstepParams(), out_dir=tmp_path)
    msg = _from(1, FORM_SCALE_NAME, 0.6)
    sim._on_message(msg, ("127.0.0.1", 40001))  # what the leader sends the simulator for the air
    assert sim.world.shape.scale == pytest.approx(0.6)

    fleet = InProcessFleet(_open_world(write_scenario).scenario)
    fleet._route(1, CoreOutput(transmits=[Transmit(Link.PEER, named_value_float(name=FORM_COLUMN_NAME, value=0.25,
                                                                                time_s=1.0), To.FLEET)]))
    assert fleet.world.shape.column == pytest.approx(0.25)


# ------------------------------------------------------------------------------------------------
# trajectory.csv's shape columns
# ------------------------------------------------------------------------------------------------
def test_the_trajectory_records_the_shape_on_every_row_and_reads_back(write_scenario, tmp_path):
    world = _open_world(write_scenario)
    assert TRAJECTORY_COLUMNS[-2:] == ("formation_scale", "formation_column")
    writer = TrajectoryWriter(tmp_path / "trajectory.csv")
    writer.write(world.trajectory_rows({1: "AUTO", 2: "FOLLOW"}))
    world.set_shape(FormationShape(scale=0.6, column=0.5))
    world.advance()
    writer.write(world.trajectory_rows({1: "AUTO", 2: "FOLLOW"}))
    writer.close()
    with open(tmp_path / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["sysid"], r["formation_scale"], r["formation_column"]) for r in rows] == [
        ("1", "1.0000", "0.0000"), ("2", "1.0000", "0.0000"), ("1", "0.6000", "0.5000"), ("2", "0.6000", "0.5000")]
    tracks = read_trajectory(tmp_path / "trajectory.csv")
    assert list(tracks[1].formation_scale) == [1.0, 0.6] and list(tracks[2].formation_column) == [0.0, 0.5]
    assert tracks[2].modes == ("FOLLOW", "FOLLOW")


def test_a_trajectory_of_an_earlier_run_reads_with_no_shape(tmp_path):
    (tmp_path / "trajectory.csv").write_text("t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode\n"
                                             "0.000,1,0,0,0,0,,AUTO\n", encoding="utf-8")
    track = read_trajectory(tmp_path / "trajectory.csv")[1]
    assert math.isnan(track.formation_scale[0]) and track.modes == ("AUTO",) and not shape_varies(track)


# ------------------------------------------------------------------------------------------------
# formation_in_tolerance_fraction
# ------------------------------------------------------------------------------------------------
def _track(sysid: int, errors) -> Track:
    e = np.asarray(errors, dtype=float)
    n = len(e)
    return Track(sysid=sysid, t_s=np.arange(float(n)), xy_m=np.zeros((n, 2)), course_deg=np.zeros(n),
                 speed_mps=np.zeros(n), slot_error_m=e, modes=("FOLLOW",) * n)


def _errors(n: int, *, out_m: float = 100.0, in_m: float = 5.0, out_at=()) -> np.ndarray:
    e = np.full(n, in_m)
    for a, b in out_at:
        e[a:b] = out_m
    return e


def test_the_in_tolerance_fraction_counts_from_the_first_convergence_outside_episodes():
    # follower 2: in from t = 20 s, out again 60..69 s; follower 3: in from 30 s, out 40..49 s in an episode
    tracks = {2: _track(2, _errors(100, out_at=[(0, 20), (60, 70)])),
              3: _track(3, _errors(100, out_at=[(0, 30), (40, 50)]))}
    episodes = [Episode(sysid=3, start_s=40.0, end_s=49.0)]
    got = formation_in_tolerance(tracks, followers=[2, 3], tolerance_m=20.0, episodes=episodes)
    assert got.since_s == 30.0
    assert got.by_sysid == {2: pytest.approx(60 / 70), 3: 1.0}  # 3: 60 samples counted, all in
    assert got.fraction == pytest.approx(6 / 7)


def test_an_episode_may_excuse_the_first_convergence():
    tracks = {2: _track(2, _errors(100, out_at=[(0, 20), (60, 70)])),
              3: _track(3, _errors(100, out_at=[(0, 30), (40, 50)]))}
    episodes = [Episode(sysid=3, start_s=25.0, end_s=29.0), Episode(sysid=3, start_s=40.0, end_s=49.0)]
    got = formation_in_tolerance(tracks, followers=[2, 3], tolerance_m=20.0, episodes=episodes)
    assert got.since_s == 25.0
    assert got.fraction == pytest.approx(65 / 75) and got.by_sysid[3] == 1.0


def test_never_converged_no_slot_error_and_no_follower():
    tracks = {2: _track(2, _errors(50, out_at=[(0, 50)])), 3: _track(3, _errors(50))}
    never = formation_in_tolerance(tracks, followers=[2, 3], tolerance_m=20.0, episodes=[])
    assert never.fraction is None and never.by_sysid == {}
    with_nan = {2: _track(2, [5.0, math.nan, 5.0, 5.0])}  # no slot error: out
    assert formation_in_tolerance(with_nan, followers=[2], tolerance_m=20.0, episodes=[]).fraction == 0.75
    assert formation_in_tolerance(tracks, followers=[], tolerance_m=20.0, episodes=[]).fraction is None


# ------------------------------------------------------------------------------------------------
# FORM events: metrics.json and the pictures
# ------------------------------------------------------------------------------------------------
def test_the_leaders_form_events_are_its_formation_changes():
    assert parse_event_text("FORM scale=0.60 t=123.4") == FormationEvent(kind=EventKind.FORMATION_SHAPE, shape="scaled",
                                                                          scale=0.6, t_s=123.4)
    column, v = parse_event_text("FORM column t=200.0"), parse_event_text("FORM V t=300.0")
    assert (column.kind, column.shape, column.scale, column.t_s) == (EventKind.FORMATION_SHAPE, "column", None, 200.0)
    assert (v.shape, v.scale) == ("V", 1.0)
    assert parse_event_text("FORMATION lost") is None
    events = [{"sysid": 1, "t_s": 124.0, "text": "FORM scale=0.60 t=123.4"},
              {"sysid": 2, "t_s": 150.0, "text": "FORM column t=150.0"},  # not the leader's
              {"sysid": 1, "t_s": 201.0, "text": "FORM column t=200.0"},
              {"sysid": 1, "t_s": 301.0, "text": "FORM V"}]  # no t=: when it arrived
    assert formation_changes(events, leader=1) == [{"t_s": 123.4, "shape": "scaled", "scale": 0.6},
                                                   {"t_s": 200.0, "shape": "column", "scale": None},
                                                   {"t_s": 301.0, "shape": "V", "scale": 1.0}]


def test_metrics_and_pictures_of_a_run_that_changed_shape(write_scenario, tmp_path):
    sc = _scenario(write_scenario, follower=FOLLOWER_2)
    out = tmp_path / "run"
    out.mkdir()
    with open(out / "trajectory.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        for k in range(100):
            scale, column = (1.0, 0.0) if k < 30 else (0.5, 0.0) if k < 60 else (0.5, 1.0)
            w.writerow([f"{k:.3f}", 1, -500.0, 10.0 * k - 500.0, 0.0, 10.0, "", "AUTO", scale, column])
            w.writerow([f"{k:.3f}", 2, -600.0, 10.0 * k - 600.0, 0.0, 10.0, 5.0, "FOLLOW", scale, column])
    (out / "gcs-events.jsonl").write_text("\n".join(json.dumps({"sysid": 1, "t_s": t, "severity": "NOTICE",
                                                                "text": text})
                                                    for t, text in [(30.0, "FORM scale=0.50 t=30.0"),
                                                                    (60.0, "FORM column t=60.0")]) + "\n")
    m = build_metrics(scenario=sc, out_dir=out, completed=True, wall_time_s=1.0)
    assert m["formation_changes"] == [{"t_s": 30.0, "shape": "scaled", "scale": 0.5},
                                      {"t_s": 60.0, "shape": "column", "scale": None}]
    assert m["formation_in_tolerance_fraction"] == 1.0 and m["formation_in_tolerance_by_sysid"] == {"2": 1.0}
    assert m["min_land_clearance_m"] == pytest.approx(600.0 - HULL_RADIUS_M)  # from the tracks: no summary
    tracks = read_trajectory(out / "trajectory.csv")
    assert shape_varies(tracks[1])
    draw_trajectory(out / "trajectory.png", scenario=sc, tracks=tracks, formation_changes=m["formation_changes"])
    draw_formation_error(out / "formation-error.png", scenario=sc, tracks=tracks,
                         formation_changes=m["formation_changes"])
    assert (out / "trajectory.png").stat().st_size > 10_000 and (out / "formation-error.png").stat().st_size > 10_000
