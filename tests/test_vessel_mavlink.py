"""The vessel autopilot process as a MAVLink vehicle, over loopback UDP, with pymavlink as the
ground station and the real process (``python -m autopilot vessel``) under test.

Read as a mission: the vessel comes up in HOLD as an ArduPilot boat; a mission goes up and comes
back down; bad missions are refused with the right MAV_MISSION_RESULT and leave the old one; an
upload cut off half way leaves the old mission and the vehicle gives up after the protocol's
retries; arm, set mode and mission start are acknowledged (DENIED with no mission); PARAM_SET
out of range is refused, in range survives a SIGKILL, as does the mission (even mid-upload);
telemetry keeps the contract's rates on simulation time; garbage on every port changes nothing;
a bug in the core (in a callback or in the timer) stops the process with status 1 and its traceback.
"""

from __future__ import annotations

import os
import signal
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vessel_harness import Gcs, StandInSim, VesselProc, latlon_e7, write_chart_scenario

AUTO, HOLD, RTL, FOLLOW = 10, 4, 11, 6


@pytest.fixture
def fleet(tmp_path, fleet_ports):
    """Start vessels (and ground stations) on this test's ports; all stopped at teardown."""
    started: list[VesselProc] = []
    stations: list[Gcs] = []
    sims: list[StandInSim] = []
    scenario = write_chart_scenario(tmp_path)

    class Fleet:
        ports = fleet_ports
        path = scenario
        state_dir = tmp_path / "state" / "vessel-1"

        def vessel(self, sysid: int = 1) -> VesselProc:
            proc = VesselProc(scenario, sysid=sysid, ports=fleet_ports, state_dir=tmp_path / "state" / f"vessel-{sysid}")
            started.append(proc)
            return proc

        def gcs(self, *, bind_port: int = 0, sysid: int = 1) -> Gcs:
            station = Gcs(fleet_ports, bind_port=bind_port, sysid=sysid)
            stations.append(station)
            station.wait_heartbeat()
            return station

        def sim(self) -> StandInSim:
            sim = StandInSim(fleet_ports)
            sims.append(sim)
            sim.start()
            return sim

    try:
        yield Fleet()
    finally:
        for sim in sims:
            sim.stop()
        for proc in started:
            proc.kill()
        for station in stations:
            station.close()


def _mission(gcs: Gcs, points) -> list[mavlink.MAVLink_message]:
    return [gcs.item(0, (-500.0, -500.0), frame=mavlink.MAV_FRAME_GLOBAL)] + [
        gcs.item(i + 1, p) for i, p in enumerate(points)]


def _statustexts(gcs: Gcs, timeout_s: float = 1.0) -> list[str]:
    return [m.text for m in gcs.messages(timeout_s) if m.get_type() == "STATUSTEXT"]


def test_comes_up_as_an_ardupilot_boat_in_hold(fleet):
    fleet.vessel()
    gcs = fleet.gcs(bind_port=fleet.ports.gcs_output)  # where every vessel streams
    hb = gcs.recv("HEARTBEAT", where=lambda m: m.get_srcSystem() == 1)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_SURFACE_BOAT,
                                                       mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, HOLD)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    # without a simulator the heartbeat still comes at 1 Hz of wall time
    count = sum(1 for m in gcs.messages(4.0) if m.get_type() == "HEARTBEAT")
    assert 2 <= count <= 7


def test_mission_upload_and_download_round_trip(fleet):
    fleet.vessel()
    gcs = fleet.gcs()
    points = [(-500.0, 0.0), (0.0, 700.0), (800.0, 800.0)]
    assert gcs.upload(_mission(gcs, points)) == mavlink.MAV_MISSION_ACCEPTED
    assert any("Mission accepted: 3 waypoints" in t for t in _statustexts(gcs))
    items = gcs.download()
    assert len(items) == 4
    assert (items[0].x, items[0].y) == latlon_e7(-500.0, -500.0)  # item 0 is home
    assert [(m.x, m.y) for m in items[1:]] == [latlon_e7(*p) for p in points]
    assert all(m.command == mavlink.MAV_CMD_NAV_WAYPOINT for m in items)
    current = gcs.recv("MISSION_CURRENT", timeout_s=3.0)
    assert (current.seq, current.total) == (1, 3)
    # clear: nothing left
    gcs.send(gcs.mav.mission_clear_all_encode(1, 1, mavlink.MAV_MISSION_TYPE_MISSION))
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.download() == []


