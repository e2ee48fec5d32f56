"""The vessel core without sockets: messages (encoded and decoded as MAVLink bytes, as on the
wire) and times go in, what to send comes out. The mission protocol's retries and the
failsafes run on a fake clock; the leader's route goes to a follower core in memory."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import encode_hil_state
from autopilot.mavlink.mission_server import ITEM_TIMEOUT_S, MAX_RETRIES
from autopilot.mavlink.modes import Mode
from autopilot.scenario import load_scenario
from autopilot.vessel.core import CoreOutput, Link, PeerId, To, VesselCore
from autopilot.vessel.persist import MemoryStore
from autopilot.vessel.params import PARAM_TABLE
from autopilot.vessel.backoff import Backoff
from autopilot.vessel.route_delivery import ROUTE_RETRIES, ROUTE_TIMEOUT_S
from autopilot.vessel.streams import PEER_PERIOD_S, STREAM_PERIODS_S
from vessel_harness import GCS_COMPID, GCS_SYSID, ORIGIN, latlon_e7, write_chart_scenario

GCS_ADDR = ("127.0.0.1", 14550)
SIM_ADDR = ("127.0.0.1", 14560)
PEER_ADDR = {1: ("127.0.0.1", 14601), 2: ("127.0.0.1", 14602)}
LEADER, FOLLOWER = 1, 2


def wire(msg: mavlink.MAVLink_message, *, src: int, comp: int = 1) -> mavlink.MAVLink_message:
    """``msg`` as it arrives: packed by system ``src`` and parsed again."""
    data = msg.pack(mavlink.MAVLink(None, srcSystem=src, srcComponent=comp))
    [decoded] = mavlink.MAVLink(None).parse_buffer(data)
    return decoded


def gcs(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    return wire(msg, src=GCS_SYSID, comp=GCS_COMPID)


def hil(time_s: float, xy_m=(-500.0, -500.0), *, yaw_rate_radps: float = 0.0) -> mavlink.MAVLink_message:
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    msg = encode_hil_state(mav, time_s=time_s, xy_m=xy_m, heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                           yaw_rate_radps=yaw_rate_radps, water_speed_mps=1.0, geo=ORIGIN)
    return wire(msg, src=250)


def command(cmd: int, *params: float, target: int = LEADER) -> mavlink.MAVLink_message:
    p = list(params) + [0.0] * (7 - len(params))
    return gcs(mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p))


def types(out: CoreOutput) -> list[str]:
    return [t.message.get_type() for t in out.transmits]


def texts(out: CoreOutput) -> list[str]:
    """The STATUSTEXTs, chunks (MAVLink 2's ``id``, ``chunk_seq``) put together."""
    out_texts: list[str] = []
    for t in out.transmits:
        msg = t.message
        if msg.get_type() == "STATUSTEXT":
            if msg.id != 0 and msg.chunk_seq > 0:
                out_texts[-1] += msg.text
            else:
                out_texts.append(msg.text)
    return out_texts


def ack(out: CoreOutput, cmd: int) -> int:
    [result] = [t.message.result for t in out.transmits
                if t.message.get_type() == "COMMAND_ACK" and t.message.command == cmd]
    return result


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("core"), "[params]\nFS_GCS_ACTION = 1\n"))


def make(scenario, sysid: int = LEADER, store: MemoryStore | None = None) -> VesselCore:
    core = VesselCore(scenario=scenario, sysid=sysid, store=store or MemoryStore(), ground_stations=(GCS_ADDR,))
    core.start(0.0)
    return core


def upload_mission(core: VesselCore, waypoints_xy_m, *, now: float) -> CoreOutput:
    """The ground station's upload (home, then the waypoints); the last output (the ACK's)."""
    items = [(0.0, 0.0)] + list(waypoints_xy_m)
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(core.sysid, 1, len(items), 0)),
                       GCS_ADDR, now)
    while (requests := [t.message for t in out.transmits if t.message.get_type() == "MISSION_REQUEST_INT"]):
        lat, lon = latlon_e7(*items[requests[0].seq])
        item = mavlink.MAVLink_mission_item_int_message(core.sysid, 1, requests[0].seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                        16, 0, 1, 0, 0, 0, 0, lat, lon, 0.0)
        out = core.receive(Link.GCS, gcs(item), GCS_ADDR, now)
    return out


