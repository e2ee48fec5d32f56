"""The formation over a late radio (issue 12): peers dated by the sender's stamp and
dead-reckoned to now, with analytic expectations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.peers import PeerState, PeerTable
from autopilot.mavlink.position import global_position_int
from autopilot.scenario import load_scenario
from autopilot.state import NavState
from autopilot.vessel.core import Link, VesselCore
from autopilot.vessel.persist import MemoryStore
from vessel_harness import ORIGIN, write_chart_scenario

SIM_ADDR = ("127.0.0.1", 14560)
PEER_ADDR = ("127.0.0.1", 15001)


def wire(msg: mavlink.MAVLink_message, *, src: int) -> mavlink.MAVLink_message:
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, srcSystem=src, srcComponent=1)))
    return decoded


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("radio-formation")))


def east_peer(*, stamp_s: float, received_s: float | None = None) -> PeerState:
    return PeerState(sysid=1, xy_m=(100.0, 200.0), velocity_xy_mps=(5.0, 0.0), heading_rad=math.pi / 2,
                     time_s=stamp_s, received_s=received_s)


def test_a_peer_stamped_half_a_second_ago_at_5_mps_east_is_used_2_5_m_east_of_its_report():
    table = PeerTable()
    assert table.update(east_peer(stamp_s=9.5, received_s=10.0), now_s=10.0)
    est = table.estimates(10.0, 3.0)[1]
    assert est.valid and est.age_s == pytest.approx(0.5)
    assert est.xy_m == pytest.approx((102.5, 200.0))
    assert est.state.heading_rad == pytest.approx(math.pi / 2)  # heading unchanged
    assert est.state.received_s == 10.0 and table.age_s(1, 10.0) == pytest.approx(0.5)
    # the same report 4 s later: dead-reckoned 22.5 m east, and stale
    est = table.lookup(1, 14.0, 3.0)
    assert not est.valid and est.xy_m == pytest.approx((122.5, 200.0))


def test_a_late_report_is_ordered_by_the_senders_stamp_not_by_its_arrival():
    table = PeerTable()
    assert table.update(east_peer(stamp_s=10.0, received_s=10.6), now_s=10.6)
    # stamped earlier, arrived later (jitter): older news, ignored
    assert not table.update(east_peer(stamp_s=9.8, received_s=10.7), now_s=10.7)
    assert table.lookup(1, 10.7, 3.0).state.time_s == 10.0


def test_the_core_dates_a_peer_by_its_time_boot_ms_and_keeps_the_receipt(scenario):
    """Sent at the sender's simulation time 4.0 s, heard at the follower's 4.5 s."""
    follower = VesselCore(scenario=scenario, sysid=2, store=MemoryStore())
    follower.start(0.0)
    from autopilot.mavlink.hil import encode_hil_state
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    state = encode_hil_state(mav, time_s=4.5, xy_m=(-500.0, -500.0), heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                             yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN)
    follower.receive(Link.SIM, wire(state, src=250), SIM_ADDR, 0.1)
    lat, lon = ORIGIN.to_latlon_deg(-100.0, -300.0)
    nav = NavState(time_s=4.0, xy_m=(-100.0, -300.0), lat_deg=lat, lon_deg=lon, heading_rad=math.pi / 2,
                   vel_xy_mps=(5.0, 0.0), yaw_rate_radps=0.0, water_speed_mps=5.0)
    follower.receive(Link.PEER, wire(global_position_int(nav, time_s=nav.time_s), src=1), PEER_ADDR, 0.2)
    est = follower.peers.estimates(4.5, 3.0)[1]
    assert est.state.time_s == pytest.approx(4.0) and est.state.received_s == pytest.approx(4.5)
    assert est.age_s == pytest.approx(0.5)
    assert est.xy_m == pytest.approx((-97.5, -300.0), abs=0.05)  # 2.5 m east of the report


# ------------------------------------------------------------------------------------------------
# the lost-leader failsafe
# ------------------------------------------------------------------------------------------------
from autopilot.formation.events import LeaderLost, LeaderRegained, LostLeaderAction  # noqa: E402
from autopilot.formation.lost_leader import LostLeaderParams, LostLeaderState, lost_leader_decision  # noqa: E402
from autopilot.mavlink.modes import Mode  # noqa: E402
from autopilot.vessel.params import ParamError, Params  # noqa: E402


@pytest.mark.parametrize("action", list(LostLeaderAction))
def test_the_failsafe_fires_once_past_the_timeout_and_ends_when_the_leader_is_heard(action):
    params = LostLeaderParams(timeout_s=5.0, action=int(action))
    state = LostLeaderState()
    state, event = lost_leader_decision(state, leader_age_s=5.0, following=True, now_s=10.0, params=params)
    assert event is None and not state.lost  # exactly the timeout: not yet
    state, event = lost_leader_decision(state, leader_age_s=5.1, following=True, now_s=10.1, params=params)
    assert event == LeaderLost(t_s=10.1, age_s=5.1, action=action) and state.action == action
    for age in (6.0, 60.0):  # once only
        state, event = lost_leader_decision(state, leader_age_s=age, following=False, now_s=age + 5, params=params)
        assert event is None and state.lost
    state, event = lost_leader_decision(state, leader_age_s=0.3, following=False, now_s=70.0, params=params)
    assert event == LeaderRegained(t_s=70.0, action=action) and not state.lost


def test_the_failsafe_needs_follow_and_a_leader_once_heard():
    params = LostLeaderParams()
    for age, following in ((math.inf, True), (100.0, False)):
        state, event = lost_leader_decision(LostLeaderState(), leader_age_s=age, following=following, now_s=100.0,
                                            params=params)
        assert event is None and not state.lost


def test_the_failsafe_texts():
    assert LeaderLost(t_s=12.34, age_s=5.2, action=LostLeaderAction.CONTINUE).text == \
        "Leader lost: continuing on its route t=12.3"
    assert LeaderLost(t_s=1.0, age_s=5.2, action=LostLeaderAction.HOLD).text == "Leader lost: holding t=1.0"
    assert LeaderLost(t_s=1.0, age_s=5.2, action=LostLeaderAction.RTL).text == "Leader lost: RTL t=1.0"
    assert LeaderRegained(t_s=2.0, action=LostLeaderAction.RTL).text == "Leader regained t=2.0"


def test_the_failsafe_parameters_have_ranges_and_defaults_from_the_law():
    params = Params.defaults()
    assert params["FS_LDR_TIMEOUT"] == LostLeaderParams().timeout_s == 5.0
    assert params["FS_LDR_ACTION"] == LostLeaderParams().action == 0
    assert params.with_values({"FS_LDR_ACTION": 2, "FS_LDR_TIMEOUT": 10.0})["FS_LDR_ACTION"] == 2
    for bad in ({"FS_LDR_ACTION": 3}, {"FS_LDR_ACTION": 1.5}, {"FS_LDR_TIMEOUT": 0.0}, {"FS_LDR_TIMEOUT": math.nan}):
        with pytest.raises(ParamError, match=next(iter(bad))):
            params.with_values(bad)


def _texts(out) -> list[str]:
    return [t.message.text for t in out.transmits if t.message.get_type() == "STATUSTEXT"]


def _hil(time_s: float) -> mavlink.MAVLink_message:
    from autopilot.mavlink.hil import encode_hil_state
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    return wire(encode_hil_state(mav, time_s=time_s, xy_m=(-500.0, -500.0), heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                                 yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN), src=250)


def _leader_report(time_s: float) -> mavlink.MAVLink_message:
    lat, lon = ORIGIN.to_latlon_deg(-400.0, -400.0)
    nav = NavState(time_s=time_s, xy_m=(-400.0, -400.0), lat_deg=lat, lon_deg=lon, heading_rad=0.0,
                   vel_xy_mps=(0.0, 3.0), yaw_rate_radps=0.0, water_speed_mps=3.0)
    return wire(global_position_int(nav, time_s=time_s), src=1)


@pytest.mark.parametrize(("action", "mode"), [(1, Mode.HOLD), (2, Mode.RTL), (0, Mode.FOLLOW)])
def test_a_follower_core_takes_the_action_on_simulation_time_and_comes_back_to_follow(scenario, action, mode):
    follower = VesselCore(scenario=scenario, sysid=2, store=MemoryStore())
    follower.start(0.0)
    follower.parameters.params = follower.params.with_values({"FS_LDR_ACTION": action, "FS_LDR_TIMEOUT": 5.0})
    follower.pilot.set_params(follower.params)
    assert follower.helm.set_mode(Mode.FOLLOW) is None
    host_s, texts = 0.0, []
    for k in range(0, 200):  # 20 s of simulation time in 0.1-s steps; the leader silent from 5 s to 15 s
        t_s = 0.1 * k
        host_s += 0.01  # the host clock is irrelevant: ten times faster than simulation time
        if not 5.0 <= t_s < 15.0 and k % 2 == 0:
            follower.receive(Link.PEER, _leader_report(t_s), PEER_ADDR, host_s)
        out = follower.receive(Link.SIM, _hil(t_s), SIM_ADDR, host_s)
        for job in out.plan_jobs:  # RTL plans the way home: finished at once (planning costs no simulation time)
            out.extend(follower.plan_finished(job, route=job.run(), error=None, now=host_s))
        texts += [(round(t_s, 1), text, follower.helm.mode) for text in _texts(out)
                  if text.startswith("Leader")]
    lost_t = 4.8 + 5.0  # the last report stamped 4.8 s; lost once older than 5 s: at the step after 9.8 s
    assert [t[:2] for t in texts] == [(round(lost_t + 0.1, 1), f"Leader lost: {LostLeaderAction(action).words} "
                                                               f"t={lost_t + 0.1:.1f}"),
                                      (15.0, "Leader regained t=15.0")]
    assert texts[0][2] == mode and texts[1][2] == Mode.FOLLOW and follower.helm.mode == Mode.FOLLOW


def test_the_ground_report_parses_the_failsafe_texts_back():
    from autopilot.formation.events import EventKind
    from autopilot.ground.report import parse_event_text
    for action in LostLeaderAction:
        parsed = parse_event_text(LeaderLost(t_s=9.9, age_s=5.1, action=action).text)
        assert (parsed.kind, parsed.action, parsed.t_s) == (EventKind.LEADER_LOST, action.words, 9.9)
    parsed = parse_event_text(LeaderRegained(t_s=15.0, action=LostLeaderAction.HOLD).text)
    assert (parsed.kind, parsed.t_s) == (EventKind.LEADER_REGAINED, 15.0)


# ------------------------------------------------------------------------------------------------
# fleet-mates are never obstacles: the mask grows with the report's age
# ------------------------------------------------------------------------------------------------
from autopilot.formation.lookout import (  # noqa: E402
    PEER_MASK_GROWTH_MPS, PEER_MASK_HORIZON_S, PEER_MASK_MAX_M, peer_mask_m, without_peers,
)


def test_the_peer_mask_grows_with_the_reports_age_and_is_bounded():
    assert peer_mask_m(0.0, base_m=30.0) == 30.0
    assert peer_mask_m(-0.3, base_m=30.0) == 30.0
    assert peer_mask_m(2.0, base_m=30.0) == pytest.approx(30.0 + 2.0 * PEER_MASK_GROWTH_MPS)
    assert peer_mask_m(6.7, base_m=30.0) == pytest.approx(30.0 + 6.7 * 6.0)  # a 6-s outage plus latency: 70.2 m
    assert peer_mask_m(PEER_MASK_HORIZON_S, base_m=30.0) == PEER_MASK_MAX_M
    assert peer_mask_m(PEER_MASK_HORIZON_S + 0.1, base_m=30.0) == 0.0
    assert peer_mask_m(math.inf, base_m=30.0) == 0.0


def test_a_late_report_still_masks_the_fleet_mates_hull():
    """A peer at 5 m/s east reported 6 s ago at x = 100: its hull is now about x = 130. Dead
    reckoning puts it there; the mask of 30 + 36 m also covers a turn it may have made."""
    hull_returns = np.array([[122.5, 0.0], [130.0, 7.5], [124.0, -30.0]])  # the last: 30 m off the line
    est_xy = (100.0 + 5.0 * 6.0, 0.0)
    assert len(without_peers(hull_returns, [est_xy], mask_m=[peer_mask_m(6.0, base_m=30.0)])) == 0
    assert len(without_peers(hull_returns, [est_xy], mask_m=[30.0])) == 1  # the fixed mask misses it
    assert len(without_peers(hull_returns, [(100.0, 0.0)], mask_m=[30.0])) == 2  # nor dead reckoning: two


# ------------------------------------------------------------------------------------------------
# the report: each episode's cause, formation_rms_error_m
# ------------------------------------------------------------------------------------------------
from autopilot.ground.formation_metrics import episode_cause, formation_rms_error_m  # noqa: E402
from autopilot.ground.report import Episode, Track, build_metrics, formation_converged_s  # noqa: E402


def _track(sysid, t, xy=None, err=None) -> Track:
    t = np.asarray(t, float)
    xy = np.zeros((len(t), 2)) if xy is None else np.asarray(xy, float)
    err = np.full(len(t), math.nan) if err is None else np.asarray(err, float)
    return Track(sysid=sysid, t_s=t, xy_m=xy, course_deg=np.zeros(len(t)), speed_mps=np.zeros(len(t)),
                 slot_error_m=err, modes=("FOLLOW",) * len(t))


def test_the_rms_slot_error_counts_from_the_convergence_outside_the_episodes():
    t = np.arange(7.0)
    tracks = {2: _track(2, t, err=[50, 30, 10, 3, 4, 3, 4]), 3: _track(3, t, err=[40, 15, 5, 4, 3, 4, 3])}
    episodes = [Episode(sysid=2, start_s=3.0, end_s=4.0)]
    converged_s = formation_converged_s(tracks, followers=[2, 3], tolerance_m=20.0, episodes=episodes)
    assert converged_s == 2.0
    # from t = 2: follower 2's 10, 3, 4 (3 and 4 s are its episode's) and follower 3's 5, 4, 3, 4, 3
    expected = math.sqrt((100 + 9 + 16 + 25 + 16 + 9 + 16 + 9) / 8)
    assert formation_rms_error_m(tracks, followers=[2, 3], converged_s=converged_s, episodes=episodes) == \
        pytest.approx(expected) == pytest.approx(5.0)
    # out of tolerance again after the first entry (a return to the slot after an episode): counted from the end of it
    again = {2: _track(2, t, err=[50, 10, 30, 3, 4, 3, 4]), 3: tracks[3]}
    assert formation_converged_s(again, followers=[2, 3], tolerance_m=20.0, episodes=[]) == 3.0
    assert formation_rms_error_m(again, followers=[2, 3], converged_s=3.0, episodes=[]) == \
        pytest.approx(math.sqrt((9 + 16 + 9 + 16 + 16 + 9 + 16 + 9) / 8))
    assert formation_rms_error_m(tracks, followers=[2, 3], converged_s=None, episodes=[]) is None


@pytest.fixture(scope="module")
def obstacle_scenario(tmp_path_factory):
    extra = "[[obstacles]]\nxy_m = [-800.0, 0.0]\ncollision_radius_m = 50.0\n"
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("causes"), extra))


def test_each_episode_is_classified_by_the_nearest_thing_in_sensor_range(obstacle_scenario):
    """Obstacle at (-800, 0), r 50; land x 200..600, y 200..600; sensing range 200 m."""
    assert obstacle_scenario.sensing.range_m == 200.0
    t = [10.0, 20.0, 30.0, 40.0]
    follower = _track(2, t, xy=[(-800.0, -200.0), (-800.0, -200.0), (100.0, 300.0), (-900.0, -900.0)])
    leader = _track(1, t, xy=[(-800.0, -300.0), (-500.0, -500.0), (-500.0, -500.0), (-500.0, -500.0)])
    tracks = {1: leader, 2: follower}
    causes = [episode_cause(scenario=obstacle_scenario, tracks=tracks, sysid=2, start_s=s)
              for s in (10.0, 20.0, 30.0, 40.0)]
    # 10 s: the leader's hull 92.5 m off, the obstacle's edge 150 m; 20 s: the leader 424 m
    # away; 30 s: land 100 m east; 40 s: nothing within 200 m
    assert causes == ["fleet_mate", "obstacle", "land", "none"]
    # between samples, positions are interpolated: at 15 s the leader is half-way, 246 m off
    assert episode_cause(scenario=obstacle_scenario, tracks=tracks, sysid=2, start_s=15.0) == "obstacle"


def test_the_cause_is_what_the_follower_reported_seeing_not_merely_the_nearest(obstacle_scenario):
    """In a V the fleet-mates are in range (192.5 m from hull to hull); an obstacle that comes into
    range at 199 m is what the follower reported (``AVOID enter ... obstacle 199 m``)."""
    follower = _track(2, [0.0, 1.0], xy=[(-800.0, -249.0)] * 2)  # the obstacle's edge 199 m north
    leader = _track(1, [0.0, 1.0], xy=[(-1000.0, -249.0)] * 2)  # its hull 192.5 m west
    tracks = {1: leader, 2: follower}
    kw = dict(scenario=obstacle_scenario, tracks=tracks, sysid=2, start_s=0.5)
    assert episode_cause(**kw, clearance_m=199.0) == "obstacle"
    assert episode_cause(**kw, clearance_m=192.0) == "fleet_mate"
    assert episode_cause(**kw) == "fleet_mate"  # no clearance said: the nearest


def test_a_tie_between_a_fleet_mate_and_an_obstacle_is_the_obstacles(obstacle_scenario):
    """The obstacle's edge 199 m north; a fleet-mate's hull 198.5 m west and 198.6 m reported:
    the fleet-mate matches better by 0.3 m, within CAUSE_TIE_M, which is no evidence of a
    fleet-mate taken for an obstacle. With the hull 192.5 m off and 192.5 m reported (the
    obstacle 6.5 m off the report) it is the fleet-mate's."""
    from autopilot.ground.formation_metrics import CAUSE_TIE_M
    assert CAUSE_TIE_M >= 0.3
    follower = _track(2, [0.0, 1.0], xy=[(-800.0, -249.0)] * 2)
    for mate_x, reported_m, cause in ((-1006.0, 198.6, "obstacle"), (-1000.0, 192.5, "fleet_mate")):
        tracks = {1: _track(1, [0.0, 1.0], xy=[(mate_x, -249.0)] * 2), 2: follower}
        assert episode_cause(scenario=obstacle_scenario, tracks=tracks, sysid=2, start_s=0.5,
                             clearance_m=reported_m) == cause, mate_x


