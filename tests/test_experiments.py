"""The paper's experiments (sec. V) flown end to end, as a user flies them: ``fleetpilot run
missions/<scenario>.toml`` (the simulator and five vessel autopilots as real processes over
loopback UDP, in lockstep at ``--speedup max``), then its ``metrics.json`` and
``trajectory.csv`` read back.

One run of each scenario per test session (the session fixture ``flights`` of tests/conftest.py,
which tests/test_inprocess.py shares), reused by every assertion on it. What is asserted is what the geometry implies and does not hang on the exact second: the
physics is deterministic in simulation time, but the peers' messages arrive asynchronously, so
the runs differ by a few seconds (README, "The paper's experiments", gives the spread).

The paper's Follower-k is our sysid k + 1. Each run takes 1-3 minutes of wall time on a quiet
2-core machine.
"""

from __future__ import annotations

import math

import pytest

from autopilot.vessel.params import params_for_vessel

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(1200)]

MIN = 60.0

SCENARIOS = ["paper-formation", "paper-obstacles", "paper-multi-obstacle", "paper-fms-route"]


# ------------------------------------------------------------------------------------------------
# Every experiment: the mission completes, safely, and the formation converges and stays
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_the_mission_completes_with_no_collision_and_safe_distances(flights, name):
    flight = flights(name)
    m = flight.metrics
    assert flight.exit_code == 0, flight.output[-3000:]
    assert "COMPLETED" in flight.output
    assert m["completed"] is True and m["collisions"] == []
    if flight.scenario.obstacles or flight.scenario.chart.land.any():
        assert m["min_obstacle_clearance_m"] > 0.0
    else:  # open water: nothing to keep clear of (the chart's edge is not land)
        assert m["min_obstacle_clearance_m"] is None
    safety_distance_m = params_for_vessel(flight.scenario)["PEER_SAFE_DIST"]
    assert m["min_vessel_separation_m"] > safety_distance_m
    # the leader reached its goal
    goal = flight.scenario.mission.waypoints_xy_m[-1]
    leader = flight.scenario.leader.sysid
    assert math.dist(flight.tracks[leader].xy_m[-1], goal) < 2 * flight.scenario.mission.acceptance_radius_m


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_formation_converges_and_stays(flights, name):
    flight = flights(name)
    m = flight.metrics
    tolerance_m = flight.scenario.formation.tolerance_m
    assert m["formation_converged_s"] is not None, m["formation_error_final_m"]
    assert m["formation_converged_s"] < m["sim_time_s"]
    followers = {str(v.sysid) for v in flight.scenario.followers}
    assert set(m["formation_error_final_m"]) == followers
    assert all(error <= tolerance_m for error in m["formation_error_final_m"].values()), m["formation_error_final_m"]
    # every avoidance episode ended before the mission did: the followers came back
    assert all(e["end_s"] < m["sim_time_s"] for e in m["avoidance"]), m["avoidance"]


# ------------------------------------------------------------------------------------------------
# Open water (sec. V.A.3, Table 1, figures 17-18): formation at about 12 min, nothing to avoid
# ------------------------------------------------------------------------------------------------
def test_open_water_the_v_forms_in_about_twelve_minutes_without_avoiding(flights):
    m = flights("paper-formation").metrics
    assert 8 * MIN <= m["formation_converged_s"] <= 16 * MIN
    assert m["avoidance"] == [] and m["virtual_obstacles"] == []