# ------------------------------------------------------------------------------------------------
# the simulator link
# ------------------------------------------------------------------------------------------------
def test_each_hil_state_gets_one_answer_first_with_its_time(scenario):
    core = make(scenario)
    out = core.receive(Link.SIM, hil(12.5), SIM_ADDR, 0.3)
    first = out.transmits[0]
    assert (first.link, first.to, first.message.get_type()) == (Link.SIM, To.SIMULATOR, "HIL_ACTUATOR_CONTROLS")
    assert first.message.time_usec == 12_500_000
    assert types(out).count("HIL_ACTUATOR_CONTROLS") == 1
    assert core.nav is not None and core.nav.time_s == pytest.approx(12.5)
    assert core.vessel_time_s(0.3) == pytest.approx(12.5)  # the simulator's clock while it runs
    # the first state: every stream is due on the simulation clock; the peer stream to the fleet
    gcs_types = [t.message.get_type() for t in out.transmits if t.to is To.GROUND_STATIONS]
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "SYS_STATUS"} <= set(gcs_types)
    # (and the leader's formation shape, FORM_SCL and FORM_COL: autopilot.vessel.shape_link)
    assert [t.message.get_type() for t in out.transmits if t.to is To.FLEET] == ["GLOBAL_POSITION_INT",
                                                                                 "NAMED_VALUE_FLOAT",
                                                                                 "NAMED_VALUE_FLOAT"]
    # the next state 0.1 s later: GLOBAL_POSITION_INT not due yet (5 Hz), the answer still first
    out = core.receive(Link.SIM, hil(12.6), SIM_ADDR, 0.31)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS" and out.transmits[0].message.time_usec == 12_600_000
    assert "GLOBAL_POSITION_INT" not in types(out)


@pytest.mark.parametrize("step_s", [0.2, 0.1])
def test_every_stream_keeps_its_rate_on_the_simulators_step_grid(scenario, step_s):
    """1000 consecutive states at t_k = k * step_s (the simulator's grid, stamped in whole
    microseconds): the 5 Hz peer state goes out every 0.2 s exactly (never a skipped step, which
    float deadlines t + 0.2 made a rounding error late), as does every ground stream whose period
    is a multiple of the step."""
    core = make(scenario)
    n = 1000
    sent: dict[tuple[str, str], list[int]] = {}
    for k in range(n):
        out = core.receive(Link.SIM, hil(k * step_s), SIM_ADDR, 0.1 + k * step_s)
        for t in out.transmits:
            if t.link is not Link.SIM:
                sent.setdefault((t.link.name, t.message.get_type()), []).append(k)
    for (link, name), period_s in [(("PEER", "GLOBAL_POSITION_INT"), PEER_PERIOD_S),
                                   *((("GCS", name), p) for name, p in STREAM_PERIODS_S.items()
                                     if name != "SLOT_ERR")]:  # (SLOT_ERR: a follower in FOLLOW only)
        every = round(period_s / step_s)
        if abs(every * step_s - period_s) > 1e-9:
            continue  # (a period off the step grid alternates between the steps either side)
        steps = sent[(link, name)]
        assert len(steps) == len(range(0, n, every)), (link, name)
        assert {b - a for a, b in zip(steps, steps[1:])} == {every}, (link, name)


def test_an_invalid_state_is_counted_and_answered_neutral(scenario):
    core = make(scenario)
    out = core.receive(Link.SIM, hil(1.0, yaw_rate_radps=math.nan), SIM_ADDR, 0.1)
    assert types(out) == ["HIL_ACTUATOR_CONTROLS"]
    assert out.transmits[0].message.time_usec == 1_000_000 and not any(out.transmits[0].message.controls)
    assert core.invalid_states == 1 and core.nav is None


