"""The formation laws of paper sec. III: the graph matrices of eq. 19-21, the consensus law of
eq. 22-23 and its convergence from the Table 1 positions, the slots' rotation, the fallbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from autopilot.formation.consensus import (
    FormationGains,
    choose_formation_source,
    consensus_velocity_mps,
    graph_matrices,
    propagate_along_route,
    saturate_velocity_mps,
    simulate_consensus,
    slot_tracking_velocity_mps,
    velocity_to_setpoints,
)
from autopilot.formation.events import FormationChoice, FormationSource
from autopilot.formation.slots import slot_offset_xy_m, slot_velocity_xy_mps, v_slots_fwd_stbd_m
from autopilot.units import KNOT_MPS

# the paper's Table 1 (km -> m) and graph (eq. 19)
TABLE1_FOLLOWERS_XY_M = {2: (-200.0, -800.0), 3: (-1200.0, -900.0), 4: (-600.0, 500.0), 5: (-1400.0, 1200.0)}
PAPER_LISTENS_TO = {2: [1], 3: [1, 2], 4: [2], 5: [3, 4]}
COURSE_45_RAD = math.radians(45.0)
LEADER_V_MPS = 15.0 * KNOT_MPS * np.array([math.sin(COURSE_45_RAD), math.cos(COURSE_45_RAD)])
V_SLOTS = v_slots_fwd_stbd_m(TABLE1_FOLLOWERS_XY_M, wing_angle_deg=60.0, spacing_m=200.0)


# ------------------------------------------------------------------------------------------------
# eq. 19-21
# ------------------------------------------------------------------------------------------------
def test_graph_matrices_are_the_papers_eq_19_to_21():
    a, d, lap = graph_matrices(PAPER_LISTENS_TO, [1, 2, 3, 4, 5])
    eq19 = np.array([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 1, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, 1, 0]])
    eq20 = np.diag([0, 1, 2, 1, 2])
    eq21 = np.array([[0, 0, 0, 0, 0], [-1, 1, 0, 0, 0], [-1, -1, 2, 0, 0], [0, -1, 0, 1, 0], [0, 0, -1, -1, 2]])
    np.testing.assert_array_equal(a, eq19)
    np.testing.assert_array_equal(d, eq20)
    np.testing.assert_array_equal(lap, eq21)
    np.testing.assert_array_equal(lap.sum(axis=1), 0)  # a Laplacian's rows sum to zero


def test_graph_matrices_follow_the_order_given():
    a, _, _ = graph_matrices({2: [1]}, [2, 1])
    np.testing.assert_array_equal(a, [[0, 1], [0, 0]])


@pytest.mark.parametrize(
    "listens_to, sysids, words",
    [({2: [1]}, [1, 2, 2], "distinct"), ({3: [1]}, [1, 2], "not among"), ({2: [7]}, [1, 2], "not among"),
     ({2: [2]}, [1, 2], "itself")],
)
def test_graph_matrices_reject_bad_graphs(listens_to, sysids, words):
    with pytest.raises(ValueError, match=words):
        graph_matrices(listens_to, sysids)


# ------------------------------------------------------------------------------------------------
# slots rotate with the leader
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "course_deg, expected_xy",
    [
        (0.0, (30.0, -100.0)),  # heading north: forward is +y, starboard is +x
        (90.0, (-100.0, -30.0)),  # heading east: forward is +x, starboard is -y
        (45.0, ((-100.0 + 30.0) / math.sqrt(2.0), (-100.0 - 30.0) / math.sqrt(2.0))),
        (180.0, (-30.0, 100.0)),
    ],
)
def test_slot_offsets_rotate_with_the_leaders_course(course_deg, expected_xy):
    # 100 m astern, 30 m to starboard
    np.testing.assert_allclose(slot_offset_xy_m((-100.0, 30.0), math.radians(course_deg)), expected_xy, atol=1e-9)


@pytest.mark.parametrize("course_deg", [0.0, 45.0, 170.0, -100.0])
def test_slot_velocity_is_the_offsets_rate_of_turn(course_deg):
    c, w, h = math.radians(course_deg), math.radians(0.5), 1e-3  # turning to starboard at 0.5 deg/s
    slot = (-346.4, -200.0)
    numeric = (slot_offset_xy_m(slot, c + w * h) - slot_offset_xy_m(slot, c - w * h)) / (2 * h)
    np.testing.assert_allclose(slot_velocity_xy_mps(slot, c, w), numeric, rtol=1e-6)
    # the slot swings on a circle round the leader: its rate is perpendicular to the offset
    assert abs(slot_velocity_xy_mps(slot, c, w) @ slot_offset_xy_m(slot, c)) < 1e-9


def test_v_slots_of_the_paper_formation():
    h = 200.0 * math.cos(math.radians(30.0))
    w = 200.0 * math.sin(math.radians(30.0))
    expected = {2: (-h, w), 3: (-h, -w), 4: (-2 * h, 2 * w), 5: (-2 * h, -2 * w)}
    assert V_SLOTS.keys() == expected.keys()
    for sysid, slot in expected.items():  # pytest >= 9.1 refuses approx of a dict of tuples
        assert V_SLOTS[sysid] == pytest.approx(slot)


# ------------------------------------------------------------------------------------------------
# the law, one follower at a time
# ------------------------------------------------------------------------------------------------
def test_consensus_law_is_feed_forward_minus_k_times_the_edge_errors():
    v = consensus_velocity_mps(
        own_xy_m=(10.0, 0.0), own_slot_xy_m=(-5.0, 0.0),
        neighbours_xy_m=[(0.0, 0.0), (0.0, 20.0)], neighbours_slot_xy_m=[(0.0, 0.0), (0.0, 10.0)],
        leader_velocity_xy_mps=(1.0, 2.0), gain_per_s=0.1, max_speed_mps=100.0,
    )
    # (x_i - eta_i) = (15, 0); edge errors (15, 0) - (0, 0) and (15, 0) - (0, 10)
    np.testing.assert_allclose(v, (1.0 - 0.1 * 30.0, 2.0 - 0.1 * -10.0))


def test_consensus_law_is_zero_error_at_the_slots():
    eta_i, eta_j = np.array([-50.0, 20.0]), np.array([-10.0, -40.0])
    x_l = np.array([300.0, 400.0])
    v = consensus_velocity_mps(
        own_xy_m=x_l + eta_i, own_slot_xy_m=eta_i, neighbours_xy_m=[x_l, x_l + eta_j],
        neighbours_slot_xy_m=[(0.0, 0.0), eta_j], leader_velocity_xy_mps=(3.0, -4.0),
        gain_per_s=0.5, max_speed_mps=10.0,
    )
    np.testing.assert_allclose(v, (3.0, -4.0))


def test_saturation_keeps_the_direction():
    v = slot_tracking_velocity_mps(
        own_xy_m=(0.0, 0.0), own_slot_xy_m=(0.0, 0.0), leader_xy_m=(3000.0, 4000.0),
        leader_velocity_xy_mps=(0.0, 0.0), gain_per_s=1.0, max_speed_mps=10.0,
    )
    np.testing.assert_allclose(v, (6.0, 8.0))
    np.testing.assert_allclose(saturate_velocity_mps((1.0, 1.0), 10.0), (1.0, 1.0))


def test_consensus_law_rejects_mismatched_inputs():
    with pytest.raises(ValueError, match="at least one neighbour"):
        consensus_velocity_mps(own_xy_m=(0, 0), own_slot_xy_m=(0, 0), neighbours_xy_m=[],
                               neighbours_slot_xy_m=[], leader_velocity_xy_mps=(0, 0),
                               gain_per_s=1.0, max_speed_mps=1.0)
    with pytest.raises(ValueError, match="2 neighbour positions but 1"):
        consensus_velocity_mps(own_xy_m=(0, 0), own_slot_xy_m=(0, 0), neighbours_xy_m=[(1, 1), (2, 2)],
                               neighbours_slot_xy_m=[(0, 0)], leader_velocity_xy_mps=(0, 0),
                               gain_per_s=1.0, max_speed_mps=1.0)
    with pytest.raises(ValueError, match="gain_per_s"):
        consensus_velocity_mps(own_xy_m=(0, 0), own_slot_xy_m=(0, 0), neighbours_xy_m=[(1, 1)],
                               neighbours_slot_xy_m=[(0, 0)], leader_velocity_xy_mps=(0, 0),
                               gain_per_s=0.0, max_speed_mps=1.0)


@pytest.mark.parametrize(
    "v, course_deg, speed",
    [((0.0, 5.0), 0.0, 5.0), ((5.0, 0.0), 90.0, 5.0), ((-3.0, -3.0), -135.0, math.sqrt(18.0)),
     ((0.0, -2.0), -180.0, 2.0)],
)
def test_velocity_to_setpoints(v, course_deg, speed):
    course_rad, speed_mps = velocity_to_setpoints(v, fallback_course_rad=1.0)
    assert math.degrees(course_rad) == pytest.approx(course_deg)
    assert speed_mps == pytest.approx(speed)


def test_near_zero_velocity_keeps_the_fallback_course():
    course_rad, speed_mps = velocity_to_setpoints((0.01, -0.01), fallback_course_rad=math.radians(45.0))
    assert course_rad == pytest.approx(math.radians(45.0))
    assert speed_mps == pytest.approx(math.hypot(0.01, 0.01))


@pytest.mark.parametrize(
    "kwargs, words",
    [({"consensus_gain_per_s": 0.0}, "consensus_gain_per_s"), ({"max_speed_mps": -1.0}, "max_speed_mps"),
     ({"consensus_gain_per_s": math.nan}, "consensus_gain_per_s"),
     ({"max_speed_mps": 1.0, "still_below_mps": 2.0}, "still_below_mps")],
)
def test_formation_gains_are_validated(kwargs, words):
    with pytest.raises(ValueError, match=words):
        FormationGains(**kwargs)


# ------------------------------------------------------------------------------------------------
# the fallbacks
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "listens, fresh, last_known, route, source, neighbours",
    [
        ([3, 4], {3, 4, 1}, True, True, FormationSource.CONSENSUS, (3, 4)),
        ([3, 4], {4}, True, True, FormationSource.CONSENSUS, (4,)),
        ([3, 4], {1}, True, True, FormationSource.LEADER_ONLY, ()),
        ([3, 4], set(), True, True, FormationSource.ROUTE_DEAD_RECKONING, ()),
        ([3, 4], set(), True, False, FormationSource.NONE, ()),
        ([3, 4], set(), False, True, FormationSource.NONE, ()),
        ([1, 2], {1}, False, False, FormationSource.CONSENSUS, (1,)),
    ],
)
def test_choose_formation_source(listens, fresh, last_known, route, source, neighbours):
    choice = choose_formation_source(listens_to=listens, fresh_sysids=fresh, leader_sysid=1,
                                     leader_last_known=last_known, route_known=route)
    assert isinstance(choice, FormationChoice)
    assert (choice.source, choice.neighbours) == (source, neighbours)
    assert choice.reason and len(choice.reason) <= 50  # fits a STATUSTEXT


def test_choose_formation_source_names_the_stale_neighbours():
    choice = choose_formation_source(listens_to=[3, 4], fresh_sysids={4}, leader_sysid=1,
                                     leader_last_known=True, route_known=True)
    assert choice.reason == "consensus on 4, 3 stale"


def test_propagate_along_route():
    route = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0)]
    # 10 m off the first leg at x = 40: 40 m sailed; 10 s at 10 m/s later: 140 m, 40 m up leg 2
    xy, v = propagate_along_route(last_xy_m=(40.0, -10.0), elapsed_s=10.0, speed_mps=10.0, route_xy_m=route)
    np.testing.assert_allclose(xy, (100.0, 40.0))
    np.testing.assert_allclose(v, (0.0, 10.0))
    xy, v = propagate_along_route(last_xy_m=(40.0, 0.0), elapsed_s=0.0, speed_mps=10.0, route_xy_m=route)
    np.testing.assert_allclose(xy, (40.0, 0.0))
    np.testing.assert_allclose(v, (10.0, 0.0))
    xy, v = propagate_along_route(last_xy_m=(90.0, 0.0), elapsed_s=100.0, speed_mps=10.0, route_xy_m=route)
    np.testing.assert_allclose(xy, (100.0, 100.0))  # stops at the route's end
    np.testing.assert_allclose(v, (0.0, 0.0))


# ------------------------------------------------------------------------------------------------
# closed loop: the paper's Table 1 fleet (sec. V.A.3, Fig. 17-18)
# ------------------------------------------------------------------------------------------------
def _table1_run(duration_s: float = 2400.0):
    return simulate_consensus(
        leader_xy_m=(0.0, 0.0), leader_velocity_xy_mps=LEADER_V_MPS, followers_xy_m=TABLE1_FOLLOWERS_XY_M,
        slots_fwd_stbd_m=V_SLOTS, listens_to=PAPER_LISTENS_TO, duration_s=duration_s, step_s=1.0,
    )


@pytest.fixture(scope="module")
def table1_run():
    return _table1_run()


def test_table1_errors_converge_to_zero(table1_run):
    run = table1_run
    initial = {s: e[0] for s, e in run.errors_m.items()}
    assert initial == pytest.approx({2: 625.0, 3: 1317.0, 4: 1016.0, 5: 1651.0}, abs=1.0)
    for sysid, err in run.errors_m.items():
        assert err[-1] < 1.0, f"follower {sysid} still {err[-1]:.2f} m off its slot after 40 min"
    # the paper: "at about 12 min, all followers reach the preset position" (Fig. 18)
    t20_s = run.time_within_s(20.0)
    assert t20_s is not None and 9 * 60 <= t20_s <= 14 * 60, t20_s
    # the followers sprint, within the limit of 25 kn
    gains = FormationGains()
    for track in run.tracks_xy_m.values():
        speeds = np.hypot(*np.diff(track, axis=0).T)
        assert speeds.max() <= gains.max_speed_mps + 1e-9
    assert max(np.hypot(*np.diff(t, axis=0).T).max() for t in run.tracks_xy_m.values()) > 24.9 * KNOT_MPS


def test_table1_ends_as_the_v(table1_run):
    run = table1_run
    leader = run.leader_track_xy_m[-1]
    for sysid, track in run.tracks_xy_m.items():
        np.testing.assert_allclose(track[-1] - leader, slot_offset_xy_m(V_SLOTS[sysid], COURSE_45_RAD), atol=1.0)


@pytest.mark.parametrize("feed_forward, worst_m", [(True, 2.0), (False, None)])
def test_a_turning_leader_needs_the_slot_rate_fed_forward(feed_forward, worst_m):
    # the V formed, the leader turning at 0.5 deg/s for 10 minutes
    start = {s: tuple(slot_offset_xy_m(V_SLOTS[s], COURSE_45_RAD)) for s in V_SLOTS}
    run = simulate_consensus(
        leader_xy_m=(0.0, 0.0), leader_velocity_xy_mps=LEADER_V_MPS, followers_xy_m=start,
        slots_fwd_stbd_m=V_SLOTS, listens_to=PAPER_LISTENS_TO, duration_s=600.0, step_s=1.0,
        leader_turn_rate_radps=math.radians(0.5), feed_forward_slot_rate=feed_forward,
    )
    worst = run.max_error_m().max()
    if feed_forward:
        assert worst < worst_m  # Euler's error only
    else:
        assert worst > 100.0  # lags by about |eta'| / k


def test_time_within_is_the_last_entry_into_tolerance():
    run = _table1_run(duration_s=60.0)
    assert run.time_within_s(20.0) is None  # a minute is not enough
    assert run.time_within_s(1e6) == 0.0


@st.composite
def rooted_graphs(draw):
    """A random directed graph on a leader (1) and 1-6 followers with a spanning tree rooted at
    the leader: each follower listens to one earlier vessel, plus random extra edges (cycles
    among followers allowed)."""
    n = draw(st.integers(min_value=1, max_value=6))
    followers = list(range(2, n + 2))
    listens = {}
    for k, s in enumerate(followers):
        parent = draw(st.sampled_from([1] + followers[:k]))
        extra = draw(st.sets(st.sampled_from([1] + followers), max_size=2))
        listens[s] = sorted(({parent} | extra) - {s})
    coord = st.floats(min_value=-2000.0, max_value=2000.0, allow_nan=False)
    starts = {s: (draw(coord), draw(coord)) for s in followers}
    course = draw(st.floats(min_value=-math.pi, max_value=math.pi))
    return listens, starts, course


def slowest_decay_rate_per_s(listens_to, *, gain_per_s: float, step_s: float) -> float:
    """The rate (1/s) at which the followers' slowest slot-error mode decays in
    ``simulate_consensus`` once unsaturated: forward Euler of xi' = -k L_f xi is
    xi_(m+1) = (I - k dt L_f) xi_m, so the mode of eigenvalue lambda of L_f (the followers' block
    of the Laplacian) shrinks by |1 - k dt lambda| per step of dt; the slowest is the largest."""
    followers = sorted(listens_to)
    _, _, laplacian = graph_matrices(listens_to, [1, *followers])
    lam = np.linalg.eigvals(laplacian[1:, 1:])
    return -math.log(float(np.max(np.abs(1.0 - gain_per_s * step_s * lam)))) / step_s


@settings(max_examples=25, deadline=None)
@given(rooted_graphs())
# every follower at the leader: 2 and the cluster 4-5-6 hear the leader only through 2, one edge
# in three, so lambda_min(L_f) = 0.088 and the slowest mode's time constant at k = 0.02 1/s is
# 570 s: a fixed 3000 s horizon left 2.06 m of the 600 m start (e^-5.3)
@example(case=({2: [1, 4, 5], 3: [1], 4: [2, 5, 6], 5: [4], 6: [4]},
               {2: (0.0, 0.0), 3: (0.0, 0.0), 4: (0.0, 0.0), 5: (0.0, 0.0), 6: (0.0, 0.0)}, 0.0))
def test_consensus_converges_on_any_graph_rooted_at_the_leader(case):
    """Converges (Ren & Beard: every eigenvalue of L_f has a positive real part), as fast as the
    graph's slowest mode allows: the horizon is the time to form up at the sprint margin plus
    the time for the slowest mode to bring the largest start error to a hundredth of the
    tolerance (the hundredth: room for the transient of a non-normal L_f)."""
    listens, starts, course = case
    slots = v_slots_fwd_stbd_m(starts, wing_angle_deg=60.0, spacing_m=200.0)
    v_leader = 15.0 * KNOT_MPS * np.array([math.sin(course), math.cos(course)])
    gains, step_s, tolerance_m = FormationGains(consensus_gain_per_s=0.02), 4.0, 1.0
    rate_per_s = slowest_decay_rate_per_s(listens, gain_per_s=gains.consensus_gain_per_s, step_s=step_s)
    start_error_m = max(tolerance_m, *(math.dist(starts[s], slot_offset_xy_m(slots[s], course)) for s in starts))
    duration_s = (start_error_m / (gains.max_speed_mps - float(np.hypot(*v_leader)))
                  + math.log(100.0 * start_error_m / tolerance_m) / rate_per_s)
    run = simulate_consensus(
        leader_xy_m=(0.0, 0.0), leader_velocity_xy_mps=v_leader, followers_xy_m=starts,
        slots_fwd_stbd_m=slots, listens_to=listens, gains=gains, duration_s=duration_s, step_s=step_s,
    )
    assert run.max_error_m()[-1] < tolerance_m, (listens, duration_s, {s: e[-1] for s, e in run.errors_m.items()})


# ------------------------------------------------------------------------------------------------
# the formation's shape (confined water): scale and the blend to a column
# ------------------------------------------------------------------------------------------------
def test_a_shaped_slot_is_the_scaled_blend_and_its_rate_is_the_derivative():
    from autopilot.formation.slots import FormationShape, shaped_slot_fwd_stbd_m, shaped_slot_velocity_xy_mps

    v, col = (-173.2, 100.0), (-200.0, 0.0)
    assert shaped_slot_fwd_stbd_m(v, col, FormationShape()) == v
    assert shaped_slot_fwd_stbd_m(v, col, FormationShape(scale=0.5, column=1.0)) == (-100.0, 0.0)
    assert shaped_slot_fwd_stbd_m(v, col, FormationShape(scale=0.5, column=0.5)) == pytest.approx((-93.3, 25.0))

    def offset(t_s: float) -> np.ndarray:  # the shape and the leader's course changing at constant rates
        shape = FormationShape(scale=0.5 - 0.01 * t_s, column=0.3 + 0.02 * t_s)
        return slot_offset_xy_m(shaped_slot_fwd_stbd_m(v, col, shape), 0.7 + 0.05 * t_s)

    h = 1e-4
    numeric = (offset(h) - offset(-h)) / (2 * h)
    shape = FormationShape(scale=0.5, column=0.3, scale_rate_per_s=-0.01, column_rate_per_s=0.02)
    np.testing.assert_allclose(shaped_slot_velocity_xy_mps(v, col, shape, 0.7, 0.05), numeric, rtol=1e-6)


def test_the_column_is_line_ahead_in_sysid_order():
    from autopilot.formation.slots import column_slots_fwd_stbd_m

    assert column_slots_fwd_stbd_m([5, 3, 2, 4], spacing_m=100.0) == {
        2: (-100.0, 0.0), 3: (-200.0, 0.0), 4: (-300.0, 0.0), 5: (-400.0, 0.0)}


@pytest.mark.parametrize("kwargs", [dict(scale=0.0), dict(scale=1.2), dict(column=-0.1), dict(column=1.5),
                                    dict(scale_rate_per_s=math.inf)])
def test_a_shape_out_of_range_is_refused(kwargs):
    from autopilot.formation.slots import FormationShape

    with pytest.raises(ValueError):
        FormationShape(**kwargs)
