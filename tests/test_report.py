"""The run's report: the formation-event texts, avoidance episodes, formation_converged_s with
analytic expectations, metrics.json from the simulator's files, and the two pictures."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.formation.events import EventKind
from autopilot.ground.report import (
    Episode, FormationEvent, Track, avoidance_episodes,
    build_metrics, formation_converged_s, parse_event_text, read_trajectory, virtual_obstacles, write_report,
)
from autopilot.scenario import load_scenario


@pytest.mark.parametrize("text, expected", [
    ("AVOID enter", FormationEvent(kind=EventKind.AVOIDANCE_ENTERED)),
    ("AVOID enter obstacle 180 m", FormationEvent(kind=EventKind.AVOIDANCE_ENTERED, clearance_m=180.0)),
    ("AVOID leave t=192.5", FormationEvent(kind=EventKind.AVOIDANCE_LEFT, t_s=192.5)),
    ("VOBST x=410.5 y=-3 t=720", FormationEvent(kind=EventKind.VIRTUAL_OBSTACLE, xy_m=(410.5, -3.0), t_s=720.0)),
    ("VOBST x=1e3 y=2.5e2 port", FormationEvent(kind=EventKind.VIRTUAL_OBSTACLE, xy_m=(1000.0, 250.0))),
    # the texts autopilot/avoidance.py writes for people
    ("avoidance entered: obstacle 180 m", FormationEvent(kind=EventKind.AVOIDANCE_ENTERED)),
    ("avoidance left after 30 s", FormationEvent(kind=EventKind.AVOIDANCE_LEFT)),
    ("virtual obstacle port (410,-3)", FormationEvent(kind=EventKind.VIRTUAL_OBSTACLE, xy_m=(410.0, -3.0))),
    ("Armed", None), ("AVOIDANCE enter", None), ("VOBST x=1", None), ("Mission complete", None),
])
def test_parse_event_text(text, expected):
    assert parse_event_text(text) == expected


def _ev(sysid, t_s, text):
    return {"sysid": sysid, "t_s": t_s, "text": text}


def test_episodes_pair_enter_and_leave_per_follower_and_close_at_the_end():
    events = [_ev(3, 162.0, "AVOID enter"), _ev(2, 270.0, "AVOID enter"), _ev(3, 190.0, "AVOID leave"),
              _ev(3, 191.0, "AVOID leave"), _ev(2, 280.0, "AVOID enter"), _ev(2, 999.0, "AVOID leave t=312"),
              _ev(4, 700.0, "AVOID enter"), _ev(4, 701.0, "VOBST x=1 y=2"), _ev(5, None, "AVOID enter")]
    assert avoidance_episodes(events, end_s=800.0) == [
        Episode(sysid=3, start_s=162.0, end_s=190.0), Episode(sysid=2, start_s=270.0, end_s=312.0),
        Episode(sysid=4, start_s=700.0, end_s=800.0)]
    assert virtual_obstacles(events) == [{"sysid": 4, "t_s": 701.0, "xy_m": [1.0, 2.0]}]


def _track(sysid, t, err):
    t = np.asarray(t, float)
    return Track(sysid=sysid, t_s=t, xy_m=np.zeros((len(t), 2)), course_deg=np.zeros(len(t)),
                 speed_mps=np.zeros(len(t)), slot_error_m=np.asarray(err, float), modes=("FOLLOW",) * len(t))


def test_converged_is_the_sample_after_the_last_miss():
    t = np.arange(0.0, 100.0, 1.0)
    # error e(t) = 200 exp(-t / 10): within 20 m from t > 10 ln 10 = 23.03 s, so from t = 24 s
    a = _track(2, t, 200.0 * np.exp(-t / 10.0))
    b = _track(3, t, np.where(t < 40, 50.0, 5.0))
    assert formation_converged_s({2: a}, followers=[2], tolerance_m=20.0, episodes=[]) == 24.0
    assert formation_converged_s({2: a, 3: b}, followers=[2, 3], tolerance_m=20.0, episodes=[]) == 40.0


def test_converged_excuses_a_followers_own_avoidance_only():
    t = np.arange(0.0, 100.0, 1.0)
    detour = np.where((t >= 60) & (t <= 70), 150.0, 5.0)
    a = _track(2, t, detour)
    assert formation_converged_s({2: a}, followers=[2], tolerance_m=20.0, episodes=[]) == 71.0
    assert formation_converged_s({2: a}, followers=[2], tolerance_m=20.0,
                                 episodes=[Episode(sysid=2, start_s=59.5, end_s=70.5)]) == 0.0
    assert formation_converged_s({2: a}, followers=[2], tolerance_m=20.0,
                                 episodes=[Episode(sysid=3, start_s=59.5, end_s=70.5)]) == 71.0


def test_never_converged_and_no_followers():
    t = np.arange(0.0, 10.0, 1.0)
    late = _track(2, t, np.where(t < 9, 5.0, 30.0))
    assert formation_converged_s({2: late}, followers=[2], tolerance_m=20.0, episodes=[]) is None
    unknown = _track(2, t, np.full(len(t), math.nan))
    assert formation_converged_s({2: unknown}, followers=[2], tolerance_m=20.0, episodes=[]) is None
    assert formation_converged_s({1: _track(1, t + 3.0, t)}, followers=[], tolerance_m=20.0, episodes=[]) == 3.0


@settings(max_examples=60, deadline=None)
@given(errors=st.lists(st.floats(0.0, 100.0), min_size=1, max_size=40), tolerance=st.floats(1.0, 50.0))
def test_converged_definition_holds(errors, tolerance):
    t = np.arange(len(errors), dtype=float)
    got = formation_converged_s({2: _track(2, t, errors)}, followers=[2], tolerance_m=tolerance, episodes=[])
    e = np.asarray(errors)
    if got is None:
        assert e[-1] > tolerance
    else:
        assert np.all(e[t >= got] <= tolerance)
        assert got == 0.0 or e[int(got) - 1] > tolerance  # the first such time


SCENARIO = """
    name = "report-check"
    [world]
    origin = { lat_deg = 30.0, lon_deg = 122.0 }
    [[obstacles]]
    xy_m = [500.0, 100.0]
    collision_radius_m = 50.0
    [formation]
    tolerance_m = 20.0
    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]
    [[vessels]]
    sysid = 2
    xy_m = [-100.0, -100.0]
    [mission]
    waypoints_xy_m = [[1000.0, 0.0]]
    planner = "direct"