# ------------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------------
def test_arm_mode_and_mission_start_are_acknowledged(scenario):
    core = make(scenario)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, 0.1)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_FAILED
    assert "PreArm: no position (no simulator state)" in texts(out) and not core.helm.armed
    core.receive(Link.SIM, hil(1.0), SIM_ADDR, 0.2)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, 0.3)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED and core.helm.armed
    assert out.transmits[-1].to == GCS_ADDR  # the ACK to the sender, after the "Armed" text and heartbeat
    assert texts(out) == ["Armed"]

    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, mode, Mode.GUIDED), GCS_ADDR, 0.4)
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED and core.helm.mode == Mode.GUIDED
    heartbeats = [t for t in out.transmits if t.message.get_type() == "HEARTBEAT"]
    assert {t.to for t in heartbeats} == {To.GROUND_STATIONS, To.SIMULATOR}
    assert all(t.message.custom_mode == Mode.GUIDED for t in heartbeats)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, 0, Mode.HOLD), GCS_ADDR, 0.5)
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_UNSUPPORTED
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, mode, 1), GCS_ADDR, 0.5)  # ACRO
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_DENIED
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_set_mode_message(LEADER, mode, Mode.HOLD)), GCS_ADDR, 0.5)
    assert ack(out, mavlink.MAVLINK_MSG_ID_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED and core.helm.mode == Mode.HOLD

    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, 0.6)
    assert ack(out, mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_DENIED
    assert texts(out) == ["Mission start refused: no mission"]
    out = upload_mission(core, [(-500.0, 500.0)], now=0.7)
    acks = [t for t in out.transmits if t.message.get_type() == "MISSION_ACK"]
    assert [(t.message.type, t.to) for t in acks] == [(mavlink.MAV_MISSION_ACCEPTED, GCS_ADDR)]
    assert core.helm.waypoints_xy_m[0] == pytest.approx((-500.0, 500.0), abs=0.05)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, 0.8)
    assert ack(out, mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED and core.helm.mode == Mode.AUTO
    [job] = out.plan_jobs
    assert "Planning DIRECT route to 1 waypoints" in texts(out)
    out = core.plan_finished(job, route=job.run(), error=None, now=1.5)
    # the simulator runs: the route takes effect at the next state (the same step in every run)
    assert out.transmits == []
    out = core.receive(Link.SIM, hil(1.1), SIM_ADDR, 1.6)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS"
    assert texts(out)[0] == "Route planned: 2 points in 0.7 s"
    # the leader announces the route's version to the fleet, then sends it to the follower
    assert [(t.link, t.to, t.message.get_type()) for t in out.transmits if t.link is Link.PEER] == [
        (Link.PEER, To.FLEET, "NAMED_VALUE_INT"), (Link.PEER, PeerId(FOLLOWER), "MISSION_COUNT")]


def test_requested_messages_follow_the_ack(scenario):
    core = make(scenario)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242), GCS_ADDR, 0.1)
    assert types(out) == ["COMMAND_ACK", "HOME_POSITION"] and {t.to for t in out.transmits} == {GCS_ADDR}
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_REQUEST_MESSAGE, 33), GCS_ADDR, 0.2)
    assert ack(out, mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_DENIED  # no position yet
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), GCS_ADDR, 0.3)
    assert types(out) == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, target=7), GCS_ADDR, 0.4)
    assert out.transmits == []  # for another vessel


# ------------------------------------------------------------------------------------------------
# the mission protocol on a fake clock
# ------------------------------------------------------------------------------------------------
def run_timers(core: VesselCore, until_s: float) -> list[tuple[float, CoreOutput]]:
    """Call handle_timer at every next_timer() up to ``until_s``; (time, output) of each."""
    outs = []
    while (t := core.next_timer()) is not None and t <= until_s:
        outs.append((t, core.handle_timer(t)))
    return outs