REFUSALS = [
    (lambda g: g.item(1, (400.0, 400.0)), mavlink.MAV_MISSION_INVALID_PARAM5_X, "on land"),
    (lambda g: g.item(1, (0.0, 5000.0)), mavlink.MAV_MISSION_INVALID_PARAM5_X, "latitude"),
    (lambda g: g.item(1, (5000.0, 0.0)), mavlink.MAV_MISSION_INVALID_PARAM6_Y, "longitude"),
    (lambda g: g.item(1, (0.0, 0.0), command=mavlink.MAV_CMD_NAV_TAKEOFF), mavlink.MAV_MISSION_UNSUPPORTED,
     "command 22"),
    (lambda g: g.item(1, (0.0, 0.0), frame=mavlink.MAV_FRAME_LOCAL_NED), mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
     "frame 1"),
]


def test_each_refusal_names_the_problem_and_keeps_the_old_mission(fleet):
    fleet.vessel()
    gcs = fleet.gcs()
    assert gcs.upload(_mission(gcs, [(-500.0, 0.0)])) == mavlink.MAV_MISSION_ACCEPTED
    for make_item, result, why in REFUSALS:
        bad = [gcs.item(0, (-500.0, -500.0)), make_item(gcs), gcs.item(2, (0.0, 0.0))]
        assert gcs.upload(bad) == result, why
        assert any(why in t for t in _statustexts(gcs, 0.5)), why
        assert [(m.x, m.y) for m in gcs.download()[1:]] == [latlon_e7(-500.0, 0.0)], why


def test_too_many_items_is_no_space(fleet):
    fleet.vessel()
    gcs = fleet.gcs()
    gcs.send(gcs.mav.mission_count_encode(1, 1, 10_000, mavlink.MAV_MISSION_TYPE_MISSION))
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE
    assert any("at most" in t for t in _statustexts(gcs))


@pytest.mark.e2e
def test_upload_cut_off_half_way_leaves_the_old_mission(fleet):
    fleet.vessel()
    gcs = fleet.gcs()
    assert gcs.upload(_mission(gcs, [(-500.0, 0.0)])) == mavlink.MAV_MISSION_ACCEPTED
    new = _mission(gcs, [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)])
    gcs.send(gcs.mav.mission_count_encode(1, 1, len(new), mavlink.MAV_MISSION_TYPE_MISSION))
    for seq in (0, 1):
        req = gcs.recv("MISSION_REQUEST_INT", where=lambda m, s=seq: m.seq == s)
        gcs.send(new[req.seq])
    # the ground station falls silent: the vehicle re-requests item 2, then gives up
    requests, ack = 0, None
    for msg in gcs.messages(15.0):
        if msg.get_type() == "MISSION_REQUEST_INT":
            assert msg.seq == 2
            requests += 1
        elif msg.get_type() == "MISSION_ACK":
            ack = msg
            break
    assert requests >= 5  # the first request plus its retries
    assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert [(m.x, m.y) for m in gcs.download()[1:]] == [latlon_e7(-500.0, 0.0)]


def test_commands_are_acknowledged(fleet):
    fleet.vessel()
    gcs = fleet.gcs()
    assert gcs.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_DENIED  # no mission
    assert gcs.set_mode(AUTO) == mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED  # no position
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mavlink.MAV_RESULT_ACCEPTED
    hb = gcs.recv("HEARTBEAT", where=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert gcs.set_mode(FOLLOW) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == FOLLOW) is not None
    assert gcs.set_mode(99) == mavlink.MAV_RESULT_DENIED
    assert gcs.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 1e6) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("AUTOPILOT_VERSION") is not None
    assert gcs.command(mavlink.MAV_CMD_GET_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
    home = gcs.recv("HOME_POSITION")
    assert (home.latitude, home.longitude) == latlon_e7(-500.0, -500.0)
    assert gcs.upload(_mission(gcs, [(-500.0, 0.0), (-500.0, 300.0)])) == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 7) == mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("MISSION_CURRENT", where=lambda m: m.seq == 2) is not None
    # MAVSDK's start_mission: DO_SET_MODE AUTO, then MISSION_START
    assert gcs.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == AUTO) is not None
    # SET_MODE message (MAVProxy's older path) is acknowledged as ArduPilot does
    gcs.send(gcs.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD))
    assert gcs.recv("COMMAND_ACK", where=lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE).result == 0
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED


