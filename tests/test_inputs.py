"""Every input checked at its source (issue 11): the simulator link, the peer table, the ground
stations' list, the mission upload lock, NaN in mission items, commands from strangers, bounded
scenarios and state files. Each probe of the issue is a test here, on the vessel core (no
sockets, a fake clock) or on the pure checks."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.peers import JUMP_SLACK_M, PeerState, PeerTable
from autopilot.mavlink.hil import encode_hil_state
from autopilot.mavlink.mission_server import ITEM_TIMEOUT_S
from autopilot.mavlink.modes import Mode
from autopilot.scenario import ScenarioError, load_scenario
from autopilot.scenario_limits import MAX_CHART_CELLS, grid_problem
from autopilot.vessel.core import Link, VesselCore
from autopilot.vessel.persist import StateDir
from autopilot.vessel.sim_link import Drop, SimLinkGate, SimLinkLimits, time_verdict
from autopilot.vessel.streams import MAX_HEARD_GROUND_STATIONS, GroundStations
from test_vessel_core import (GCS_ADDR, LEADER, SIM_ADDR, ack, command, gcs, hil, make, texts, types,
                              upload_mission, wire)
from vessel_harness import ORIGIN, latlon_e7, write_chart_scenario

ELSEWHERE = ("127.0.0.1", 40404)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("inputs")))


def flying_leader(scenario) -> tuple[VesselCore, float]:
    """A leader in AUTO towards (-500, 500) from (-500, -500), on simulator time 0..1 s."""
    core = make(scenario)
    now = 0.0
    for k in range(10):
        now = 0.1 * k
        core.receive(Link.SIM, hil(0.1 * k), SIM_ADDR, now)
    upload_mission(core, [(-500.0, 500.0)], now=now)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, now)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, now)
    [job] = out.plan_jobs
    core.plan_finished(job, route=job.run(), error=None, now=now)
    assert core.helm.mode == Mode.AUTO
    return core, now


# ------------------------------------------------------------------------------------------------
# 1. the simulator link
# ------------------------------------------------------------------------------------------------
def test_a_forged_state_from_another_port_does_not_complete_the_mission(scenario):
    core, now = flying_leader(scenario)
    out = core.receive(Link.SIM, hil(1.0, xy_m=(-500.0, 500.0)), ELSEWHERE, now + 0.1)  # "at the goal"
    assert "HIL_ACTUATOR_CONTROLS" not in types(out)
    assert not core.helm.mission_complete and core.helm.mode == Mode.AUTO
    assert core.sim_link.dropped[Drop.ADDRESS] == 1
    assert any("Simulator link: dropped a frame from an address other than" in t for t in texts(out))
    out = core.receive(Link.SIM, hil(1.1, xy_m=(-500.0, 500.0)), ELSEWHERE, now + 0.2)
    assert core.sim_link.dropped[Drop.ADDRESS] == 2 and texts(out) == []  # said once
    # the simulator's own frames go on
    out = core.receive(Link.SIM, hil(1.0), SIM_ADDR, now + 0.3)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS" and not core.helm.mission_complete


def test_a_state_from_another_system_or_component_is_dropped(scenario):
    core = make(scenario)
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    msg = encode_hil_state(mav, time_s=1.0, xy_m=(-500.0, -500.0), heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                           yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN)
    for src, comp in ((4, 1), (250, 2), (255, 190)):
        assert "HIL_ACTUATOR_CONTROLS" not in types(core.receive(Link.SIM, wire(msg, src=src, comp=comp), SIM_ADDR, 0.1))
    assert core.nav is None and core.sim_link.dropped[Drop.IDENTITY] == 3


def test_far_future_stamps_are_dropped_and_do_not_poison_the_clock(scenario):
    core, now = flying_leader(scenario)
    for k in range(10):  # the probe: ten frames stamped far in the future, from any port
        out = core.receive(Link.SIM, hil(1e7), ELSEWHERE, now + 0.01 * k)
        assert "HIL_ACTUATOR_CONTROLS" not in types(out)
    assert core.sim_link.dropped[Drop.ADDRESS] == 10
    out = core.receive(Link.SIM, hil(1e7), SIM_ADDR, now + 0.15)  # even from the simulator's port
    assert "HIL_ACTUATOR_CONTROLS" not in types(out) and core.sim_link.dropped[Drop.FUTURE] == 1
    assert any("stamped in the future" in t for t in texts(out))
    assert core.nav.time_s == pytest.approx(0.9)
    out = core.receive(Link.SIM, hil(1.0), SIM_ADDR, now + 0.2)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS" and core.vessel_time_s(now + 0.2) == pytest.approx(1.0)
    # far in the past, from the simulator's own port
    core.receive(Link.SIM, hil(3.0), SIM_ADDR, now + 0.3)
    core.receive(Link.SIM, hil(1.5), SIM_ADDR, now + 0.4)
    assert core.sim_link.dropped[Drop.PAST] == 1 and core.nav.time_s == pytest.approx(3.0)


def test_a_simulator_that_really_jumped_is_followed_after_a_run_of_plausible_frames(scenario):
    core, now = flying_leader(scenario)
    limits = core.sim_link.limits
    for k in range(limits.resync_frames):
        out = core.receive(Link.SIM, hil(100.0 + 0.1 * k), SIM_ADDR, now + 0.1 * k)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS"
    assert core.nav.time_s == pytest.approx(100.0 + 0.1 * (limits.resync_frames - 1))


def test_a_silent_link_relearns_a_new_address_on_a_plausible_frame(scenario):
    core, now = flying_leader(scenario)
    later = now + core.params["SIM_TIMEOUT_S"] + 1.0  # the simulator went silent (restarted elsewhere)
    core.handle_timer(later)
    out = core.receive(Link.SIM, hil(1.0), ELSEWHERE, later)
    assert types(out)[0] == "HIL_ACTUATOR_CONTROLS" and core.sim_link.address == ELSEWHERE


@given(last=st.floats(0, 1e6), dt=st.floats(-1e7, 1e7, allow_nan=False))
def test_time_verdict_bounds(last, dt):
    limits = SimLinkLimits(step_max_s=0.1, future_bound_s=5.0, past_bound_s=1.0)
    verdict = time_verdict(last + dt, last, limits)
    if dt > 5.1 + 1e-6:
        assert verdict is Drop.FUTURE
    elif dt < -1.0 - 1e-6:
        assert verdict is Drop.PAST
    elif -1.0 + 1e-6 < dt < 5.1 - 1e-6:
        assert verdict is None
    assert time_verdict(math.nan, last, limits) is Drop.FUTURE


def test_the_gate_learns_the_first_address_and_holds_it_while_live():
    gate = SimLinkGate()
    ok = dict(src_sysid=250, src_compid=1, is_state=True)
    assert gate.admit(addr=SIM_ADDR, time_s=0.0, link_live=False, **ok) is None
    assert gate.admit(addr=ELSEWHERE, time_s=0.1, link_live=True, **ok) is Drop.ADDRESS
    for k in range(20):  # however plausible, while the link is live
        assert gate.admit(addr=ELSEWHERE, time_s=0.1 * k, link_live=True, **ok) is Drop.ADDRESS
    assert gate.admit(addr=ELSEWHERE, time_s=0.1, link_live=True, signed=True, **ok) is None  # the signing hook


# ------------------------------------------------------------------------------------------------
# 2. the peer table
# ------------------------------------------------------------------------------------------------
def peer(t_s: float, xy_m=(0.0, 0.0)) -> PeerState:
    return PeerState(sysid=2, xy_m=xy_m, velocity_xy_mps=(0.0, 5.0), heading_rad=0.0, time_s=t_s)


def test_peer_stamps_from_the_future_are_refused_and_do_not_block():
    table = PeerTable(max_speed_mps=20.0)
    assert not table.update(peer(1e7), now_s=10.0) and table.rejected["future"] == 1
    table._latest[2] = peer(1e7)  # an entry poisoned before (the vessel's clock once went far ahead)
    assert table.update(peer(10.0), now_s=10.0)  # it no longer blocks newer states
    assert table.lookup(2, 10.0, 3.0).valid


def test_peer_positions_that_jump_faster_than_a_vessel_are_refused():
    table = PeerTable(max_speed_mps=20.0)
    assert table.update(peer(0.0), now_s=0.0)
    assert table.update(peer(1.0, (0.0, 20.0 + JUMP_SLACK_M - 1.0)), now_s=1.0)  # just possible
    assert not table.update(peer(1.2, (3e13, 0.0)), now_s=1.2) and table.rejected["jump"] == 1
    assert table.lookup(2, 1.2, 3.0).state.xy_m[0] == 0.0
    # once the held entry is stale it bounds nothing: the peer is re-acquired wherever it is
    assert table.update(peer(5.0, (3000.0, 0.0)), now_s=5.0)


def test_a_peer_is_heard_only_from_the_address_its_first_message_came_from(scenario):
    from autopilot.mavlink.position import global_position_int
    follower = make(scenario, sysid=2)
    leader = make(scenario)
    leader.receive(Link.SIM, hil(0.0), SIM_ADDR, 0.0)
    position = global_position_int(leader.nav, time_s=0.0)
    follower.receive(Link.PEER, wire(position, src=1), ("127.0.0.1", 15001), 0.2)
    assert 1 in follower.peers
    follower.receive(Link.PEER, wire(position, src=1), ELSEWHERE, 0.3)
    assert follower.invalid_peer_messages == 1
    clear = wire(mavlink.MAVLink_mission_clear_all_message(2, 1, 0), src=1)  # "the leader" clears the route
    assert follower.receive(Link.PEER, clear, ELSEWHERE, 0.4).transmits == []
    assert follower.invalid_peer_messages == 2


def test_a_peer_restarted_elsewhere_is_followed_once_its_old_address_is_silent():
    from autopilot.vessel.peer_link import PeerAddresses
    peers = PeerAddresses(relearn_after_s=3.0)
    assert peers.admit(1, ("127.0.0.1", 15001), 0.0)
    assert not peers.admit(1, ELSEWHERE, 2.9)
    assert peers.admit(1, ("127.0.0.1", 15001), 2.95)
    assert not peers.admit(1, ELSEWHERE, 5.9) and peers.admit(1, ELSEWHERE, 5.95)
    assert peers.address(1) == ELSEWHERE


def test_the_simulator_moves_a_link_only_for_a_dead_vessel():
    from sim.lockstep import VesselLink, may_move_link
    link = VesselLink(sysid=4)
    assert may_move_link(link, ("127.0.0.1", 41000))
    link.addr = ("127.0.0.1", 41000)
    assert may_move_link(link, ("127.0.0.1", 41000)) and not may_move_link(link, ELSEWHERE)
    link.dead = True  # by the reply-timeout rule: a restarted process may come back from elsewhere
    assert may_move_link(link, ELSEWHERE)


def test_the_core_bounds_peers_by_its_top_speed(scenario):
    core = make(scenario, sysid=2)
    assert core.peers.max_speed_mps == pytest.approx(2.0 * max(core.params["SPD_MAX"], core.params["FORM_SPD_MAX"]))


# ------------------------------------------------------------------------------------------------
# 4. ground stations
# ------------------------------------------------------------------------------------------------
def test_at_most_eight_heard_ground_stations_least_recently_heard_out_first():
    fixed = ("127.0.0.1", 14550)
    stations = GroundStations([fixed], ttl_s=30.0)
    for i in range(100):
        stations.heard(("127.0.0.1", 20000 + i), float(i))
    stations.heard(("127.0.0.1", 20092), 100.0)  # heard again: the most recent now
    stations.heard(("127.0.0.1", 30000), 101.0)
    heard = [a for a in stations.addresses if a != fixed]
    assert len(heard) == MAX_HEARD_GROUND_STATIONS and fixed in stations.addresses
    assert ("127.0.0.1", 20092) in heard and ("127.0.0.1", 20093) not in heard
    assert stations.next_timer() == pytest.approx(94.0 + 30.0)


# ------------------------------------------------------------------------------------------------
# 5, 6. the mission protocol
# ------------------------------------------------------------------------------------------------
def test_a_stalled_upload_yields_to_another_client_after_the_item_timeout(scenario):
    core = make(scenario)
    stranger = ("127.0.0.1", 40000)
    count = wire(mavlink.MAVLink_mission_count_message(LEADER, 1, 500, 0), src=254, comp=1)  # another station
    core.receive(Link.GCS, count, stranger, 1.0)  # then silence
    out = core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(LEADER, 1, 2, 0)), GCS_ADDR, 1.5)
    assert [t.message.type for t in out.transmits if t.message.get_type() == "MISSION_ACK"] == [
        mavlink.MAV_MISSION_DENIED]
    core.handle_timer(1.0 + ITEM_TIMEOUT_S)  # our re-request to the silent client is not its activity
    out = upload_mission(core, [(-500.0, 500.0)], now=1.0 + ITEM_TIMEOUT_S + 0.01)
    acks = [(t.message.type, t.to) for t in out.transmits if t.message.get_type() == "MISSION_ACK"]
    assert acks == [(mavlink.MAV_MISSION_ACCEPTED, GCS_ADDR)]
    assert core.helm.waypoints_xy_m[0] == pytest.approx((-500.0, 500.0), abs=0.05)


@pytest.mark.parametrize("field, result", [
    ("param1", mavlink.MAV_MISSION_INVALID_PARAM1), ("param2", mavlink.MAV_MISSION_INVALID_PARAM2),
    ("param3", mavlink.MAV_MISSION_INVALID_PARAM3), ("param4", mavlink.MAV_MISSION_INVALID_PARAM4),
    ("x", mavlink.MAV_MISSION_INVALID_PARAM5_X), ("y", mavlink.MAV_MISSION_INVALID_PARAM6_Y),
    ("z", mavlink.MAV_MISSION_INVALID_PARAM7)])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_or_infinity_in_any_mission_item_field_is_refused(scenario, field, result, bad):
    core = make(scenario)
    core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(LEADER, 1, 2, 0)), GCS_ADDR, 1.0)
    lat, lon = latlon_e7(-500.0, 500.0)
    values = dict(param1=0.0, param2=0.0, param3=0.0, param4=0.0, x=lat * 1e-7, y=lon * 1e-7, z=0.0)
    values[field] = bad
    item = mavlink.MAVLink_mission_item_message(LEADER, 1, 0, mavlink.MAV_FRAME_GLOBAL, 16, 0, 1, values["param1"],
                                                values["param2"], values["param3"], values["param4"], values["x"],
                                                values["y"], values["z"])
    out = core.receive(Link.GCS, gcs(item), GCS_ADDR, 1.1)
    assert [t.message.type for t in out.transmits if t.message.get_type() == "MISSION_ACK"] == [result]
    assert any(f"{field} is not a finite number" in t for t in texts(out))
    if field in ("param1", "z"):  # the _INT message's floats too
        core.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(LEADER, 1, 2, 0)), GCS_ADDR, 2.0)
        item = mavlink.MAVLink_mission_item_int_message(LEADER, 1, 0, mavlink.MAV_FRAME_GLOBAL_INT, 16, 0, 1,
                                                        values["param1"], 0, 0, 0, lat, lon, values["z"])
        out = core.receive(Link.GCS, gcs(item), GCS_ADDR, 2.1)
        assert [t.message.type for t in out.transmits if t.message.get_type() == "MISSION_ACK"] == [result]


# ------------------------------------------------------------------------------------------------
# 7. commands from strangers
# ------------------------------------------------------------------------------------------------
def stranger_command(cmd: int, *params: float, src: int = 42) -> mavlink.MAVLink_message:
    p = list(params) + [0.0] * (7 - len(params))
    return wire(mavlink.MAVLink_command_long_message(LEADER, 1, cmd, 0, *p), src=src, comp=1)


def test_disarm_and_hold_from_an_unknown_system_are_denied(scenario):
    core, now = flying_leader(scenario)
    hold = (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.HOLD)
    out = core.receive(Link.GCS, stranger_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0), ELSEWHERE, now)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_DENIED and core.helm.armed
    assert any("Command refused from system 42" in t for t in texts(out))
    out = core.receive(Link.GCS, stranger_command(*hold), ELSEWHERE, now)
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_DENIED and core.helm.mode == Mode.AUTO
    assert texts(out) == []  # said once per sender
    set_mode = wire(mavlink.MAVLink_set_mode_message(LEADER, hold[1], Mode.HOLD), src=42, comp=1)
    out = core.receive(Link.GCS, set_mode, ELSEWHERE, now)
    assert ack(out, mavlink.MAVLINK_MSG_ID_SET_MODE) == mavlink.MAV_RESULT_DENIED and core.helm.mode == Mode.AUTO
    # read-only requests are answered for anyone
    out = core.receive(Link.GCS, stranger_command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES), ELSEWHERE, now)
    assert ack(out, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == mavlink.MAV_RESULT_ACCEPTED
    # the ground side's ids (the bridge's 245) and SYSID_MYGCS are obeyed
    out = core.receive(Link.GCS, stranger_command(*hold, src=245), ELSEWHERE, now)
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED and core.helm.mode == Mode.HOLD
    core.receive(Link.GCS, gcs(mavlink.MAVLink_param_set_message(LEADER, 1, b"SYSID_MYGCS", 42.0, 9)), GCS_ADDR, now)
    out = core.receive(Link.GCS, stranger_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0), ELSEWHERE, now)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED and not core.helm.armed


def test_mission_writes_and_param_sets_from_an_unknown_system_are_refused(scenario):
    core, now = flying_leader(scenario)
    clear = wire(mavlink.MAVLink_mission_clear_all_message(LEADER, 1, 0), src=42, comp=1)
    out = core.receive(Link.GCS, clear, ELSEWHERE, now)
    assert [t.message.type for t in out.transmits if t.message.get_type() == "MISSION_ACK"] == [
        mavlink.MAV_MISSION_DENIED]
    assert len(core.helm.waypoints_xy_m) == 1
    param_set = wire(mavlink.MAVLink_param_set_message(LEADER, 1, b"CRUISE_SPEED", 1.0, 9), src=42, comp=1)
    out = core.receive(Link.GCS, param_set, ELSEWHERE, now)
    assert core.params["CRUISE_SPEED"] == pytest.approx(7.716, abs=0.01)
    assert [t.message.param_value for t in out.transmits if t.message.get_type() == "PARAM_VALUE"] == [
        pytest.approx(core.params["CRUISE_SPEED"])]


# ------------------------------------------------------------------------------------------------
# 8. bounded scenarios
# ------------------------------------------------------------------------------------------------
OPEN_WATER = """
[world]
origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
{world}
[sensing]
range_m = {range_m}
[[vessels]]
sysid = {sysid}
role = "leader"
xy_m = {xy_m}
[mission]
waypoints_xy_m = [[1000.0, 1000.0]]
"""


@pytest.mark.parametrize("change, key", [
    (dict(world="chart_cell_m = 0.01"), "world.chart_cell_m"),
    (dict(world="chart_cell_m = 1.0"), "world.chart_cell_m"),  # in range, but 5000 x 5000 cells
    (dict(xy_m="[1e9, 0.0]"), "vessels[0].xy_m"),
    (dict(range_m="1e9"), "sensing.range_m"),
    (dict(world="chart_cell_m = 10.0", range_m="4500.0"), "world.chart_cell_m"),  # the sensor reaches 450 cells
    (dict(sysid="250"), "vessels[0].sysid"),
    (dict(sysid="255"), "vessels[0].sysid"),
    (dict(world="current_mps = [1e9, 0.0]"), "world.current_mps"),
])
def test_unbounded_scenario_values_are_one_line(tmp_path, change, key):
    values = dict(world="", range_m="200.0", sysid="1", xy_m="[0.0, 0.0]") | change
    path = tmp_path / "s.toml"
    path.write_text(OPEN_WATER.format(**values), encoding="utf-8")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.key == key and "\n" not in str(err.value)


def test_grid_problem_checks_cells_memory_and_the_sensors_reach():
    assert grid_problem(nx=4000, ny=4000, cell_m=25.0, range_m=200.0) is None
    assert "cells" in grid_problem(nx=4001, ny=4000, cell_m=25.0, range_m=200.0)
    assert MAX_CHART_CELLS == 16_000_000
    assert "sensing.range_m" in grid_problem(nx=100, ny=100, cell_m=1.0, range_m=1000.0)


def test_run_with_no_route_or_a_read_only_out_is_one_line(tmp_path):
    from PIL import Image
    import numpy as np

    grey = np.full((40, 40), 255, dtype=np.uint8)
    grey[:, 18:22] = 0  # a wall of land from south to north: the east half is out of reach
    Image.fromarray(grey).save(tmp_path / "wall.png")
    path = tmp_path / "walled.toml"
    path.write_text("""