def test_a_silent_upload_is_re_requested_then_cancelled(scenario):
    core = make(scenario)
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(LEADER, 1, 3, 0)), GCS_ADDR, 10.0)
    assert [(t.message.get_type(), t.message.seq, t.to) for t in out.transmits] == [("MISSION_REQUEST_INT", 0, GCS_ADDR)]
    requests, cancels = [], []
    for t, out in run_timers(core, 30.0):
        for tx in out.transmits:
            if tx.message.get_type() == "MISSION_REQUEST_INT":
                requests.append((t, tx.message.seq))
            elif tx.message.get_type() == "MISSION_ACK":
                cancels.append((t, tx.message.type, tx.to))
        if any("upload timed out" in text for text in texts(out)):
            assert t == pytest.approx(10.0 + (MAX_RETRIES + 1) * ITEM_TIMEOUT_S)
    assert requests == [(pytest.approx(10.0 + k * ITEM_TIMEOUT_S), 0) for k in range(1, MAX_RETRIES + 1)]
    assert cancels == [(pytest.approx(10.0 + (MAX_RETRIES + 1) * ITEM_TIMEOUT_S),
                        mavlink.MAV_MISSION_OPERATION_CANCELLED, GCS_ADDR)]
    assert core.missions.mission.count == 0 and core.missions.next_timer() is None


def test_a_mission_that_cannot_be_saved_is_refused(scenario):
    store = MemoryStore()
    core = make(scenario, store=store)
    store.fail_saves = True
    out = upload_mission(core, [(-500.0, 500.0)], now=1.0)
    assert [t.message.type for t in out.transmits if t.message.get_type() == "MISSION_ACK"] == [mavlink.MAV_MISSION_ERROR]
    assert core.helm.waypoints_xy_m == () and store.mission is None


def test_the_stored_mission_is_flown_after_a_restart_and_a_damaged_one_dropped(scenario):
    store = MemoryStore()
    upload_mission(make(scenario, store=store), [(-500.0, 500.0)], now=1.0)
    assert make(scenario, store=store).helm.waypoints_xy_m[0] == pytest.approx((-500.0, 500.0), abs=0.05)
    store.mission = [{"seq": "nonsense"}]
    core = VesselCore(scenario=scenario, sysid=LEADER, store=store)
    assert core.helm.waypoints_xy_m == ()
    assert any(text.startswith("Stored mission unreadable") for text in texts(core.start(0.0)))


# ------------------------------------------------------------------------------------------------
# failsafes by time
# ------------------------------------------------------------------------------------------------
def test_a_silent_simulator_gives_neutral_controls_and_a_warning(scenario):
    core = make(scenario)
    timeout_s = core.params["SIM_TIMEOUT_S"]
    core.receive(Link.SIM, hil(40.0), SIM_ADDR, 1.0)
    assert core.failsafes.sim_live(1.0 + timeout_s - 0.01)
    assert not any("Failsafe" in text for _, out in run_timers(core, 1.0 + timeout_s - 0.01) for text in texts(out))
    assert core.next_timer() == pytest.approx(1.0 + timeout_s)
    out = core.handle_timer(1.0 + timeout_s)
    neutral = [t for t in out.transmits if t.message.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert [(t.to, t.message.time_usec, any(t.message.controls)) for t in neutral] == [(To.SIMULATOR, 40_000_000, False)]
    assert texts(out) == [f"Failsafe: no simulator state for {timeout_s:g} s: neutral controls"]
    assert core.vessel_time_s(1.0 + timeout_s) == pytest.approx(1.0 + timeout_s)  # the host's clock now
    # telemetry goes on, on the host's clock, and says the vehicle is in failsafe
    outs = run_timers(core, 1.0 + timeout_s + 1.0)
    heartbeats = [t.message for _, o in outs for t in o.transmits
                  if t.message.get_type() == "HEARTBEAT" and t.to is To.GROUND_STATIONS]
    assert heartbeats and all(h.system_status == mavlink.MAV_STATE_CRITICAL for h in heartbeats)
    out = core.receive(Link.SIM, hil(40.1), SIM_ADDR, 10.0)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS" and "Simulator state regained" in texts(out)


def test_a_silent_ground_station_puts_the_vessel_in_hold(scenario):
    core = make(scenario)
    assert core.params["FS_GCS_ACTION"] == 1
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, mode, Mode.GUIDED), GCS_ADDR, 2.0)
    timeout_s = core.params["GCS_TIMEOUT_S"]
    lost = [(t, out) for t, out in run_timers(core, 2.0 + timeout_s + 1.0) if texts(out)]
    [(t, out)] = lost
    assert t == pytest.approx(2.0 + timeout_s) and core.helm.mode == Mode.HOLD
    assert texts(out) == ["Failsafe: ground station lost: HOLD"]
    heartbeats = [m.message for m in out.transmits if m.message.get_type() == "HEARTBEAT"]
    assert heartbeats and all(h.custom_mode == Mode.HOLD for h in heartbeats)
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), GCS_ADDR, 20.0)
    assert texts(out) == ["Ground station regained"]