def test_params_refused_out_of_range_and_kept_across_sigkill(fleet):
    vessel = fleet.vessel()
    gcs = fleet.gcs()
    assert gcs.param_read("WP_RADIUS") == 50.0
    assert gcs.param_set("WP_RADIUS", -3.0) == 50.0  # refused: the value in force comes back
    assert any("WP_RADIUS" in t for t in _statustexts(gcs))
    assert gcs.param_set("WP_RADIUS", 35.0) == 35.0
    assert gcs.upload(_mission(gcs, [(-500.0, 0.0)])) == mavlink.MAV_MISSION_ACCEPTED
    # a new upload in flight when the process dies
    new = _mission(gcs, [(0.0, 0.0), (100.0, 0.0)])
    gcs.send(gcs.mav.mission_count_encode(1, 1, len(new), mavlink.MAV_MISSION_TYPE_MISSION))
    gcs.recv("MISSION_REQUEST_INT")
    gcs.send(new[0])
    gcs.recv("MISSION_REQUEST_INT")
    vessel.proc.send_signal(signal.SIGKILL)
    vessel.proc.wait(timeout=10)
    fleet.vessel()
    gcs.wait_heartbeat()
    assert gcs.param_read("WP_RADIUS") == 35.0
    assert [(m.x, m.y) for m in gcs.download()[1:]] == [latlon_e7(-500.0, 0.0)]
    # the full list carries index and count
    gcs.send(gcs.mav.param_request_list_encode(1, 1))
    values = [m for m in gcs.messages(2.0) if m.get_type() == "PARAM_VALUE"]
    assert len({m.param_index for m in values}) == values[0].param_count >= 20


@pytest.mark.e2e
def test_telemetry_rates_on_simulation_time_and_lockstep(fleet):
    sim = fleet.sim()
    fleet.vessel()
    gcs = fleet.gcs(bind_port=fleet.ports.gcs_output)
    while gcs.recv("GLOBAL_POSITION_INT", timeout_s=10.0) is None:
        pass
    counts: dict[str, int] = {}
    first_ms = last_ms = None
    for msg in gcs.messages(5.0):
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        if msg.get_type() == "GLOBAL_POSITION_INT":
            first_ms = first_ms if first_ms is not None else msg.time_boot_ms
            last_ms = msg.time_boot_ms
    span_s = (last_ms - first_ms) / 1000.0  # simulation time covered
    assert span_s > 2.0
    rates = {k: v / span_s for k, v in counts.items()}
    for name, hz in {"HEARTBEAT": 1, "SYS_STATUS": 1, "GLOBAL_POSITION_INT": 5, "ATTITUDE": 5,
                     "VFR_HUD": 2, "MISSION_CURRENT": 1}.items():
        assert rates.get(name, 0) >= 0.7 * hz, (name, rates)
    assert sim.mismatched == 0 and sim.answered >= sim.sent - 2  # every state answered, same stamp
    # the radio on the simulator link: this vessel's position to the fleet, >= 5 Hz of simulation time
    stamps = [m.time_boot_ms for m in list(sim.radio) if m.get_type() == "GLOBAL_POSITION_INT"
              and m.get_srcSystem() == 1]
    assert len(stamps) >= 10 and len(stamps) / ((stamps[-1] - stamps[0]) / 1000.0) >= 4.5
    assert sim.heartbeats and sim.heartbeats[0].type == mavlink.MAV_TYPE_SURFACE_BOAT
    # the simulator stops: neutral controls and a STATUSTEXT, then cleared when it returns
    sim.paused.set()
    assert any("no simulator state" in t for t in _statustexts(gcs, 6.0))
    sim.paused.clear()
    assert any("regained" in t for t in _statustexts(gcs, 4.0))