"""


def _write_run(out, *, with_summary=True):
    out.mkdir()
    with open(out / "trajectory.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "sysid", "x_m", "y_m", "course_deg", "speed_mps", "slot_error_m", "mode"])
        for k in range(101):
            t = float(k)
            w.writerow([f"{t:.3f}", 1, 10.0 * t, 0.0, 90.0, 10.0, "", "AUTO"])
            err = 100.0 if k < 30 else 8.0
            w.writerow([f"{t:.3f}", 2, 10.0 * t - 173.2, -100.0 if k < 30 else -8.0, 90.0, 10.0, err, "FOLLOW"])
        f.write("100.5,2,12")  # a line cut short by SIGTERM
    (out / "sim-events.jsonl").write_text(json.dumps({"kind": "collision", "sysid": 2, "with": "obstacle 1",
                                                      "t_s": 55.5}) + "\n")
    if with_summary:
        (out / "sim-summary.json").write_text(json.dumps({"sim_time_s": 100.0, "min_obstacle_clearance_m": 12.5,
                                                          "min_vessel_separation_m": 140.0}))
    (out / "gcs-events.jsonl").write_text("\n".join(json.dumps(e) for e in [
        _ev(2, 50.0, "AVOID enter"), _ev(2, 60.0, "VOBST x=480 y=160"), _ev(2, 70.0, "AVOID leave"),
        _ev(1, 3.0, "Armed")]) + "\n")


def test_metrics_from_the_simulators_files(write_scenario, tmp_path):
    scenario = load_scenario(write_scenario(SCENARIO))
    out = tmp_path / "run"
    _write_run(out)
    tracks = read_trajectory(out / "trajectory.csv")
    assert sorted(tracks) == [1, 2] and len(tracks[2].t_s) == 101 and math.isnan(tracks[1].slot_error_m[0])
    m = build_metrics(scenario=scenario, out_dir=out, completed=True, wall_time_s=4.0)
    assert m == {
        "scenario": "report-check", "completed": True, "sim_time_s": 100.0, "wall_time_s": 4.0,
        "realtime_factor": 25.0,
        "collisions": [{"sysid": 2, "with": "obstacle 1", "t_s": 55.5}],
        "min_obstacle_clearance_m": 12.5, "min_vessel_separation_m": 140.0,
        "formation_converged_s": 30.0, "formation_error_final_m": {"2": 8.0},
        "avoidance": [{"sysid": 2, "start_s": 50.0, "end_s": 70.0, "cause": "obstacle"}],  # its edge 154 m, the leader 166 m
        "avoidance_fleet_mate": 0, "formation_rms_error_m": 8.0,
        "min_land_clearance_m": None,  # no land
        "formation_in_tolerance_fraction": 1.0, "formation_in_tolerance_by_sysid": {"2": 1.0},  # from 30 s, the episode aside
        "formation_changes": [],
        "virtual_obstacles": [{"sysid": 2, "t_s": 60.0, "xy_m": [480.0, 160.0]}],
        "leader_path": {"planner": "direct", "length_m": 1000.0, "min_clearance_m": None,
                        "plan_time_s": m["leader_path"]["plan_time_s"]},
        "radio": None,  # the simulator wrote no radio
    }
    json.dumps(m, allow_nan=False)  # valid JSON: no infinities


def test_radio_metrics_give_each_follower_its_worst_age_over_whom_it_listens_to(write_scenario):
    from autopilot.ground.radio_metrics import radio_metrics

    scenario = load_scenario(write_scenario(SCENARIO.replace(
        'planner = "direct"', 'planner = "direct"\n    [[vessels]]\n    sysid = 3\n    xy_m = [-100.0, 100.0]')
        .replace("tolerance_m = 20.0", "tolerance_m = 20.0\n    listens_to = { 2 = [1], 3 = [1, 2] }")))
    matrix = {"1": {"2": 0.4, "3": 0.6}, "2": {"1": 1.5, "3": 9.0}, "3": {"1": 2.0, "2": 3.5}}
    summary = {"ideal": False, "settings": {"loss": 0.1}, "transmissions": {"1": 5, "2": 4, "3": 4},
               "deliveries": {"1": 8, "2": 9, "3": 8},
               "losses": {k: {"range": 0, "random": 1, "burst": 0, "queue": 0} for k in "123"},
               "worst_peer_age_s": matrix}
    m = radio_metrics(summary, scenario=scenario)
    assert m["worst_peer_age_s"] == {"2": 1.5, "3": 3.5}  # 2 hears 1 (not 3); 3 hears 1 and 2
    assert m["worst_peer_age_matrix_s"] == matrix and m["transmissions"] == summary["transmissions"]
    never = radio_metrics({**summary, "worst_peer_age_s": {**matrix, "3": {"1": 2.0, "2": None}}}, scenario=scenario)
    assert never["worst_peer_age_s"]["3"] is None  # never heard 2
    assert radio_metrics(None, scenario=scenario) is None


def test_clearances_from_the_trajectory_without_a_summary(write_scenario, tmp_path):
    scenario = load_scenario(write_scenario(SCENARIO))
    out = tmp_path / "run"
    _write_run(out, with_summary=False)
    m = build_metrics(scenario=scenario, out_dir=out, completed=False, wall_time_s=2.0)
    assert m["sim_time_s"] == 100.0
    # the leader passes (500, 0): 100 m from the obstacle's centre, 50 m from its edge
    assert m["min_obstacle_clearance_m"] == pytest.approx(50.0)
    assert m["min_vessel_separation_m"] == pytest.approx(math.hypot(173.2, 8.0))


def test_write_report_draws_both_pictures(write_scenario, tmp_path):
    scenario = load_scenario(write_scenario(SCENARIO))
    out = tmp_path / "run"
    _write_run(out)
    metrics = write_report(scenario=scenario, out_dir=out, completed=True, wall_time_s=4.0)
    assert json.loads((out / "metrics.json").read_text()) == metrics
    for name in ("trajectory.png", "formation-error.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / name).stat().st_size > 10_000