def test_a_ground_station_heard_is_streamed_to_until_its_address_expires(scenario):
    core = make(scenario)
    other = ("127.0.0.1", 40001)
    core.receive(Link.GCS, gcs(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), other, 1.0)
    assert core.ground_stations.addresses == sorted([GCS_ADDR, other])
    run_timers(core, 1.0 + core.ground_stations.ttl_s + 0.5)
    assert core.ground_stations.addresses == [GCS_ADDR]


# ------------------------------------------------------------------------------------------------
# parameters
# ------------------------------------------------------------------------------------------------
def test_param_set_in_range_is_saved_and_broadcast_out_of_range_refused(scenario):
    store = MemoryStore()
    core = make(scenario, store=store)
    old = core.params["CRUISE_SPEED"]

    def param_set(value, name="CRUISE_SPEED"):
        return core.receive(Link.GCS, gcs(mavlink.MAVLink_param_set_message(
            LEADER, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)), GCS_ADDR, 1.0)

    out = param_set(50.0)
    assert [(t.message.param_id, t.message.param_value, t.to) for t in out.transmits
            if t.message.get_type() == "PARAM_VALUE"] == [("CRUISE_SPEED", pytest.approx(old), GCS_ADDR)]
    assert texts(out)[0].startswith("PARAM_SET refused") and store.params == {}
    out = param_set(5.0)
    assert [(t.message.param_value, t.to) for t in out.transmits] == [(5.0, To.GROUND_STATIONS)]
    assert core.params["CRUISE_SPEED"] == 5.0 and core.helm.params["CRUISE_SPEED"] == 5.0
    assert store.params == {"CRUISE_SPEED": 5.0}
    assert texts(param_set(1.0, "NO_SUCH")) == ["PARAM_SET NO_SUCH: no such parameter"]
    store.fail_saves = True
    out = param_set(6.0)
    assert texts(out) == ["PARAM_SET CRUISE_SPEED: not saved (No space left on device)"]
    assert core.params["CRUISE_SPEED"] == 5.0
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_param_request_list_message(LEADER, 1)), GCS_ADDR, 2.0)
    assert [t.message.param_id for t in out.transmits] == [p.name for p in PARAM_TABLE]
    # after a restart the stored value is in force
    assert make(scenario, store=store).params["CRUISE_SPEED"] == 5.0