def test_garbage_on_every_port_changes_nothing(fleet):
    fleet.vessel()
    fleet.vessel(2)
    gcs = fleet.gcs()
    assert gcs.upload(_mission(gcs, [(-500.0, 0.0)])) == mavlink.MAV_MISSION_ACCEPTED
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frames = [os.urandom(n) for n in (1, 7, 64, 280, 1400)] + [b"\xfd" + os.urandom(40), b"\xfe\x09" + bytes(20)]
        bad_crc = bytearray(gcs.mav.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(gcs.mav))
        bad_crc[-1] ^= 0xFF
        frames.append(bytes(bad_crc))
        for port in (fleet.ports.vessel_gcs(1), fleet.ports.vessel_peer(1)):
            for data in frames:
                junk.sendto(data, (fleet.ports.host, port))
    finally:
        junk.close()
    # still a vehicle, unarmed, in HOLD, with the same mission and parameters
    hb = gcs.recv("HEARTBEAT", where=lambda m: m.get_srcSystem() == 1)
    assert hb.custom_mode == HOLD and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert gcs.param_read("WP_RADIUS") == 50.0
    assert [(m.x, m.y) for m in gcs.download()[1:]] == [latlon_e7(-500.0, 0.0)]


def test_sigterm_closes_every_socket_and_exits_0(fleet):
    vessel = fleet.vessel()
    fleet.gcs()
    assert vessel.stop(signal.SIGTERM) == 0
    for port in (fleet.ports.vessel_gcs(1), fleet.ports.vessel_peer(1)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((fleet.ports.host, port))  # free again
        s.close()


def test_gcs_failsafe_holds_when_fs_gcs_action_is_1(fleet):
    fleet.vessel()
    listener = fleet.gcs(bind_port=fleet.ports.gcs_output)  # the 14550 listener, silent from now on
    gcs = fleet.gcs()
    assert gcs.param_set("FS_GCS_ACTION", 1) == 1.0
    assert gcs.param_set("GCS_TIMEOUT_S", 1.0) == 1.0
    assert gcs.set_mode(FOLLOW) == mavlink.MAV_RESULT_ACCEPTED
    # every ground station falls silent: after GCS_TIMEOUT_S the vessel holds and says so
    texts = []
    hold = None
    for msg in listener.messages(6.0):
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        if msg.get_type() == "HEARTBEAT" and msg.custom_mode == HOLD and texts:
            hold = msg
            break
    assert any("ground station lost" in t for t in texts), texts
    assert hold is not None


# ------------------------------------------------------------------------------------------------
# the adapter: a bug in the core stops the process with status 1 and its traceback
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["receive", "handle_timer"])
def test_a_bug_in_the_core_stops_the_process_with_status_1(tmp_path, fleet_ports, capsys, where):
    import asyncio

    from autopilot.scenario import load_scenario
    from autopilot.vessel.process import VesselOptions, VesselProcess

    async def main() -> int:
        process = VesselProcess(VesselOptions(scenario=load_scenario(write_chart_scenario(tmp_path)), sysid=1,
                                              ports=fleet_ports, state_dir=tmp_path / "state"))
        real = getattr(process.core, where)

        def broken(*args, **kwargs):
            if where == "handle_timer" or args[0].value == "gcs":
                raise ZeroDivisionError("a bug in the core")
            return real(*args, **kwargs)

        setattr(process.core, where, broken)
        run = asyncio.create_task(process.run())
        gcs = Gcs(fleet_ports)
        try:
            async with asyncio.timeout(10.0):
                while not run.done():
                    gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                    await asyncio.sleep(0.05)
        finally:
            gcs.close()
        return await run

    assert asyncio.run(main()) == 1
    err = capsys.readouterr().err
    assert "vessel 1: internal error" in err and "ZeroDivisionError: a bug in the core" in err
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((fleet_ports.host, fleet_ports.vessel_gcs(1)))  # every socket closed
    s.close()