# ------------------------------------------------------------------------------------------------
# Three obstacles (sec. V.B.1, figures 21-22): with Table 1's starts (Table 2 is lost) followers 3
# and 5 meet obstacle 1 early, then obstacle 3, where 5 needs a virtual obstacle
# ------------------------------------------------------------------------------------------------
def test_obstacles_followers_3_and_5_avoid_obstacle_1_then_obstacle_3(flights):
    flight = flights("paper-obstacles")
    episodes = flight.episodes()
    assert {e["sysid"] for e in episodes} == {3, 5}
    near = [(e["sysid"], flight.nearest_obstacle(e["sysid"], e["start_s"]), e) for e in episodes]
    first = [(sysid, e) for sysid, obstacle, e in near if obstacle == 1]
    third = [(sysid, e) for sysid, obstacle, e in near if obstacle == 3]
    assert not [n for n in near if n[1] == 2], near  # obstacle 2 is passed clear of every sensor
    assert {sysid for sysid, _ in first} == {3, 5} and {sysid for sysid, _ in third} == {3, 5}, near
    # obstacle 1 early (about 3 min), together; obstacle 3 late (about 10 min), 3 before 5
    assert all(1.5 * MIN <= e["start_s"] <= 5 * MIN for _, e in first), first
    assert all(8 * MIN <= e["start_s"] <= 13 * MIN for _, e in third), third
    assert max(e["end_s"] for _, e in first) < min(e["start_s"] for _, e in third)
    entry = {sysid: e["start_s"] for sysid, e in third}
    assert entry[3] <= entry[5] + 10.0, third


def test_obstacles_follower_5_escapes_a_local_minimum_with_a_virtual_obstacle(flights):
    flight = flights("paper-obstacles")
    virtual = flight.metrics["virtual_obstacles"]
    assert virtual and {v["sysid"] for v in virtual} == {5}
    obstacle_3 = flight.scenario.obstacles[2]
    for v in virtual:
        assert 8 * MIN <= v["t_s"] <= 13 * MIN
        # set abeam of the follower while obstacle 3 is in its sensor's range
        assert math.dist(v["xy_m"], obstacle_3.xy_m) < obstacle_3.collision_radius_m + flight.scenario.sensing.range_m
        assert any(e["sysid"] == 5 and e["start_s"] <= v["t_s"] <= e["end_s"] for e in flight.metrics["avoidance"])


def test_obstacles_the_formation_is_whole_again_in_about_fourteen_minutes(flights):
    m = flights("paper-obstacles").metrics
    assert 10 * MIN <= m["formation_converged_s"] <= 18 * MIN
    assert m["formation_converged_s"] > max(e["end_s"] for e in m["avoidance"])


# ------------------------------------------------------------------------------------------------
# Obstacle field (sec. V.B.2, Table 3, figures 27-28): avoidance from about 7.5 min, the
# formation regained at about 17 min; the field lies where the wings pass, so the leader sails on
# ------------------------------------------------------------------------------------------------
def test_multi_obstacle_the_followers_avoid_from_about_seven_and_a_half_minutes(flights):
    flight = flights("paper-multi-obstacle")
    episodes = flight.episodes()
    assert {e["sysid"] for e in episodes} == {2, 3, 4, 5}  # every follower meets the field
    assert 6 * MIN <= episodes[0]["start_s"] <= 9 * MIN
    assert episodes[0]["sysid"] == 2  # the rank-1 follower on the side of the first obstacle
    assert flight.nearest_obstacle(episodes[0]["sysid"], episodes[0]["start_s"]) == 1
    # the leader is never in avoidance, and sails the diagonal: the field is off its track
    assert flight.scenario.leader.sysid not in {e["sysid"] for e in episodes}
    assert all(v["sysid"] != flight.scenario.leader.sysid for v in flight.metrics["virtual_obstacles"])


def test_multi_obstacle_the_formation_is_regained_in_about_seventeen_minutes(flights):
    m = flights("paper-multi-obstacle").metrics
    last_episode_end_s = max(e["end_s"] for e in m["avoidance"])
    assert last_episode_end_s < 16 * MIN
    assert 13 * MIN <= m["formation_converged_s"] <= 22 * MIN


# ------------------------------------------------------------------------------------------------
# The FMS route across the islands (figure 19): the formation follows the leader's route
# ------------------------------------------------------------------------------------------------
def test_fms_route_the_formation_follows_the_route_clear_of_land(flights):
    flight = flights("paper-fms-route")
    m = flight.metrics
    assert m["leader_path"]["planner"] == "fms" and m["leader_path"]["min_clearance_m"] > 300.0
    assert m["virtual_obstacles"] == []
    chart = flight.scenario.chart
    assert chart.land.any()
    # every vessel stays clear of land all the way (the simulator also reports land as a collision)
    for sysid, track in flight.tracks.items():
        assert chart.clearance_m(track.xy_m).min() > 0.0, sysid