# ------------------------------------------------------------------------------------------------
# the leader's route to the followers, two cores in memory
# ------------------------------------------------------------------------------------------------
class Fleet:
    """A leader and a follower core; peer transmits delivered between them over the wire
    (``drop``: the follower hears nothing)."""

    def __init__(self, scenario) -> None:
        self.cores = {LEADER: make(scenario, LEADER), FOLLOWER: make(scenario, FOLLOWER)}
        self.drop = False
        self.log: list[tuple[int, float, CoreOutput]] = []

    def deliver(self, sysid: int, out: CoreOutput, now: float) -> None:
        pending = [(sysid, out)]
        while pending:
            src, out = pending.pop(0)
            self.log.append((src, now, out))
            for t in out.transmits:
                if t.link is not Link.PEER or t.to is To.FLEET:
                    continue
                # the leader sends to PeerId(follower); the follower replies to the address heard
                dst = t.to.sysid if isinstance(t.to, PeerId) else {a: s for s, a in PEER_ADDR.items()}[t.to]
                assert dst in self.cores
                if self.drop and dst == FOLLOWER:
                    continue
                msg = wire(t.message, src=src)
                pending.append((dst, self.cores[dst].receive(Link.PEER, msg, PEER_ADDR[src], now)))

    def start_leader(self) -> list[tuple[float, float]]:
        leader = self.cores[LEADER]
        upload_mission(leader, [(-500.0, 500.0)], now=1.0)
        [job] = leader.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, 1.0).plan_jobs
        route = job.run()
        self.deliver(LEADER, leader.plan_finished(job, route=route, error=None, now=1.0), 1.0)
        return route

    def run_leader_timers(self, until_s: float) -> None:
        leader = self.cores[LEADER]
        while (t := leader.next_timer()) is not None and t <= until_s:
            self.deliver(LEADER, leader.handle_timer(t), t)

    def peer_sends(self, sysid: int, mtype: str) -> list[float]:
        return [now for src, now, out in self.log if src == sysid
                for t in out.transmits if t.link is Link.PEER and t.message.get_type() == mtype]

    def texts(self, sysid: int) -> list[str]:
        return [text for src, _, out in self.log if src == sysid for text in texts(out)]


def test_the_follower_gets_the_leaders_route(scenario):
    fleet = Fleet(scenario)
    route = fleet.start_leader()
    follower = fleet.cores[FOLLOWER]
    got = follower.pilot.follower.leader_route_xy_m
    assert len(got) == len(route) >= 2
    assert [c for xy in got for c in xy] == pytest.approx([c for xy in route for c in xy], abs=0.05)
    assert fleet.cores[LEADER].route_delivery.delivered(FOLLOWER) == 1
    assert f"Leader route accepted: {len(route)} waypoints" in fleet.texts(FOLLOWER)
    assert any(line == f"route 1 ({len(route)} points) delivered to 2"
               for _, _, out in fleet.log for line in out.log_lines)
    assert follower.helm.waypoints_xy_m == ()  # the leader's route, not the follower's mission


def test_a_follower_that_never_answers_gets_the_route_again_with_exponential_backoff(scenario):
    fleet = Fleet(scenario)
    fleet.drop = True
    fleet.start_leader()
    base_s = Backoff().base_s  # the defaults of RTE_RETRY_S and RTE_RETRY_MAX_S
    attempt_s = (ROUTE_RETRIES + 1) * ROUTE_TIMEOUT_S  # one push, until it is given up
    starts = [1.0]
    for k in range(2):  # the next push after base, then 2 * base
        starts.append(starts[-1] + attempt_s + base_s * 2 ** k)
    fleet.run_leader_timers(starts[-1] + attempt_s - 0.1)
    counts = fleet.peer_sends(LEADER, "MISSION_COUNT")
    assert counts == pytest.approx([s + k * ROUTE_TIMEOUT_S for s in starts for k in range(ROUTE_RETRIES + 1)])
    assert fleet.peer_sends(LEADER, "MISSION_ACK") == pytest.approx([s + attempt_s for s in starts[:-1]])
    # one warning for the version, however often it fails
    assert [t for t in fleet.texts(LEADER) if t.startswith("Route not")] == ["Route not delivered to 2: no answer"]
    fleet.drop = False
    fleet.run_leader_timers(starts[-1] + attempt_s + 4 * base_s + 0.1)
    assert fleet.cores[LEADER].route_delivery.delivered(FOLLOWER) == 1
    assert len(fleet.cores[FOLLOWER].pilot.follower.leader_route_xy_m) >= 2