[world]
origin = { lat_deg = 30.0, lon_deg = 122.0 }
chart = "wall.png"
chart_cell_m = 50.0
[[vessels]]
sysid = 1
role = "leader"
xy_m = [300.0, 1000.0]
[mission]
waypoints_xy_m = [[1700.0, 1000.0]]
""", encoding="utf-8")
    run = [sys.executable, "-m", "autopilot", "run", str(path), "--port-base", "7000"]
    proc = subprocess.run(run + ["--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "no route" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "started the simulator" not in proc.stdout
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    # root writes through a mode of 0o500: /sys refuses even root
    target = Path("/sys/fleetpilot-out") if os.geteuid() == 0 else ro / "x"
    try:
        proc = subprocess.run(run + ["--out", str(target)], capture_output=True, text=True, timeout=60)
    finally:
        ro.chmod(0o700)
    assert proc.returncode == 2 and "--out" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------------
# 9. state files
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", ["[]", "null", "5", '"text"', '{"version": 1, "params": []}',
                                  '{"version": 1, "params": {"CRUISE_SPEED": ' + "9" * 5000 + "}}",
                                  '{"version": 1, "params": {"CRUISE_SPEED": 1e999}}',
                                  '{"version": 1, "params": {"CRUISE_SPEED": true}}', "[" * 100_000,
                                  '{"version": 1, "params": {"CRUISE_SPEED": 1e300}}'])
def test_any_json_in_a_state_file_starts_the_vessel_with_one_warning(scenario, tmp_path, text):
    (tmp_path / "params.json").write_text(text, encoding="utf-8")
    (tmp_path / "mission.json").write_text(text.replace("params", "items"), encoding="utf-8")
    (tmp_path / ".params.json.x1y2.tmp").write_text("{", encoding="utf-8")
    (tmp_path / ".mission.json.z3.tmp").write_text("", encoding="utf-8")
    store = StateDir.opened(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mission.json", "params.json"]
    core = VesselCore(scenario=scenario, sysid=LEADER, store=store)
    warnings = texts(core.start(0.0))
    assert any(w.startswith("Stored parameters ignored") for w in warnings)
    assert core.params["CRUISE_SPEED"] == pytest.approx(7.716, abs=0.01)
    if '"params": []' not in text:  # (as a mission file, "items": [] is a valid empty mission)
        assert any(w.startswith("Stored mission") for w in warnings)
    assert all("\n" not in w for w in warnings)


def test_a_valid_state_file_still_loads(tmp_path, scenario):
    (tmp_path / "params.json").write_text(json.dumps({"version": 1, "params": {"CRUISE_SPEED": 5.0}}))
    core = VesselCore(scenario=scenario, sysid=LEADER, store=StateDir.opened(tmp_path))
    assert core.params["CRUISE_SPEED"] == 5.0 and texts(core.start(0.0)) == []
