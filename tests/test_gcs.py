"""The ground station against a scripted vehicle over loopback UDP: mission upload with lost
items, legacy requests, any order and refusals; download; commands with retries and acks;
telemetry; the tlog; and ``fleetpilot gcs`` exit statuses with a real process."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.errors import NoResponse, Refused, VesselNotFound
from autopilot.ground.progress import route_progress_m, slot_error_m
from autopilot.ground.station import GcsParams, GroundStation, mission_complete
from autopilot.mavlink.link import MavEndpoint
from autopilot.ground.missionfile import read_mission_file

FAST = GcsParams(mission_timeout_s=0.15, command_timeout_s=0.1, mission_retries=5, command_retries=3)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


class FakeVessel:
    """A scripted ArduPilot-boat-like vehicle: heartbeats to the GCS, the vehicle side of the
    mission and command protocols, with faults on request."""

    def __init__(self, *, sysid: int = 1, drop_items_once=(), mission_result=mavlink.MAV_MISSION_ACCEPTED,
                 legacy_requests=False, request_order=None, silent_mission=False, command_results=None,
                 ignore_commands=0) -> None:
        self.sysid = sysid
        self.drop_once = set(drop_items_once)
        self.mission_result = mission_result
        self.legacy = legacy_requests
        self.order = request_order
        self.silent_mission = silent_mission
        self.command_results = dict(command_results or {})  # command -> list of results, in turn
        self.ignore_commands = ignore_commands
        self.items: dict[int, mavlink.MAVLink_message] = {}
        self.stored: list[mavlink.MAVLink_message] = []
        self.item_receipts: dict[int, int] = {}
        self.commands: list[tuple[int, int, tuple[float, ...]]] = []
        self.acks_in: list[int] = []
        self.custom_mode = 4
        self.link: MavEndpoint | None = None
        self._count = 0
        self._pending: list[int] = []

    async def start(self, gcs_addr):
        self.link = await MavEndpoint.open(sysid=self.sysid, remote_addr=gcs_addr, on_message=self._on, name="fake")
        self._task = asyncio.create_task(self._heartbeats())
        return self

    async def stop(self):
        self._task.cancel()
        self.link.close()
        await self.link.wait_closed()

    async def _heartbeats(self):
        while True:
            self.heartbeat()
            await asyncio.sleep(0.1)

    def heartbeat(self):
        self.link.send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.custom_mode, mavlink.MAV_STATE_STANDBY, 3))

    def send(self, msg, addr=None):
        self.link.send(msg, addr)

    def _request_next(self, addr):
        if not self._pending:
            self.stored = [self.items[i] for i in range(self._count)]
            self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.mission_result, 0), addr)
            return
        seq = self._pending[0]
        cls = mavlink.MAVLink_mission_request_message if self.legacy else mavlink.MAVLink_mission_request_int_message
        self.send(cls(255, 190, seq, 0), addr)

    def _on(self, msg, addr):
        t = msg.get_type()
        if t == "MISSION_COUNT":
            if self.silent_mission:
                return
            if self.mission_result != mavlink.MAV_MISSION_ACCEPTED and self.order is None:
                self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.mission_result, 0), addr)
                return
            self._count = msg.count
            self.items = {}
            order = list(self.order) if self.order is not None else list(range(msg.count))
            self._pending = order
            self._request_next(addr)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self.item_receipts[msg.seq] = self.item_receipts.get(msg.seq, 0) + 1
            if msg.seq in self.drop_once:
                self.drop_once.discard(msg.seq)
                return  # lost on the way: the vehicle keeps waiting, the GCS must send it again
            self.items[msg.seq] = msg
            while self._pending and self._pending[0] in self.items:
                self._pending.pop(0)
            self._request_next(addr)
        elif t == "MISSION_REQUEST_LIST":
            self.send(mavlink.MAVLink_mission_count_message(255, 190, len(self.stored), 0), addr)
        elif t == "MISSION_REQUEST_INT":
            m = self.stored[msg.seq]
            self.send(mavlink.MAVLink_mission_item_int_message(
                255, 190, m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3,
                m.param4, int(m.x), int(m.y), m.z, 0), addr)
        elif t == "MISSION_ACK":
            self.acks_in.append(msg.type)
        elif t == "MISSION_CLEAR_ALL":
            self.stored = []
            self.send(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0), addr)
        elif t == "COMMAND_LONG":
            self.commands.append((msg.command, msg.confirmation, (msg.param1, msg.param2)))
            if self.ignore_commands > 0:
                self.ignore_commands -= 1
                return
            results = self.command_results.get(msg.command) or [ACCEPTED]
            for result in results:
                self.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190), addr)
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE and results[-1] == ACCEPTED:
                self.custom_mode = int(msg.param2)


def run_with(coro_fn, *, params=FAST, tlog_dir=None, **vessel):
    """Open a GCS on an ephemeral port and a fake vessel streaming to it, run ``coro_fn(gcs,
    fake)``, close both."""
    async def main():
        gcs = await GroundStation.open(params=params, tlog_dir=tlog_dir)
        fake = await FakeVessel(**vessel).start(gcs.link.local_addr)
        try:
            async with asyncio.timeout(30):
                await gcs.wait_for_vessels([fake.sysid], timeout_s=5)
                return await coro_fn(gcs, fake)
        finally:
            await fake.stop()
            await gcs.close()
    return asyncio.run(main())


@pytest.fixture
def mission(missions_dir):
    return read_mission_file(missions_dir / "island-crossing.plan")


def test_upload_is_accepted_and_the_vessel_holds_every_item(mission):
    async def go(gcs, fake):
        await gcs.upload_mission(1, mission)
        return fake
    fake = run_with(go)
    assert [m.seq for m in fake.stored] == list(range(len(mission)))
    assert all(m.get_type() == "MISSION_ITEM_INT" for m in fake.stored)
    assert [m.x for m in fake.stored] == [round(it.lat_deg * 1e7) for it in mission]


def test_a_lost_item_is_sent_again_after_the_timeout(mission):
    async def go(gcs, fake):
        await gcs.upload_mission(1, mission)
        return fake
    fake = run_with(go, drop_items_once={0, 2})
    assert fake.item_receipts[2] == 2 and fake.item_receipts[0] == 2 and fake.item_receipts[1] == 1
    assert len(fake.stored) == len(mission)


def test_requests_in_any_order_and_legacy_requests_are_answered(mission):
    order = [3, 0, 0, 4, 1, 2] + list(range(5, len(mission)))
    async def go(gcs, fake):
        await gcs.upload_mission(1, mission)
        return fake
    fake = run_with(go, request_order=order, legacy_requests=True)
    assert [m.get_type() for m in fake.stored] == ["MISSION_ITEM"] * len(mission)
    assert fake.stored[1].x == pytest.approx(mission[1].lat_deg)


def test_a_refused_mission_raises_with_the_result(mission):
    async def go(gcs, fake):
        with pytest.raises(Refused, match="MAV_MISSION_DENIED"):
            await gcs.upload_mission(1, mission)
    run_with(go, mission_result=mavlink.MAV_MISSION_DENIED)


def test_a_silent_vessel_times_out_and_the_transfer_is_cancelled(mission):
    async def go(gcs, fake):
        with pytest.raises(NoResponse, match="5 retries"):
            await gcs.upload_mission(1, mission)
        await asyncio.sleep(0.1)
        return fake
    fake = run_with(go, silent_mission=True)
    assert fake.acks_in == [mavlink.MAV_MISSION_OPERATION_CANCELLED]


def test_download_and_clear(mission):
    async def go(gcs, fake):
        await gcs.upload_mission(1, mission)
        back = await gcs.download_mission(1)
        await gcs.clear_mission(1)
        empty = await gcs.download_mission(1)
        return back, empty, fake
    back, empty, fake = run_with(go)
    assert [(it.seq, it.command) for it in back] == [(it.seq, it.command) for it in mission]
    assert [it.lat_deg for it in back] == [pytest.approx(it.lat_deg, abs=1e-7) for it in mission]
    assert empty == () and mavlink.MAV_MISSION_ACCEPTED in fake.acks_in


def test_commands_are_sent_as_ardupilot_expects_them():
    async def go(gcs, fake):
        await gcs.arm(1)
        await gcs.set_mode(1, "AUTO")
        await gcs.start_mission(1)
        return fake
    fake = run_with(go)
    assert fake.commands == [(400, 0, (1.0, 0.0)), (176, 0, (1.0, 10.0)), (300, 0, (0.0, 0.0))]


def test_an_unanswered_command_is_retried_with_a_rising_confirmation():
    async def go(gcs, fake):
        await gcs.arm(1)
        return fake
    fake = run_with(go, ignore_commands=2)
    assert [c[1] for c in fake.commands] == [0, 1, 2]


def test_command_refused_in_progress_and_no_answer():
    async def go(gcs, fake):
        with pytest.raises(Refused, match="MAV_RESULT_DENIED"):
            await gcs.arm(1)
        await gcs.set_mode(1, "FOLLOW")  # IN_PROGRESS, then ACCEPTED
        fake.ignore_commands = 99
        with pytest.raises(NoResponse, match="3 retries"):
            await gcs.start_mission(1)
        return fake
    fake = run_with(go, command_results={400: [mavlink.MAV_RESULT_DENIED],
                                         176: [mavlink.MAV_RESULT_IN_PROGRESS, ACCEPTED]})
    assert fake.custom_mode == 6
    assert [c[1] for c in fake.commands if c[0] == 300] == [0, 1, 2, 3]


def test_telemetry_events_and_the_end_of_a_mission(tmp_path):
    async def go(gcs, fake):
        fake.custom_mode = 10  # AUTO
        fake.send(mavlink.MAVLink_global_position_int_message(
            123_400, int(30.01e7), int(122.02e7), 0, 0, 300, 400, 0, 9000))
        fake.send(mavlink.MAVLink_mission_current_message(2, 2, 0, 0))
        long_text = "AVOID enter " + "x" * 60  # 72 characters: two chunks
        fake.send(mavlink.MAVLink_statustext_message(6, long_text[:50].encode(), 7, 0))
        fake.send(mavlink.MAVLink_statustext_message(6, long_text[50:].encode(), 7, 1))
        fake.send(mavlink.MAVLink_statustext_message(4, b"AVOID leave", 0, 0))
        fake.send(mavlink.MAVLink_mission_item_reached_message(2))
        gcs.send_heartbeat()
        await asyncio.sleep(0.3)
        running = mission_complete(gcs.vessels[1], last_seq=2)  # reached the last item, still in AUTO
        fake.custom_mode = 4
        await asyncio.sleep(0.3)
        return gcs.vessels[1], running, mission_complete(gcs.vessels[1], last_seq=2)
    v, running, done = run_with(go, tlog_dir=tmp_path)
    assert v.time_s == pytest.approx(123.4) and (v.lat_deg, v.lon_deg) == (pytest.approx(30.01), pytest.approx(122.02))
    assert v.speed_mps == pytest.approx(5.0) and v.course_rad == pytest.approx(math.atan2(4, 3))
    assert (v.mission_seq, v.mission_total, v.mode) == (2, 2, "HOLD")
    assert [e.text for e in v.events] == ["AVOID enter " + "x" * 60, "AVOID leave"]
    assert v.events[1].time_s == pytest.approx(123.4) and v.events[1].severity_name == "WARNING"
    assert not running and done

    log = mavutil.mavlink_connection(str(tmp_path / "vessel-1.tlog"))
    types = set()
    while (m := log.recv_match()) is not None:
        types.add((m.get_type(), m.get_srcSystem()))
    log.close()
    assert {("HEARTBEAT", 1), ("GLOBAL_POSITION_INT", 1), ("STATUSTEXT", 1), ("HEARTBEAT", 255)} <= types


def test_no_heartbeat_means_vessel_not_found():
    async def go():
        async with await GroundStation.open(params=FAST) as gcs:
            with pytest.raises(VesselNotFound, match="vessel\\(s\\) 3"):
                await gcs.wait_for_vessels([3], timeout_s=0.2)
            with pytest.raises(VesselNotFound):
                await gcs.discover(timeout_s=0.2)
    asyncio.run(go())


def test_route_progress_projects_on_the_leg_being_sailed():
    route = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0)]
    assert route_progress_m(route, (500.0, 30.0)) == (500.0, 2000.0)
    assert route_progress_m(route, (990.0, 400.0), target_index=2) == (pytest.approx(1400.0), 2000.0)
    assert route_progress_m(route, (-50.0, 0.0)) == (0.0, 2000.0)
    assert route_progress_m(route, (1000.0, 1300.0)) == (2000.0, 2000.0)
    assert route_progress_m([(0.0, 0.0)], (5.0, 5.0)) == (0.0, 0.0)


def test_slot_error_uses_the_leaders_course():
    # leader heading east (90 deg): a slot 100 m astern, 50 m to starboard is at (-100, -50)
    err = slot_error_m(leader_xy_m=(0.0, 0.0), leader_course_rad=math.pi / 2, follower_xy_m=(-100.0, -40.0),
                       slot_fwd_stbd_m=(-100.0, 50.0))
    assert err == pytest.approx(10.0)


# ------------------------------------------------------------------------------------------------
# ``fleetpilot gcs`` as a process
# ------------------------------------------------------------------------------------------------
def _gcs_cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "autopilot", "gcs", *args]


def _run_cli_against(argv, *, port, **vessel):
    """Start a fake vessel streaming to 127.0.0.1:port, run ``argv`` as a process, return
    (exit status, stderr, the fake)."""
    async def main():
        fake = await FakeVessel(**vessel).start(("127.0.0.1", port))
        proc = await asyncio.create_subprocess_exec(*argv, stdout=asyncio.subprocess.PIPE,
                                                    stderr=asyncio.subprocess.PIPE)
        try:
            async with asyncio.timeout(60):
                out, err = await proc.communicate()
            return proc.returncode, out.decode(), err.decode(), fake
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            await fake.stop()
    return asyncio.run(main())


def test_cli_upload_accepted_is_exit_0(missions_dir, fleet_ports):
    port = fleet_ports.gcs_output
    status, out, err, fake = _run_cli_against(
        _gcs_cli("upload", str(missions_dir / "island-crossing.waypoints"), "--connect", f"udpin:127.0.0.1:{port}"),
        port=port)
    assert (status, err) == (0, "") and "accepted" in out
    assert len(fake.stored) == len(read_mission_file(missions_dir / "island-crossing.waypoints"))


def test_cli_upload_refused_is_exit_1(missions_dir, fleet_ports):
    port = fleet_ports.gcs_output
    status, out, err, _ = _run_cli_against(
        _gcs_cli("upload", str(missions_dir / "island-crossing.plan"), "--connect", f"udpin:127.0.0.1:{port}"),
        port=port, mission_result=mavlink.MAV_MISSION_NO_SPACE)
    assert status == 1 and "refused the mission: MAV_MISSION_NO_SPACE" in err and len(err.splitlines()) == 1


def test_cli_arm_and_start_over_udpout(fleet_ports):
    """udpout: the GCS sends first (its heartbeat); the vessel answers whoever sent."""
    async def main():
        vessel_port = fleet_ports.vessel_gcs(1)
        fake = FakeVessel()
        fake.link = await MavEndpoint.open(sysid=1, local_addr=("127.0.0.1", vessel_port), on_message=None)
        fake.link.set_handler(lambda m, a: (fake._on(m, a), fake.heartbeat() if m.get_type() == "HEARTBEAT" else None))
        fake._task = asyncio.create_task(asyncio.sleep(3600))
        try:
            results = []
            for action in ("arm", "start"):
                proc = await asyncio.create_subprocess_exec(
                    *_gcs_cli(action, "--connect", f"udpout:127.0.0.1:{vessel_port}", "--wait-s", "10"),
                    stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
                async with asyncio.timeout(60):
                    out, err = await proc.communicate()
                results.append((proc.returncode, err.decode()))
            return results, fake
        finally:
            await fake.stop()
    results, fake = asyncio.run(main())
    assert results == [(0, ""), (0, "")]
    assert [c[0] for c in fake.commands] == [400, 176, 300]


@pytest.mark.parametrize("args, message", [
    (["upload", "missions/nope.plan"], "missions/nope.plan: file not found"),
    (["upload", "missions/island-crossing.plan", "--connect", "tcp:1.2.3.4:5"], "--connect"),
    (["arm", "--sysid", "300"], "--sysid must be 1-255"),
    (["watch", "--scenario", "missions/nope.toml"], "missions/nope.toml: file not found"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, message):
    proc = subprocess.run(_gcs_cli(*args), capture_output=True, text=True, timeout=60,
                          cwd=str(__import__("pathlib").Path(__file__).resolve().parent.parent))
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.splitlines()) == 1


def test_cli_no_vessel_is_exit_1(fleet_ports, missions_dir):
    proc = subprocess.run(_gcs_cli("upload", str(missions_dir / "island-crossing.plan"), "--connect",
                                   f"udpin:127.0.0.1:{fleet_ports.gcs_output}", "--wait-s", "0.5"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "no heartbeat from vessel(s) 1" in proc.stderr


def test_the_view_shows_progress_slot_errors_modes_and_avoidance():
    import time
    from types import SimpleNamespace

    from autopilot.cli.gcs import format_snapshot, progress_bar
    from autopilot.ground.progress import ViewGeometry, snapshot
    from autopilot.ground.vessel_telemetry import StatusEvent, VesselTelemetry
    from autopilot.geo import GeoOrigin
    from autopilot.ground.missionfile import MissionFileItem

    geo = GeoOrigin(lat_deg=30.0, lon_deg=122.0)
    now = time.monotonic()

    def vessel(sysid, xy, mode, **kw):
        lat, lon = geo.to_latlon_deg(*xy)
        return VesselTelemetry(sysid=sysid, custom_mode=mode, armed=True, lat_deg=lat, lon_deg=lon,
                               position_monotonic_s=now, heartbeat_monotonic_s=now, time_s=61.0, **kw)

    home, goal = geo.to_latlon_deg(0.0, 0.0), geo.to_latlon_deg(1000.0, 0.0)
    mission = (MissionFileItem(seq=0, frame=0, command=16, lat_deg=home[0], lon_deg=home[1]),
               MissionFileItem(seq=1, frame=3, command=16, lat_deg=goal[0], lon_deg=goal[1]))
    geometry = ViewGeometry.of(leader=1, mission=mission)
    geometry = ViewGeometry(leader=1, geo=geometry.geo, route_xy_m=geometry.route_xy_m, route_seqs=(0, 1),
                            slots_fwd_stbd_m={2: (-100.0, 50.0), 3: (-100.0, -50.0)}, tolerance_m=20.0)
    avoiding = [StatusEvent(sysid=3, time_s=50.0, wall_s=0.0, severity=6, text="AVOID enter")]
    gcs = SimpleNamespace(params=GcsParams(), vessels={
        1: vessel(1, (500.0, 0.0), 10, course_rad=math.pi / 2, mission_seq=1),
        2: vessel(2, (400.0, -45.0), 6),  # 5 m from its slot (400, -50)
        3: vessel(3, (380.0, 80.0), 6, events=avoiding),
    })
    snap = snapshot(gcs, geometry)
    assert (snap.along_m, snap.route_m, snap.waypoint, snap.time_s) == (pytest.approx(500.0, abs=0.01),
                                                                       pytest.approx(1000.0, abs=0.01), "1/1", 61.0)
    rows = {r.sysid: r for r in snap.followers}
    assert rows[2].slot_error_m == pytest.approx(5.0, abs=0.01) and not rows[2].avoiding
    assert rows[3].avoiding and rows[3].mode == "FOLLOW"
    text = format_snapshot(snap, tolerance_m=20.0, one_line=False)
    assert "leader 1 AUTO" in text and progress_bar(0.5) in text and " 50%" in text
    assert "vessel 2: FOLLOW    5 m in slot" in text and "AVOID" in text.splitlines()[2]
    gcs.vessels[2].position_monotonic_s = now - 60.0  # stale: no number shown
    assert {r.sysid: r for r in snapshot(gcs, geometry).followers}[2].slot_error_m is None
    assert progress_bar(None, width=4) == "[????]" and progress_bar(2.0, width=4) == "[####]"