def test_the_backoff_doubles_from_its_base_to_its_cap():
    backoff = Backoff(base_s=2.0, max_s=30.0)
    assert [backoff.delay_s(n) for n in range(1, 7)] == [2.0, 4.0, 8.0, 16.0, 30.0, 30.0]
    assert backoff.delay_s(10_000) == 30.0
    with pytest.raises(ValueError):
        Backoff(base_s=40.0, max_s=30.0)


def test_a_refused_route_is_reported_once_and_not_retried(scenario):
    fleet = Fleet(scenario)
    fleet.drop = True
    fleet.start_leader()
    leader = fleet.cores[LEADER]
    refusal = wire(mavlink.MAVLink_mission_ack_message(LEADER, 1, mavlink.MAV_MISSION_DENIED, 0), src=FOLLOWER)
    out = leader.receive(Link.PEER, refusal, PEER_ADDR[FOLLOWER], 1.2)
    assert texts(out) == ["Route not delivered to 2: MAV_MISSION_DENIED"]
    assert leader.route_delivery.followers[FOLLOWER].retry_at_s is None  # no push: only the announcements
    fleet.run_leader_timers(30.0)
    assert fleet.peer_sends(LEADER, "MISSION_COUNT") == [1.0]
    assert fleet.peer_sends(LEADER, "NAMED_VALUE_INT") == pytest.approx([1.0 + k for k in range(30)])


def test_a_route_from_anyone_but_the_leader_is_denied(scenario):
    core = make(scenario, FOLLOWER)
    out = core.receive(Link.PEER, wire(mavlink.MAVLink_mission_count_message(FOLLOWER, 1, 2, 0), src=3),
                       ("127.0.0.1", 14603), 1.0)
    [reply] = [t for t in out.transmits if t.link is Link.PEER]
    assert (reply.to, reply.message.type) == (("127.0.0.1", 14603), mavlink.MAV_MISSION_DENIED)  # to who spoke


# ------------------------------------------------------------------------------------------------
# next_timer() says when handle_timer has work
# ------------------------------------------------------------------------------------------------
EVENTS = st.sampled_from(["hil", "gcs", "mission_count", "nothing"])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(min_value=0.0, max_value=4.0), EVENTS), max_size=25))
def test_next_timer_is_when_handle_timer_has_work(scenario, steps):
    core = make(scenario)
    now, sim_s = 0.0, 100.0
    for dt, event in steps:
        target = now + dt
        while (t := core.next_timer()) is not None and t <= target:
            probe = now + 0.5 * (t - now)
            if now < probe < t:  # nothing to do before the timer
                assert core.handle_timer(probe).transmits == []
            now = max(now, t)
            core.handle_timer(now)
            assert core.next_timer() > now  # the work at ``now`` was done: no timer stays due
        now = target
        if event == "hil":
            sim_s += 0.1
            core.receive(Link.SIM, hil(sim_s), SIM_ADDR, now)
        elif event == "gcs":
            core.receive(Link.GCS, gcs(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), GCS_ADDR, now)
        elif event == "mission_count":
            core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(LEADER, 1, 2, 0)), GCS_ADDR, now)


# ------------------------------------------------------------------------------------------------
# reproducible lockstep: repeats, the plan hold, the vessel's clock
# ------------------------------------------------------------------------------------------------
def controls_of(out: CoreOutput) -> list[mavlink.MAVLink_message]:
    return [t.message for t in out.transmits if t.message.get_type() == "HIL_ACTUATOR_CONTROLS"]


def test_a_repeated_state_gets_the_same_answer_and_nothing_else(scenario):
    core = make(scenario)
    first = core.receive(Link.SIM, hil(12.5), SIM_ADDR, 0.3)
    assert any(t.to is To.FLEET for t in first.transmits)
    again = core.receive(Link.SIM, hil(12.5, xy_m=(-400.0, -400.0)), SIM_ADDR, 0.8)  # the hold's re-sent frame
    [answer] = again.transmits
    assert (answer.link, answer.to) == (Link.SIM, To.SIMULATOR)
    assert answer.message is controls_of(first)[0]
    assert core.nav.xy_m == pytest.approx((-500.0, -500.0), abs=0.5)  # no pilot step on the repeat