def test_metrics_json_has_the_causes_the_fleet_mate_count_and_the_rms_error(obstacle_scenario, tmp_path):
    rows = ["t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode"]
    for k in range(6):
        rows.append(f"{k:.1f},1,-800.0,-300.0,0,0,,AUTO")
        rows.append(f"{k:.1f},2,-800.0,-200.0,0,0,{[30, 4, 4, 4, 3, 3][k]},FOLLOW")
    (tmp_path / "trajectory.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    events = [{"sysid": 2, "t_s": 2.0, "text": "AVOID enter t=2.0 obstacle 92 m"},
              {"sysid": 2, "t_s": 3.0, "text": "AVOID leave t=3.0 after 1 s"}]
    (tmp_path / "gcs-events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events), encoding="utf-8")
    m = build_metrics(scenario=obstacle_scenario, out_dir=tmp_path, completed=True, wall_time_s=1.0,
                      leader_path={})
    assert m["avoidance"] == [{"sysid": 2, "start_s": 2.0, "end_s": 3.0, "cause": "fleet_mate"}]
    assert m["avoidance_fleet_mate"] == 1
    assert m["formation_rms_error_m"] == pytest.approx(math.sqrt((16 + 9 + 9) / 3))  # t = 1, 4, 5


def test_a_fleet_mate_unheard_through_a_long_outage_is_expected_in_its_slot():
    """Leader at the origin heading north; the V's starboard rank-1 slot (-173.2, +100) is at
    (100, -173.2): a hull there is masked, an obstacle 100 m from it is not."""
    from autopilot.formation.lookout import expected_in_slots_xy_m
    slots = {2: (-173.2, 100.0), 3: (-173.2, -100.0)}
    expected = expected_in_slots_xy_m(leader_xy_m=(0.0, 0.0), leader_course_rad=0.0, slots_fwd_stbd_m=slots,
                                      sysids=[1, 2], leader_sysid=1)
    assert [tuple(np.round(e, 1)) for e in expected] == [(0.0, 0.0), (100.0, -173.2)]
    returns = np.array([[95.0, -165.0], [100.0, -73.2]])
    kept = without_peers(returns, expected, mask_m=[PEER_MASK_MAX_M] * 2)
    assert kept.tolist() == [[100.0, -73.2]]
