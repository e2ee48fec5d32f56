"""The improved APF of paper sec. IV (autopilot.formation.apf, avoidance, obstacles): eq. 25, 27,
30 against their analytic values, the local minimum of figure 8 with and without the virtual
obstacle, the avoidance state machine of figure 10, the sensor sectors, peers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.formation.apf import (
    ApfParams,
    PeerRepulsionParams,
    apf_forces,
    attraction_force,
    force_to_velocity_mps,
    is_local_minimum,
    peer_repulsion,
    place_virtual_obstacle,
    repulsion_force,
    resultant_force,
    virtual_repulsion_force,
)
from autopilot.formation.avoidance import AvoidanceState, step_avoidance
from autopilot.formation.events import AvoidanceEntered, AvoidanceLeft, VirtualObstacleAdded
from autopilot.formation.obstacles import chart_points_within, nearest_per_cluster, sectors_to_points
from autopilot.navigation.chart import Chart
from autopilot.geo import GeoOrigin

PAPER = ApfParams(collision_margin_m=0.0)  # eq. 27 verbatim: no margin


def eq27_magnitude(beta: float, rho: float, rho0: float) -> float:
    return beta * (1.0 / rho - 1.0 / rho0) / rho**2 if rho <= rho0 else 0.0


# ------------------------------------------------------------------------------------------------
# eq. 25, 27, 28, 30, 31
# ------------------------------------------------------------------------------------------------
def test_attraction_is_eq_25():
    f = attraction_force((100.0, -50.0), (400.0, 350.0), ApfParams(attraction_gain_per_s=0.02))
    np.testing.assert_allclose(f, (0.02 * 300.0, 0.02 * 400.0))


@pytest.mark.parametrize("rho_m", [5.0, 20.0, 50.0, 100.0, 150.0, 199.0, 200.0])
def test_repulsion_inside_the_influence_distance_is_eq_27(rho_m):
    # obstacle to the north-east of the ship: d rho / dX points from the obstacle to the ship
    bearing = math.radians(30.0)
    obstacle = np.array([1000.0, -500.0])
    ship = obstacle - rho_m * np.array([math.sin(bearing), math.cos(bearing)])
    f = repulsion_force(ship, obstacle, PAPER)
    expected = eq27_magnitude(PAPER.repulsion_gain_m4_per_s, rho_m, 200.0)
    np.testing.assert_allclose(f, -expected * np.array([math.sin(bearing), math.cos(bearing)]), rtol=1e-12)


@pytest.mark.parametrize("rho_m", [200.0 + 1e-6, 201.0, 250.0, 1e5])
@pytest.mark.parametrize("params", [PAPER, ApfParams()])
def test_repulsion_is_zero_outside_the_influence_distance(rho_m, params):
    np.testing.assert_array_equal(repulsion_force((0.0, 0.0), (0.0, rho_m), params), (0.0, 0.0))
    np.testing.assert_array_equal(repulsion_force((0.0, 0.0), (0.0, rho_m + 50.0), params, radius_m=50.0), (0.0, 0.0))


def test_repulsion_grows_monotonically_toward_the_obstacle():
    for params in (PAPER, ApfParams()):
        clearances = np.linspace(199.9, 12.0, 400)
        mags = [np.hypot(*repulsion_force((0.0, -c), (0.0, 0.0), params)) for c in clearances]
        assert mags[0] > 0.0
        assert np.all(np.diff(mags) > 0.0)


def test_rho_is_measured_from_the_edge():
    with_radius = repulsion_force((0.0, 0.0), (0.0, 150.0), PAPER, radius_m=50.0)
    point = repulsion_force((0.0, 0.0), (0.0, 100.0), PAPER)
    np.testing.assert_allclose(with_radius, point)


def test_the_margin_moves_the_pole_and_keeps_the_influence_edge():
    params = ApfParams(collision_margin_m=10.0)
    beta = params.repulsion_gain_m4_per_s
    for clearance in (30.0, 100.0, 190.0):
        f = repulsion_force((0.0, 0.0), (clearance, 0.0), params)
        np.testing.assert_allclose(f, (-eq27_magnitude(beta, clearance - 10.0, 190.0), 0.0))
    # continuous at the influence edge: it fades to zero there
    assert np.hypot(*repulsion_force((0.0, 0.0), (199.999, 0.0), params)) < 1e-5
    # inside the margin it is clamped at rho_min, still pushing away
    f = repulsion_force((0.0, 0.0), (5.0, 0.0), params)
    np.testing.assert_allclose(f, (-eq27_magnitude(beta, params.min_rho_m, 190.0), 0.0))


def test_virtual_repulsion_is_eq_30():
    params = ApfParams()
    f = virtual_repulsion_force((0.0, 0.0), (-40.0, 0.0), params)
    np.testing.assert_allclose(f, (eq27_magnitude(params.virtual_gain_m4_per_s, 40.0, 120.0), 0.0))
    np.testing.assert_array_equal(virtual_repulsion_force((0.0, 0.0), (-121.0, 0.0), params), (0.0, 0.0))


def test_resultant_is_the_sum_of_eq_31():
    params = ApfParams()
    pos, goal = np.array([10.0, 20.0]), np.array([500.0, 900.0])
    obstacles, radii = [(60.0, 120.0), (-80.0, 40.0), (900.0, 900.0)], [30.0, 0.0, 10.0]
    vo = [(-20.0, 30.0)]
    total = resultant_force(pos, goal, obstacles, params, radii_m=radii, virtual_obstacles_xy_m=vo)
    parts = (attraction_force(pos, goal, params)
             + sum(repulsion_force(pos, o, params, radius_m=r) for o, r in zip(obstacles, radii))
             + virtual_repulsion_force(pos, vo[0], params))
    np.testing.assert_allclose(total, parts)
    # eq. 28: no virtual obstacles
    np.testing.assert_allclose(
        resultant_force(pos, goal, obstacles, params, radii_m=radii),
        attraction_force(pos, goal, params) + sum(repulsion_force(pos, o, params, radius_m=r)
                                                  for o, r in zip(obstacles, radii)))
    # the goal's velocity is fed forward into the attraction
    ff = apf_forces(pos, goal, [], params, goal_velocity_xy_mps=(3.0, -1.0))
    np.testing.assert_allclose(ff.attraction, attraction_force(pos, goal, params) + (3.0, -1.0))


# ------------------------------------------------------------------------------------------------
# the local minimum and where the virtual obstacle goes
# ------------------------------------------------------------------------------------------------
def test_local_minimum_detected_when_forces_balance_in_line():
    params = ApfParams()
    goal, obstacle = (0.0, 1000.0), (0.0, 400.0)
    on_line = apf_forces((0.0, 282.0), goal, [obstacle], params, radii_m=[50.0])
    assert is_local_minimum(on_line, params)
    off_line = apf_forces((60.0, 282.0), goal, [obstacle], params, radii_m=[50.0])
    assert not is_local_minimum(off_line, params)
    far = apf_forces((0.0, 0.0), goal, [obstacle], params, radii_m=[50.0])  # no repulsion yet
    assert not is_local_minimum(far, params)


def test_virtual_obstacle_goes_abeam_to_port_when_collinear():
    params = ApfParams()
    xy, side = place_virtual_obstacle(pos_xy_m=(100.0, 200.0), goal_xy_m=(100.0, 1000.0),
                                      obstacles_xy_m=[(100.0, 320.0)], params=params)
    assert side == "port"
    np.testing.assert_allclose(xy, (100.0 - params.virtual_offset_m, 200.0))  # heading north: port is west


def test_virtual_obstacle_goes_to_the_side_of_the_obstacles():
    params = ApfParams()
    # heading east; the nearer obstacle lies a little to starboard (south): escape to port
    xy, side = place_virtual_obstacle(pos_xy_m=(0.0, 0.0), goal_xy_m=(1000.0, 0.0),
                                      obstacles_xy_m=[(100.0, -8.0), (180.0, 30.0)], params=params)
    assert side == "starboard"
    np.testing.assert_allclose(xy, (0.0, -params.virtual_offset_m))
    # a moving goal: the course is the attraction's (to the lead point), not toward the goal
    xy, side = place_virtual_obstacle(pos_xy_m=(0.0, 0.0), goal_xy_m=(0.0, -5.0), goal_velocity_xy_mps=(0.0, 8.0),
                                      obstacles_xy_m=[(0.0, 100.0)], params=params)
    np.testing.assert_allclose(xy, (-params.virtual_offset_m, 0.0))


# ------------------------------------------------------------------------------------------------
# figure 8: ship, obstacle and goal in line
# ------------------------------------------------------------------------------------------------
FIG8_OBSTACLE = (0.0, 400.0)
FIG8_RADIUS_M = 50.0
FIG8_GOAL = (0.0, 1000.0)
CRUISE_MPS = 7.72  # 15 kn


def sail_point_mass(params: ApfParams, *, obstacles, radii, goal=FIG8_GOAL, start=(0.0, 0.0),
                    duration_s: float = 900.0, step_s: float = 0.5, stop_at_goal: bool = False):
    """x' = v_cmd: outside avoidance straight for the goal at cruise speed (slowing on arrival),
    in avoidance the APF command. Returns the track, the events and the least clearance."""
    state, x, v = AvoidanceState(), np.array(start, float), np.zeros(2)
    obstacles, radii = np.asarray(obstacles, float).reshape(-1, 2), np.asarray(radii, float)
    track, events, min_clearance = [x.copy()], [], math.inf
    for k in range(int(duration_s / step_s)):
        state, cmd, evs = step_avoidance(state, t_s=k * step_s, pos_xy_m=x, vel_xy_mps=v, goal_xy_m=goal,
                                         obstacles_xy_m=obstacles, obstacle_radii_m=radii, params=params)
        events.extend(evs)
        if cmd is None:
            to_goal = np.asarray(goal) - x
            dist = float(np.hypot(*to_goal))
            v = to_goal / dist * min(CRUISE_MPS, dist / step_s) if dist > 1e-9 else np.zeros(2)
        else:
            v = cmd.velocity_xy_mps
        x = x + step_s * v
        track.append(x.copy())
        min_clearance = min(min_clearance, float((np.hypot(*(x - obstacles).T) - radii).min()))
        if stop_at_goal and not state.active and math.dist(x, goal) < 1.0:
            break
    return np.array(track), events, min_clearance


def test_figure_8_plain_apf_stalls_in_front_of_the_obstacle():
    plain = ApfParams(max_virtual_obstacles=0)
    track, events, min_clearance = sail_point_mass(plain, obstacles=[FIG8_OBSTACLE], radii=[FIG8_RADIUS_M])
    final = track[-1]
    assert [type(e) for e in events] == [AvoidanceEntered]  # it never gets out
    assert math.dist(final, FIG8_GOAL) > 650.0  # after 15 minutes it is still 700 m short
    assert track[:, 1].max() < FIG8_OBSTACLE[1] - FIG8_RADIUS_M - 50.0  # never passes
    assert np.all(track[:, 0] == 0.0)  # nothing pushes it off the line
    late = track[len(track) // 2:, 1]
    assert late.max() - late.min() < 5.0  # stagnation or oscillation in place
    assert min_clearance > plain.collision_margin_m


def test_figure_8_virtual_obstacle_lets_the_ship_escape_to_the_goal():
    params = ApfParams()
    track, events, min_clearance = sail_point_mass(params, obstacles=[FIG8_OBSTACLE], radii=[FIG8_RADIUS_M])
    assert [type(e) for e in events] == [AvoidanceEntered, VirtualObstacleAdded, AvoidanceLeft]
    entered, added, left = events
    assert entered.t_s < added.t_s < left.t_s
    assert added.side == "port" and added.reason == "balance"
    assert added.xy_m[0] == pytest.approx(-params.virtual_offset_m)  # abeam, perpendicular to the course
    assert left.virtual_obstacles == 1
    assert math.dist(track[-1], FIG8_GOAL) < 1.0
    assert track[:, 0].max() > FIG8_RADIUS_M  # it went round, to starboard
    assert min_clearance > params.collision_margin_m


def test_events_fit_statustext():
    params = ApfParams()
    _, events, _ = sail_point_mass(params, obstacles=[FIG8_OBSTACLE], radii=[FIG8_RADIUS_M])
    for e in events:
        assert 0 < len(e.text) <= 50, e.text


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(min_value=-150.0, max_value=150.0), st.floats(min_value=350.0, max_value=900.0),
                  st.floats(min_value=10.0, max_value=80.0)),
        min_size=1, max_size=3,
    )
)
def test_the_ship_never_enters_a_collision_radius(obstacles):
    params = ApfParams()
    xy = [(x, y) for x, y, _ in obstacles]
    radii = [r for _, _, r in obstacles]
    _, _, min_clearance = sail_point_mass(params, obstacles=xy, radii=radii, goal=(0.0, 1400.0),
                                          duration_s=600.0, step_s=0.5, stop_at_goal=True)
    assert min_clearance > 0.0


# ------------------------------------------------------------------------------------------------
# the state machine
# ------------------------------------------------------------------------------------------------
def test_enter_in_range_and_leave_after_the_hold():
    params = ApfParams(exit_hold_s=3.0)
    kw = dict(vel_xy_mps=(0.0, 5.0), goal_xy_m=(0.0, 2000.0), params=params)
    state, cmd, events = step_avoidance(AvoidanceState(), t_s=0.0, pos_xy_m=(0.0, 0.0),
                                        obstacles_xy_m=[(0.0, 250.0)], **kw)
    assert (state.active, cmd, events) == (False, None, ())
    state, cmd, events = step_avoidance(state, t_s=1.0, pos_xy_m=(0.0, 0.0), obstacles_xy_m=[(0.0, 199.0)], **kw)
    assert state.active and cmd is not None
    assert events == (AvoidanceEntered(t_s=1.0, clearance_m=199.0),)
    # out of range: still avoiding for the hold, the command the attraction's
    state, cmd, events = step_avoidance(state, t_s=2.0, pos_xy_m=(0.0, 0.0), obstacles_xy_m=[], **kw)
    assert state.active and events == ()
    np.testing.assert_allclose(cmd.forces.repulsion, (0.0, 0.0))
    state, cmd, events = step_avoidance(state, t_s=3.9, pos_xy_m=(0.0, 0.0), obstacles_xy_m=[], **kw)
    assert state.active  # last in range at 1.0 s: the 3 s hold runs to 4.0 s
    state, cmd, events = step_avoidance(state, t_s=4.0, pos_xy_m=(0.0, 0.0), obstacles_xy_m=[], **kw)
    assert state == AvoidanceState() and cmd is None
    assert events == (AvoidanceLeft(t_s=4.0, duration_s=3.0, virtual_obstacles=0),)


def test_in_avoidance_the_command_follows_the_resultant_and_keeps_steerage():
    params = ApfParams()
    state = AvoidanceState()
    state, cmd, _ = step_avoidance(state, t_s=0.0, pos_xy_m=(0.0, 0.0), vel_xy_mps=(0.0, 0.0),
                                   goal_xy_m=(0.0, 10.0), obstacles_xy_m=[(150.0, 0.0)], params=params)
    total = cmd.forces.total
    v = cmd.velocity_xy_mps
    assert np.hypot(*total) < params.min_speed_mps  # a weak force ...
    assert np.hypot(*v) == pytest.approx(params.min_speed_mps)  # ... still moves the ship
    np.testing.assert_allclose(v / np.hypot(*v), total / np.hypot(*total))


def test_force_to_velocity():
    kw = dict(max_speed_mps=10.0, min_speed_mps=2.0, fallback_unit_xy=(0.0, 1.0))
    np.testing.assert_allclose(force_to_velocity_mps((30.0, 40.0), **kw), (6.0, 8.0))  # capped
    np.testing.assert_allclose(force_to_velocity_mps((0.3, 0.4), **kw), (1.2, 1.6))  # floored
    np.testing.assert_allclose(force_to_velocity_mps((3.0, 4.0), **kw), (3.0, 4.0))
    np.testing.assert_allclose(force_to_velocity_mps((0.0, 0.0), **kw), (0.0, 2.0))  # fallback
    # told to turn round, it slows to the minimum first; at 60 deg off, half the speed
    np.testing.assert_allclose(force_to_velocity_mps((0.0, -8.0), course_unit_xy=(0.0, 1.0), **kw), (0.0, -2.0))
    v = force_to_velocity_mps((8.0 * math.sin(math.radians(60)), 8.0 * 0.5), course_unit_xy=(0.0, 1.0), **kw)
    assert np.hypot(*v) == pytest.approx(4.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"influence_m": 0.0}, "influence_m"),
        ({"collision_margin_m": 200.0}, "collision_margin_m"),
        ({"virtual_offset_m": 150.0}, "virtual_offset_m"),
        ({"min_speed_mps": 20.0}, "min_speed_mps"),
        ({"stall_force_ratio": 1.5}, "stall_force_ratio"),
        ({"max_virtual_obstacles": -1}, "max_virtual_obstacles"),
        ({"repulsion_gain_m4_per_s": math.inf}, "repulsion_gain_m4_per_s"),
        ({"collision_margin_m": -1.0}, "collision_margin_m"),
    ],
)
def test_apf_params_are_validated(kwargs, words):
    with pytest.raises(ValueError, match=words):
        ApfParams(**kwargs)


def test_params_are_frozen():
    with pytest.raises(AttributeError):
        ApfParams().influence_m = 1.0  # type: ignore[misc]
    assert replace(ApfParams(), influence_m=300.0).influence_m == 300.0


# ------------------------------------------------------------------------------------------------
# sensor sectors and the chart
# ------------------------------------------------------------------------------------------------
def _sectors(**found: float) -> np.ndarray:
    d = np.full(72, 201.0)  # max_range + 1: nothing there
    for i, dist in found.items():
        d[int(i[1:])] = dist
    return d


def test_sectors_north_aligned():
    d = _sectors(s9=100.0)  # 9 * 5 = 45 deg
    d[20], d[21], d[22] = np.nan, np.inf, 200.0  # unknown, unknown, at max range: nothing
    pts = sectors_to_points(d, increment_deg=5.0, angle_offset_deg=0.0, max_range_m=200.0, own_xy_m=(10.0, 20.0))
    np.testing.assert_allclose(pts, [(10.0 + 100.0 / math.sqrt(2.0), 20.0 + 100.0 / math.sqrt(2.0))])


def test_sectors_with_offset_and_body_frame():
    d = _sectors(s0=50.0, s18=80.0)
    # body frame, sector 0 at the bow; heading east: the bow return is east, sector 18 (90 deg) south
    pts = sectors_to_points(d, increment_deg=5.0, angle_offset_deg=0.0, max_range_m=200.0, own_xy_m=(0.0, 0.0),
                            frame_north_aligned=False, heading_rad=math.radians(90.0))
    np.testing.assert_allclose(pts, [(50.0, 0.0), (0.0, -80.0)], atol=1e-9)
    # north aligned with sector 0 centred at -180 deg (south): sector 18 is at -90 (west)
    pts = sectors_to_points(d, increment_deg=5.0, angle_offset_deg=-180.0, max_range_m=200.0, own_xy_m=(0.0, 0.0))
    np.testing.assert_allclose(pts, [(0.0, -50.0), (-80.0, 0.0)], atol=1e-9)
    # the body-frame heading is ignored in the north-aligned frame
    same = sectors_to_points(d, increment_deg=5.0, angle_offset_deg=-180.0, max_range_m=200.0, own_xy_m=(0.0, 0.0),
                             heading_rad=1.0)
    np.testing.assert_allclose(same, pts)


def test_sectors_of_a_round_obstacle_reduce_to_its_nearest_point():
    own = np.array([0.0, 0.0])
    centre, radius = np.array([0.0, 150.0]), 50.0
    d = np.full(72, 201.0)
    for i in range(72):
        b = math.radians(5.0 * i)
        u = np.array([math.sin(b), math.cos(b)])
        # ray-circle intersection
        proj = u @ centre
        disc = proj**2 - (centre @ centre - radius**2)
        if proj > 0 and disc >= 0:
            d[i] = proj - math.sqrt(disc)
    d[36] = 120.0  # and a separate object astern
    pts = sectors_to_points(d, increment_deg=5.0, angle_offset_deg=0.0, max_range_m=200.0, own_xy_m=own)
    assert len(pts) >= 6  # the circle is seen in several sectors
    keep = nearest_per_cluster(pts, own_xy_m=own, link_m=30.0)
    np.testing.assert_allclose(pts[keep], [(0.0, 100.0), (0.0, -120.0)], atol=1e-9)
    assert len(nearest_per_cluster(np.zeros((0, 2)), own_xy_m=own, link_m=30.0)) == 0


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=2, max_value=60), st.integers(min_value=0, max_value=2**31 - 1))
def test_small_sets_cluster_as_the_kd_tree_does(n, seed):
    import autopilot.formation.obstacles as obstacles

    pts = np.random.default_rng(seed).uniform(0.0, 300.0, (n, 2))
    small = obstacles.cluster_labels(pts, link_m=30.0) if n <= obstacles._SMALL_CLUSTER_N else None
    saved, obstacles._SMALL_CLUSTER_N = obstacles._SMALL_CLUSTER_N, 0
    try:
        tree = obstacles.cluster_labels(pts, link_m=30.0)
    finally:
        obstacles._SMALL_CLUSTER_N = saved
    if small is not None:  # the same partition, whatever the numbering
        np.testing.assert_array_equal(small[:, None] == small[None, :], tree[:, None] == tree[None, :])


def test_chart_points_within():
    land = np.zeros((40, 40), dtype=bool)
    land[20:24, 10:14] = True  # an island: x 500..700, y 1000..1200 with 50 m cells
    chart = Chart(land=land, cell_m=50.0, origin_xy_m=(0.0, 0.0), geo=GeoOrigin(lat_deg=30.0, lon_deg=122.0))
    pts, radii = chart_points_within(chart, (610.0, 800.0), 200.0)
    np.testing.assert_allclose(pts, [(625.0, 1025.0)])  # the nearest cell of the island
    np.testing.assert_allclose(radii, [50.0 * math.sqrt(0.5)])
    # clearance from the true edge (200 m) is never overestimated
    assert math.dist((610.0, 800.0), pts[0]) - radii[0] <= 200.0
    pts, radii = chart_points_within(chart, (1500.0, 200.0), 200.0)
    assert pts.shape == (0, 2) and radii.shape == (0,)


# ------------------------------------------------------------------------------------------------
# peers
# ------------------------------------------------------------------------------------------------
def test_peer_repulsion_is_eq_27_within_the_influence_distance():
    params = PeerRepulsionParams(gain_m4_per_s=1e6, influence_m=100.0, safety_distance_m=0.0)
    f = peer_repulsion((0.0, 0.0), [(0.0, 60.0)], params=params)
    np.testing.assert_allclose(f, (0.0, -eq27_magnitude(1e6, 60.0, 100.0)))
    np.testing.assert_array_equal(peer_repulsion((0.0, 0.0), [(0.0, 101.0)], params=params), (0.0, 0.0))
    np.testing.assert_array_equal(peer_repulsion((0.0, 0.0), [], params=params), (0.0, 0.0))
    both = peer_repulsion((0.0, 0.0), [(0.0, 60.0), (60.0, 0.0)], params=params)
    np.testing.assert_allclose(both, -eq27_magnitude(1e6, 60.0, 100.0) * np.array([1.0, 1.0]))


def test_two_vessels_meeting_head_on_keep_apart():
    params = PeerRepulsionParams()
    a, b = np.array([0.0, 0.0]), np.array([1.0, 1000.0])  # nearly head-on
    goal_a, goal_b = np.array([1.0, 1000.0]), np.array([0.0, 0.0])
    least = math.inf
    for _ in range(600):
        va = CRUISE_MPS * (goal_a - a) / np.hypot(*(goal_a - a)) + peer_repulsion(a, [b], params=params)
        vb = CRUISE_MPS * (goal_b - b) / np.hypot(*(goal_b - b)) + peer_repulsion(b, [a], params=params)
        va, vb = (v * min(1.0, 12.86 / np.hypot(*v)) for v in (va, vb))
        a, b = a + 0.5 * va, b + 0.5 * vb
        least = min(least, math.dist(a, b))
    assert least > params.safety_distance_m  # the pole holds them off


def test_peer_repulsion_pole_is_at_the_safety_distance():
    params = PeerRepulsionParams(gain_m4_per_s=1e6, influence_m=150.0, safety_distance_m=60.0)
    f = peer_repulsion((0.0, 0.0), [(0.0, 100.0)], params=params)
    np.testing.assert_allclose(f, (0.0, -eq27_magnitude(1e6, 40.0, 90.0)))  # rho, rho0 from the safety distance
    np.testing.assert_array_equal(peer_repulsion((0.0, 0.0), [(0.0, 151.0)], params=params), (0.0, 0.0))
    near = [float(np.hypot(*peer_repulsion((0.0, 0.0), [(0.0, d)], params=params))) for d in (120.0, 90.0, 70.0, 62.0)]
    assert near == sorted(near) and near[-1] > 1000.0  # without bound toward the pole


def test_peer_repulsion_params_are_validated():
    with pytest.raises(ValueError, match="influence_m"):
        PeerRepulsionParams(influence_m=0.0)
    with pytest.raises(ValueError, match="safety_distance_m"):
        PeerRepulsionParams(influence_m=100.0, safety_distance_m=100.0)


def test_no_progress_adds_a_virtual_obstacle_and_later_ones_keep_its_side():
    # a ship that does not move (say, held by a current) with an obstacle ahead and to port
    params = ApfParams()
    kw = dict(pos_xy_m=(30.0, 0.0), vel_xy_mps=(0.0, 0.0), goal_xy_m=(30.0, 1000.0),
              obstacles_xy_m=[(0.0, 150.0)], params=params)
    state, events_seen = AvoidanceState(), []
    for k in range(int(100 / 0.5)):
        state, cmd, events = step_avoidance(state, t_s=k * 0.5, **kw)
        events_seen.extend(events)
    added = [e for e in events_seen if isinstance(e, VirtualObstacleAdded)]
    assert [e.t_s for e in added] == [30.0, 60.0, 90.0]  # one per stall window
    assert {e.reason for e in added} == {"no progress"}
    assert {e.side for e in added} == {"port"}  # the obstacle's side: the push is to starboard
    assert state.virtual_obstacles_xy_m == tuple(e.xy_m for e in added)


def test_place_virtual_obstacle_side_override():
    xy, side = place_virtual_obstacle(pos_xy_m=(0.0, 0.0), goal_xy_m=(0.0, 1000.0), obstacles_xy_m=[(-20.0, 100.0)],
                                      params=ApfParams(), side="starboard")
    assert side == "starboard"
    np.testing.assert_allclose(xy, (40.0, 0.0))
    with pytest.raises(ValueError, match="side"):
        place_virtual_obstacle(pos_xy_m=(0.0, 0.0), goal_xy_m=(0.0, 1.0), obstacles_xy_m=[], params=ApfParams(),
                               side="aft")


# ------------------------------------------------------------------------------------------------
# the narrow-gap trap: two obstacles too close to pass between are taken as one
# ------------------------------------------------------------------------------------------------
#: benchmarks/narrow_gap.py's case 148 of seed 13: edges 57 m apart across the ship's way
GAP_OBSTACLES = [(-55.4, 511.2), (108.3, 554.4)]
GAP_RADII = [43.8, 67.4]


def test_enclosing_disc():
    from autopilot.formation.apf import enclosing_disc

    centre, radius = enclosing_disc(np.array([0.0, 0.0]), 10.0, np.array([100.0, 0.0]), 30.0)
    assert radius == pytest.approx(70.0)  # (100 + 10 + 30) / 2
    np.testing.assert_allclose(centre, (60.0, 0.0))  # its edges at -10 and 130 m
    centre, radius = enclosing_disc(np.array([0.0, 0.0]), 50.0, np.array([10.0, 0.0]), 5.0)
    assert radius == 50.0 and tuple(centre) == (0.0, 0.0)  # the larger holds the other


def test_obstacles_with_a_narrow_gap_are_merged_unless_the_ship_is_in_it():
    from autopilot.formation.apf import merged_obstacles

    pair, radii = [(0.0, 500.0), (150.0, 500.0)], [30.0, 30.0]  # edges 90 m apart
    xy, r = merged_obstacles((75.0, 0.0), pair, radii, gap_m=120.0)
    np.testing.assert_allclose(xy, [(75.0, 500.0)])
    np.testing.assert_allclose(r, [105.0])
    xy, r = merged_obstacles((75.0, 0.0), pair, radii, gap_m=90.0)  # not narrower than the limit
    assert len(xy) == 2
    xy, r = merged_obstacles((75.0, 480.0), pair, radii, gap_m=120.0)  # in the gap: through it
    assert len(xy) == 2
    xy, r = merged_obstacles((75.0, 0.0), pair, radii, gap_m=0.0)
    np.testing.assert_array_equal(xy, pair)
    # a chain of three: one disc, and an obstacle far off kept apart
    xy, r = merged_obstacles((0.0, 0.0), [(0.0, 500.0), (100.0, 500.0), (200.0, 500.0), (900.0, 0.0)],
                             [20.0, 20.0, 20.0, 10.0], gap_m=120.0)
    assert len(xy) == 2
    np.testing.assert_allclose(sorted(r), [10.0, 120.0])


def test_the_narrow_gap_trap_without_merging_and_the_way_round_with_it():
    trapped, _, _ = sail_point_mass(ApfParams(merge_gap_m=0.0), obstacles=GAP_OBSTACLES, radii=GAP_RADII,
                                    goal=(0.0, 1400.0), duration_s=600.0, stop_at_goal=True)
    assert math.dist(trapped[-1], (0.0, 1400.0)) > 800.0  # stopped in front of the gap
    track, events, min_clearance = sail_point_mass(ApfParams(), obstacles=GAP_OBSTACLES, radii=GAP_RADII,
                                                   goal=(0.0, 1400.0), duration_s=600.0, stop_at_goal=True)
    assert math.dist(track[-1], (0.0, 1400.0)) < 1.0
    assert isinstance(events[-1], AvoidanceLeft)
    assert min_clearance > ApfParams().collision_margin_m
    # round the pair, not through the gap: wherever it crosses the line of the centres, it is
    # outside both
    a, b = np.array(GAP_OBSTACLES)

    def side(p):
        return (b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0]

    crossings = 0
    for p, q in zip(track[:-1], track[1:]):
        if side(p) * side(q) < 0.0:
            crossings += 1
            u = float(np.dot(p - a, b - a) / np.dot(b - a, b - a))
            assert u < -GAP_RADII[0] / np.hypot(*(b - a)) or u > 1.0 + GAP_RADII[1] / np.hypot(*(b - a))
    assert crossings >= 1