def leader_planning(scenario) -> tuple[VesselCore, object]:
    """A leader with simulator state at t = 10 s that has just been told MISSION_START: its plan job."""
    core = make(scenario)
    core.receive(Link.SIM, hil(10.0), SIM_ADDR, 0.1)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, 0.1)
    upload_mission(core, [(-500.0, 500.0)], now=0.1)
    [job] = core.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, 0.1).plan_jobs
    return core, job


def test_a_state_that_comes_while_planning_is_held_then_answered_by_plan_finished(scenario):
    from autopilot.mavlink.hil import HIL_ACTUATOR_CONTROLS_FLAG_HOLD, HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP
    from autopilot.vessel.lockstep_answers import HOLD_NOTICE_PERIOD_S

    core, job = leader_planning(scenario)
    out = core.receive(Link.SIM, hil(10.1), SIM_ADDR, 0.2)
    [notice] = out.transmits  # the hold notice only: no pilot step, no telemetry, no peer state
    assert (notice.to, notice.message.time_usec, notice.message.flags) == (
        To.SIMULATOR, 10_100_000, HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP | HIL_ACTUATOR_CONTROLS_FLAG_HOLD)
    assert core.next_timer() == pytest.approx(0.2 + HOLD_NOTICE_PERIOD_S)
    # planning takes 4 s of host time (within GCS_TIMEOUT_S): a notice every HOLD_NOTICE_PERIOD_S,
    # and the simulator, which waits for us, still counts as live
    notices = [t for now, o in run_timers(core, 4.2) for t in o.transmits
               if t.message.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert len(notices) == pytest.approx(4.0 / HOLD_NOTICE_PERIOD_S, abs=1)
    assert all(t.message.time_usec == 10_100_000 and t.message.flags & HIL_ACTUATOR_CONTROLS_FLAG_HOLD
               for t in notices)
    assert core.failsafes.sim_live(4.2) and not core.failsafes.sim_lost
    out = core.plan_finished(job, route=job.run(), error=None, now=4.2)
    first = controls_of(out)[0]
    assert (first.time_usec, first.flags) == (10_100_000, 0)  # the held state's answer
    assert "Route planned: 2 points in 4.1 s" in texts(out)
    assert [t.message.get_type() for t in out.transmits if t.link is Link.PEER] == ["NAMED_VALUE_INT", "MISSION_COUNT"]
    assert core.nav.time_s == pytest.approx(10.1) and core.next_timer() > 4.2


def test_route_retries_run_on_the_vessels_clock_not_the_hosts(scenario):
    core, job = leader_planning(scenario)
    assert core.plan_finished(job, route=job.run(), error=None, now=0.15).transmits == []
    # the follower never answers; the simulator runs 10x faster than the host's clock
    counts: list[float] = []
    for k in range(1, 200):
        sim_s, host_s = 10.0 + 0.1 * k, 0.1 + 0.01 * k
        for _, out in run_timers(core, host_s):
            assert "MISSION_COUNT" not in types(out)  # never from the host's clock
        out = core.receive(Link.SIM, hil(round(sim_s, 6)), SIM_ADDR, host_s)
        counts += [sim_s] * types(out).count("MISSION_COUNT")
    first_try = [10.1 + k * ROUTE_TIMEOUT_S for k in range(ROUTE_RETRIES + 1)]
    given_up_s = 10.1 + (ROUTE_RETRIES + 1) * ROUTE_TIMEOUT_S
    retry_s = Backoff().base_s  # the first push after a failure: RTE_RETRY_S
    second_try = [given_up_s + retry_s + k * ROUTE_TIMEOUT_S for k in range(ROUTE_RETRIES + 1)
                  if given_up_s + retry_s + k * ROUTE_TIMEOUT_S < 29.95]
    assert counts == pytest.approx(first_try + second_try, abs=0.11)
