"""FOLLOW and the leader's part in the formation, without sockets: the parameters the laws are
built from, the follower's law and its fallbacks (announced once per change), the leader's
turn-rate estimate, the lookout taking the peers out of the range sensor's returns, the leader's
found obstacles, re-planning and pace, the route taken only from the leader, the agreed event
texts, and closed loops: the vessels' real cores with the simulator's vessel model and sensor,
in one process over MAVLink bytes (:mod:`sim.inprocess`)."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.apf import APF_PARAM_NAMES, PEER_PARAM_NAMES, ApfParams, PeerRepulsionParams
from autopilot.formation.events import AvoidanceEntered, AvoidanceLeft, FormationSource, VirtualObstacleAdded
from autopilot.navigation.chart import Chart
from autopilot.formation.follower import Follower
from autopilot.formation.consensus import (
    FORMATION_PARAM_NAMES, FormationGains, TurnRateEstimate, consensus_velocity_mps, leader_pace_factor,
)
from autopilot.formation.slots import slot_offset_xy_m, slot_velocity_xy_mps, v_slots_fwd_stbd_m
from autopilot.geo import GeoOrigin
from autopilot.navigation.helm import Helm
from autopilot.mavlink.hil import SECTOR_COUNT
from autopilot.state import NavState, SectorScan
from autopilot.formation.leader import Leader, MarkedObstacle, distance_to_polyline_m
from autopilot.formation.lookout import Lookout
from autopilot.mavlink.mission_items import home_item
from autopilot.mavlink.mission_server import Client, MissionServer, Notice
from autopilot.navigation.mission import ChartRules, Mission
from autopilot.mavlink.modes import Mode
from autopilot.vessel.params import PARAM_SPECS, ParamError, Params
from autopilot.formation.peers import PeerState, PeerTable
from autopilot.formation.events import EventKind
from autopilot.ground.report import parse_event_text
from autopilot.scenario import load_scenario
from autopilot.units import KNOT_MPS
from sim.inprocess import fly

GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)
CHART = Chart(land=np.zeros((200, 200), dtype=bool), cell_m=25.0, origin_xy_m=(-2500.0, -2500.0), geo=GEO)
SLOTS = v_slots_fwd_stbd_m([2, 3, 4, 5], wing_angle_deg=60.0, spacing_m=200.0)
CRUISE_MPS = 15.0 * KNOT_MPS
COURSE_45 = math.radians(45.0)


def _nav(t_s: float, xy=(0.0, 0.0), vel=(0.0, CRUISE_MPS), heading: float | None = None) -> NavState:
    heading = math.atan2(vel[0], vel[1]) if heading is None else heading
    return NavState(time_s=t_s, xy_m=tuple(xy), heading_rad=heading, vel_xy_mps=tuple(vel), yaw_rate_radps=0.0,
                    water_speed_mps=math.hypot(*vel), lat_deg=30.0, lon_deg=122.0)


def _peer(sysid: int, t_s: float, xy, course_rad: float = COURSE_45, speed_mps: float = CRUISE_MPS) -> PeerState:
    return PeerState.from_course_speed(sysid=sysid, xy_m=tuple(xy), course_rad=course_rad, speed_mps=speed_mps,
                                       time_s=t_s)


def _follower(sysid: int, listens_to, params: Params | None = None) -> Follower:
    return Follower(sysid=sysid, leader_sysid=1, listens_to=tuple(listens_to), slots_fwd_stbd_m=SLOTS,
                    params=params or Params.defaults())


def _no_obstacles():
    from autopilot.formation.lookout import Obstacles
    return Obstacles()


# ------------------------------------------------------------------------------------------------
# the parameter table is what a ground station tunes: the laws are built from it
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cls, names", [(FormationGains, FORMATION_PARAM_NAMES), (ApfParams, APF_PARAM_NAMES),
                                        (PeerRepulsionParams, PEER_PARAM_NAMES)])
def test_the_parameter_defaults_are_the_laws_tested_defaults(cls, names):
    built = cls.from_params(Params.defaults())
    assert built == cls()  # every field: those in the table and those that keep their defaults
    for field_name, param in names.items():
        assert field_name in {f.name for f in fields(cls)}
        spec = PARAM_SPECS[param]
        assert spec.unit and spec.description  # units in the descriptions ("..., m/s")
        assert spec.min_value <= getattr(cls(), field_name) <= spec.max_value


def test_a_parameter_change_reaches_the_laws():
    p = Params.defaults().with_values({"FORM_K": 0.02, "APF_BETA": 1e6, "PEER_SAFE_DIST": 40.0, "APF_VMAX": 0})
    assert FormationGains.from_params(p).consensus_gain_per_s == 0.02
    apf = ApfParams.from_params(p)
    assert apf.repulsion_gain_m4_per_s == 1e6 and apf.max_virtual_obstacles == 0
    assert PeerRepulsionParams.from_params(p).safety_distance_m == 40.0
    follower = _follower(2, [1])
    follower.set_params(p)
    assert follower._gains.consensus_gain_per_s == 0.02


@pytest.mark.parametrize("changes, name", [
    ({"APF_VOFFSET": 150.0}, "APF_VOFFSET"),  # beyond the virtual obstacle's influence
    ({"PEER_SAFE_DIST": 150.0}, "PEER_SAFE_DIST"),  # the pole beyond where the repulsion starts
    ({"APF_SPD_MIN": 9.0, "FORM_SPD_MAX": 8.0}, "APF_SPD_MIN"),
    ({"APF_MARGIN": 199.5}, "APF_MARGIN"),  # its pole past the influence distance
])
def test_a_combination_the_laws_refuse_is_refused_naming_the_parameter(changes, name):
    with pytest.raises(ParamError, match=f"^{name}:"):
        Params.defaults().with_values(changes)


# ------------------------------------------------------------------------------------------------
# the follower's law
# ------------------------------------------------------------------------------------------------
def test_the_follower_commands_the_consensus_law_over_its_fresh_neighbours():
    peers = PeerTable()
    leader_xy, two_xy, own_xy = np.array([1000.0, 1000.0]), np.array([930.0, 780.0]), (780.0, 960.0)
    peers.update(_peer(1, 10.0, leader_xy))
    peers.update(_peer(2, 10.0, two_xy))
    follower = _follower(3, [1, 2])
    out = follower.step(nav=_nav(10.0, own_xy, vel=(5.0, 5.0)), peers=peers, obstacles=_no_obstacles())
    gains = FormationGains()
    eta = {s: slot_offset_xy_m(SLOTS[s], COURSE_45) for s in (2, 3)}
    v_leader = CRUISE_MPS * np.array([math.sin(COURSE_45), math.cos(COURSE_45)])
    expected = consensus_velocity_mps(own_xy_m=own_xy, own_slot_xy_m=eta[3], neighbours_xy_m=[leader_xy, two_xy],
                                      neighbours_slot_xy_m=[(0.0, 0.0), eta[2]], leader_velocity_xy_mps=v_leader,
                                      gain_per_s=gains.consensus_gain_per_s, max_speed_mps=gains.max_speed_mps)
    np.testing.assert_allclose(out.velocity_xy_mps, expected, atol=1e-9)
    assert out.source == FormationSource.CONSENSUS and not out.avoiding
    assert out.slot_error_m == pytest.approx(math.dist(own_xy, leader_xy + eta[3]))
    assert out.setpoint.speed_mps == pytest.approx(float(np.hypot(*expected)))
    assert [e.text for e in out.events] == ["FOLLOW: consensus on 1,2"]


def test_a_turning_leader_swings_the_slot_and_its_rate_is_fed_forward():
    peers, follower = PeerTable(), _follower(2, [1])
    rate = math.radians(0.5)
    course = 0.0
    for k in range(60):  # 12 s of reports at 5 Hz, the leader turning to starboard
        t = 0.2 * k
        course = rate * t
        leader_xy = (100.0 * math.sin(course), 100.0 * math.cos(course))
        peers.update(_peer(1, t, leader_xy, course_rad=course))
        own = np.asarray(leader_xy) + slot_offset_xy_m(SLOTS[2], course)
        out = follower.step(nav=_nav(t, tuple(own), vel=(0.0, CRUISE_MPS)), peers=peers, obstacles=_no_obstacles())
    assert out.slot_error_m == pytest.approx(0.0, abs=1e-6)  # on its slot: the slot's rate alone stays
    v_leader = CRUISE_MPS * np.array([math.sin(course), math.cos(course)])
    np.testing.assert_allclose(out.velocity_xy_mps, v_leader + slot_velocity_xy_mps(SLOTS[2], course, rate),
                               atol=0.02)


def test_turn_rate_estimate_follows_a_steady_turn_and_wraps_at_south():
    est = TurnRateEstimate()
    rate = math.radians(3.0)
    course = math.radians(170.0)
    for k in range(200):
        est = est.update(course_rad=math.remainder(course + rate * 0.2 * k, 2 * math.pi), speed_mps=7.7,
                         time_s=0.2 * k, time_constant_s=2.0)
    assert est.rate_radps == pytest.approx(rate, rel=1e-3)  # across +-180 deg without a jump
    assert est.update(course_rad=0.0, speed_mps=7.7, time_s=est.time_s, time_constant_s=2.0) is est  # not newer
    still = est
    for k in range(1, 100):
        still = still.update(course_rad=1.0 * k, speed_mps=0.1, time_s=est.time_s + 0.2 * k, time_constant_s=2.0)
    assert abs(still.rate_radps) < 1e-3  # a stopped leader's course means nothing: decays to 0


def test_stale_neighbours_fall_back_and_say_so_once_per_change():
    follower = _follower(4, [2])
    peers = PeerTable()
    follower.set_leader_route([(0.0, 0.0), (5000.0, 5000.0)])
    texts = []

    def step(t):
        out = follower.step(nav=_nav(t, (-300.0, -300.0)), peers=peers, obstacles=_no_obstacles())
        texts.extend(e.text for e in out.events)
        return out

    for t in np.arange(0.0, 2.0, 0.1):  # both heard
        peers.update(_peer(1, t, (10.0 * t, 10.0 * t)))
        peers.update(_peer(2, t, (-50.0 + 10.0 * t, -190.0 + 10.0 * t)))
        out = step(t)
    assert out.source == FormationSource.CONSENSUS
    for t in np.arange(2.0, 8.0, 0.1):  # 2 falls silent; the leader is still heard
        peers.update(_peer(1, t, (10.0 * t, 10.0 * t)))
        out = step(t)
    assert out.source == FormationSource.LEADER_ONLY and out.setpoint is not None
    for t in np.arange(8.0, 14.0, 0.1):  # nobody heard: the leader dead-reckoned along its route
        out = step(t)
    assert out.source == FormationSource.ROUTE_DEAD_RECKONING and out.setpoint is not None
    assert texts == ["FOLLOW: consensus on 2", "FOLLOW: neighbours 2 stale: slot from leader",
                     "FOLLOW: all stale: slot from leader's route"]
    follower.set_leader_route([])
    assert step(14.0).setpoint is None  # nothing to steer by: the helm keeps station
    assert texts[-1] == "FOLLOW: all stale, no leader route: holding"


def test_a_follower_that_never_heard_the_leader_holds():
    out = _follower(2, [1]).step(nav=_nav(0.0), peers=PeerTable(), obstacles=_no_obstacles())
    assert out.setpoint is None and out.slot_error_m is None and out.source == FormationSource.NONE


def test_a_close_peer_pushes_the_follower_away():
    peers = PeerTable()
    peers.update(_peer(1, 0.0, (0.0, 0.0)))
    own = tuple(slot_offset_xy_m(SLOTS[2], COURSE_45))
    alone = _follower(2, [1]).step(nav=_nav(0.0, own), peers=peers, obstacles=_no_obstacles())
    peers.update(_peer(3, 0.0, (own[0], own[1] + 80.0)))  # 80 m north of it
    pushed = _follower(2, [1]).step(nav=_nav(0.0, own), peers=peers, obstacles=_no_obstacles())
    assert pushed.velocity_xy_mps[1] < alone.velocity_xy_mps[1] - 1.0  # pushed south


# ------------------------------------------------------------------------------------------------
# the lookout: peers are not obstacles
# ------------------------------------------------------------------------------------------------
def _scan(t_s: float, returns: dict[int, float]) -> SectorScan:
    d = np.full(SECTOR_COUNT, np.inf)
    for sector, r in returns.items():
        d[sector] = r
    return SectorScan(time_s=t_s, distances_m=d, increment_deg=5.0, angle_offset_deg=0.0, max_range_m=200.0,
                      north_aligned=True)


def test_the_lookout_takes_the_peers_hulls_out_of_the_returns():
    lookout = Lookout(chart=CHART, range_m=200.0, peer_mask_m=30.0)
    # an obstacle north (sector 0, 150 m) and a peer's hull east (sector 18, its centre 107.5 m east)
    scan = _scan(5.0, {0: 150.0, 18: 100.0})
    seen = lookout.view(scan, time_s=5.0, own_xy_m=(0.0, 0.0), heading_rad=0.0, peers_xy_m=[(107.5, 0.0)])
    np.testing.assert_allclose(seen.xy_m, [(0.0, 150.0)], atol=1e-9)
    assert seen.scan_fresh and len(seen.returns_xy_m) == 1
    blind = lookout.view(scan, time_s=5.0, own_xy_m=(0.0, 0.0), heading_rad=0.0, peers_xy_m=[])
    assert len(blind) == 2  # without the peer table the hull would be an obstacle
    stale = lookout.view(scan, time_s=6.0, own_xy_m=(0.0, 0.0), heading_rad=0.0, peers_xy_m=[])
    assert len(stale) == 0 and not stale.scan_fresh


def test_the_lookout_adds_the_charts_land_only_near_it():
    land = np.zeros((200, 200), dtype=bool)
    land[100:110, 100:110] = True  # x, y in 0..250 m
    lookout = Lookout(chart=Chart(land=land, cell_m=25.0, origin_xy_m=(-2500.0, -2500.0), geo=GEO),
                      range_m=200.0, peer_mask_m=30.0)
    near = lookout.view(None, time_s=0.0, own_xy_m=(-100.0, 100.0), heading_rad=0.0, peers_xy_m=[])
    assert len(near) == 1 and near.radii_m[0] > 0.0
    assert len(lookout.view(None, time_s=0.0, own_xy_m=(-1500.0, 100.0), heading_rad=0.0, peers_xy_m=[])) == 0


# ------------------------------------------------------------------------------------------------
# the leader: found obstacles, re-planning, pace
# ------------------------------------------------------------------------------------------------
def _leader(**params) -> Leader:
    return Leader(chart=CHART, slots_fwd_stbd_m=SLOTS, tolerance_m=20.0,
                  params=Params.defaults().with_values(params) if params else Params.defaults())


def _returns_of_disc(own, centre, radius, n=9):
    """Points on the near side of a disc, as the sensor sees them."""
    own, centre = np.asarray(own, float), np.asarray(centre, float)
    toward = math.atan2(*(own - centre))
    angles = toward + np.linspace(-0.6, 0.6, n)
    return centre + radius * np.column_stack((np.sin(angles), np.cos(angles)))


def test_the_leader_marks_no_obstacle_on_the_coast_its_chart_shows():
    from autopilot.formation.lookout import Obstacles

    land = np.zeros((100, 100), dtype=bool)
    land[:, 60:] = True  # land east of x = 600 m
    leader = Leader(chart=Chart(land=land, cell_m=10.0), slots_fwd_stbd_m=SLOTS, tolerance_m=20.0,
                    params=Params.defaults())
    nav = _nav(100.0, (450.0, 500.0))
    coast = np.column_stack((np.full(9, 600.0), np.linspace(400.0, 600.0, 9)))  # the sensor sees the coast
    boat = _returns_of_disc(nav.xy_m, (350.0, 650.0), 20.0)  # and a boat in the water
    marks = leader.look(nav=nav, obstacles=Obstacles(returns_xy_m=np.vstack((coast, boat))),
                        route_xy_m=[(450.0, 0.0), (450.0, 990.0)], segment_index=0)
    assert len(marks) == 1 and math.dist(marks[0].centre_xy_m, (350.0, 650.0)) < 25.0


def test_the_leader_replans_only_for_an_obstacle_that_threatens_its_route():
    from autopilot.formation.lookout import Obstacles

    leader = _leader()
    route = [(0.0, 0.0), (0.0, 3000.0)]
    nav = _nav(100.0, (0.0, 800.0))
    aside = Obstacles(returns_xy_m=_returns_of_disc(nav.xy_m, (180.0, 950.0), 40.0))  # edge 140 m off the route
    marks = leader.look(nav=nav, obstacles=aside, route_xy_m=route, segment_index=0)
    assert len(marks) == 1 and not marks[0].threat  # marked, no re-plan
    assert marks[0].text.startswith("OBST ")
    ahead = Obstacles(returns_xy_m=_returns_of_disc(nav.xy_m, (20.0, 1000.0), 50.0))
    marks = leader.look(nav=nav, obstacles=ahead, route_xy_m=route, segment_index=0)
    assert len(marks) == 1 and marks[0].threat
    mark = marks[0]
    assert leader.chart.is_land(mark.centre_xy_m) and not leader.chart.is_land(nav.xy_m)
    assert math.dist(mark.centre_xy_m, (20.0, 1000.0)) < 50.0
    assert mark.radius_m == pytest.approx(mark.radius_m) and mark.radius_m >= 50.0
    assert leader.look(nav=nav, obstacles=ahead, route_xy_m=route, segment_index=0) == ()  # known: once
    parsed = parse_event_text(mark.text)
    assert parsed.kind == EventKind.REPLAN and parsed.t_s == 100.0
    assert parsed.xy_m == pytest.approx(mark.centre_xy_m, abs=0.06)
    never = _leader(RPL_DIST=0.0)
    assert not never.look(nav=nav, obstacles=ahead, route_xy_m=route, segment_index=0)[0].threat


def test_the_leaders_pace_eases_while_followers_are_far():
    assert leader_pace_factor(slot_errors_m=[500.0, 1020.0], pace_per_m=1e-3, min_factor=0.5, tolerance_m=20.0) == 0.5
    assert leader_pace_factor(slot_errors_m=[220.0], pace_per_m=1e-3, min_factor=0.5, tolerance_m=20.0) == \
        pytest.approx(0.8)
    assert leader_pace_factor(slot_errors_m=[5000.0], pace_per_m=0.0, min_factor=0.5) == 1.0
    assert leader_pace_factor(slot_errors_m=[], pace_per_m=1e-3, min_factor=0.5) == 1.0
    peers = PeerTable()
    nav = _nav(0.0, (0.0, 0.0), vel=(0.0, CRUISE_MPS))
    slot2 = slot_offset_xy_m(SLOTS[2], 0.0)
    peers.update(_peer(2, 0.0, (slot2[0], slot2[1] - 520.0), course_rad=0.0))  # 520 m astern of its slot
    assert _leader().cruise_speed_mps(nav=nav, peers=peers) == pytest.approx(CRUISE_MPS)  # FORM_PACE = 0: off
    paced = _leader(FORM_PACE=0.5).cruise_speed_mps(nav=nav, peers=peers)
    assert paced == pytest.approx(CRUISE_MPS * (1.0 - 0.5e-3 * 500.0))


def test_a_replan_keeps_the_route_until_the_new_one_comes():
    helm = Helm(params=Params.defaults(), chart=CHART, home_xy_m=(0.0, 0.0))
    helm.step(_nav(0.0))
    helm.set_mission([(0.0, 2000.0)])
    helm.set_armed(True)
    helm.set_mode(Mode.AUTO)
    first = helm.take_plan_request()
    assert helm.accept_route(first.generation, [(0.0, 0.0), (0.0, 2000.0)])
    helm.step(_nav(1.0, (0.0, 8.0)))
    assert helm.request_replan() and not helm.request_replan()  # one at a time
    request = helm.take_plan_request()
    assert request.purpose == "replan" and request.waypoints_xy_m == ((0.0, 2000.0),)
    assert helm.route_xy_m == ((0.0, 0.0), (0.0, 2000.0))  # still sailed meanwhile
    helm.route_failed(request.generation, "no route")
    assert helm.mode == Mode.AUTO and helm.route_xy_m is not None  # a failed re-plan keeps the route
    assert any("Re-plan failed" in e.text for e in helm.take_events())


# ------------------------------------------------------------------------------------------------
# the route is the leader's only
# ------------------------------------------------------------------------------------------------
def test_a_follower_takes_a_route_only_from_the_leader():
    sent, texts, commits = [], [], []
    server = MissionServer(sysid=3, compid=1, rules=ChartRules(CHART), mission=Mission(), commit=commits.append,
                           home=lambda: home_item(lat_deg=30.0, lon_deg=122.0), accept_from=frozenset({1}),
                           name="Leader route")
    leader, other = Client(addr=("127.0.0.1", 1), sysid=1, compid=1), Client(addr=("127.0.0.1", 2), sysid=2, compid=1)

    def item(seq, xy):
        lat, lon = GEO.to_latlon_deg(*xy)
        return mavlink.MAVLink_mission_item_int_message(3, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                                        0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0)

    def handle(msg, client):
        for out in server.handle(msg, client, 0.0):
            (texts.append(out.text) if isinstance(out, Notice) else sent.append(out.message))

    handle(mavlink.MAVLink_mission_count_message(3, 1, 2, 0), other)
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == mavlink.MAV_MISSION_DENIED
    assert texts[-1] == "Leader route refused from system 2: only 1"
    handle(mavlink.MAVLink_mission_clear_all_message(3, 1, 0), other)
    assert sent[-1].type == mavlink.MAV_MISSION_DENIED
    for msg in (mavlink.MAVLink_mission_count_message(3, 1, 2, 0), item(0, (0.0, 0.0)), item(1, (900.0, 900.0))):
        handle(msg, leader)
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert commits[-1].waypoints_xy_m[0] == pytest.approx((900.0, 900.0), abs=0.05)
    assert texts[-1] == "Leader route accepted: 1 waypoints"


# ------------------------------------------------------------------------------------------------
# the agreed event texts
# ------------------------------------------------------------------------------------------------
def test_formation_events_are_the_agreed_texts_and_fit_statustext():
    cases = [(AvoidanceEntered(t_s=162.25, clearance_m=199.6), EventKind.AVOIDANCE_ENTERED),
             (AvoidanceLeft(t_s=99999.9, duration_s=41.0, virtual_obstacles=1), EventKind.AVOIDANCE_LEFT),
             (VirtualObstacleAdded(t_s=99999.9, xy_m=(-12345.6, -12345.6), side="starboard", reason="balance"),
              EventKind.VIRTUAL_OBSTACLE),
             (MarkedObstacle(centre_xy_m=(-12345.6, 12345.6), radius_m=999.0, t_s=99999.9, threat=True), EventKind.REPLAN)]
    for event, kind in cases:
        assert len(event.text) <= 50, event.text
        parsed = parse_event_text(event.text)
        assert parsed is not None and parsed.kind == kind and parsed.t_s == pytest.approx(event.t_s, abs=0.051)
    assert parse_event_text(cases[2][0].text).xy_m == (-12345.6, -12345.6)


# ------------------------------------------------------------------------------------------------
# closed loops: the vessels' cores with the simulator's vessel model and range sensor (sim.inprocess)
# ------------------------------------------------------------------------------------------------
TRIO = """
name = "trio"
[world]
origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
{obstacles}
[formation]
spacing_m = 200.0
listens_to = {{ 2 = [1], 3 = [1, 2] }}
[[vessels]]
sysid = 1
role = "leader"
xy_m = [0.0, 0.0]
speed_kn = 15.0
course_deg = 0.0
[[vessels]]
sysid = 2
xy_m = [300.0, -500.0]
speed_kn = 15.0
course_deg = 0.0
[[vessels]]
sysid = 3
xy_m = [-500.0, -100.0]
speed_kn = 15.0
course_deg = 0.0
[mission]
waypoints_xy_m = [[0.0, {goal_y}]]
planner = "{planner}"
cruise_speed_kn = 15.0
time_limit_s = 900.0
"""


def test_followers_take_their_slots_in_closed_loop_with_the_vessel_model(write_scenario):
    scenario = load_scenario(write_scenario(TRIO.format(obstacles="", goal_y=3500.0, planner="direct")))
    run = fly(scenario)
    print(run.summary())
    assert run.completed and not run.collisions
    assert run.converged_s is not None and run.converged_s < 7 * 60  # 2 listens to 1, 3 to 1 and 2
    assert max(run.final_errors_m().values()) < scenario.formation.tolerance_m
    assert run.min_vessel_separation_m > PeerRepulsionParams().safety_distance_m
    assert run.texts(2, "FOLLOW") == [(0.0, "FOLLOW: consensus on 1")]


def test_the_leader_replans_around_an_obstacle_on_its_route(write_scenario):
    obstacle = "[[obstacles]]\nxy_m = [0.0, 1500.0]\ncollision_radius_m = 50.0"
    scenario = load_scenario(write_scenario(TRIO.format(obstacles=obstacle, goal_y=3000.0, planner="fms")))
    run = fly(scenario)
    print(run.summary())
    assert run.completed and not run.collisions
    replans = run.texts(1, "REPLAN")
    assert len(replans) == 1 and replans[0][0] < (1500.0 - 50.0 - 150.0) / CRUISE_MPS  # seen well ahead
    assert len(run.routes) == 2  # planned, then re-planned; the followers were given both
    second = np.asarray(run.routes[1][1])
    assert distance_to_polyline_m((0.0, 1500.0), second) > 50.0 + 100.0  # round it, well clear
    leader = run.tracks[1]
    assert (np.hypot(*(leader.xy_m - (0.0, 1500.0)).T) - 50.0).min() > 100.0
    assert second[1, 1] > second[0, 1]  # from where it was, on: not back the way it came
    assert run.min_vessel_separation_m > PeerRepulsionParams().safety_distance_m
    assert run.converged_s is not None
