"""The mission protocol as state machines (no sockets): the server's atomic upload, re-requests
and retries with their timeouts, refusals, download, clear, legacy messages; the client's
upload machine (MissionUpload) and the async upload_items on top of it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.navigation.chart import Chart
from autopilot.geo import GeoOrigin
from autopilot.mavlink.mission_items import home_item
from autopilot.navigation.mission import ChartRules, Mission, build_mission
from autopilot.mavlink.mission_server import (
    ITEM_TIMEOUT_S, MAX_RETRIES, PROTOCOL_MESSAGES, Client, MissionServer, Notice, Reply,
)

GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)
GCS = Client(addr=("127.0.0.1", 14550), sysid=255, compid=190)
OTHER = Client(addr=("127.0.0.1", 40000), sysid=254, compid=1)


def _chart() -> Chart:
    land = np.zeros((100, 100), dtype=bool)
    land[60:80, 60:80] = True  # x, y in 200..600 m
    return Chart(land=land, cell_m=20.0, origin_xy_m=(-1000.0, -1000.0), geo=GEO)


class Harness:
    def __init__(self, *, fail_commit: bool = False) -> None:
        self.sent: list[tuple[mavlink.MAVLink_message, tuple]] = []
        self.texts: list[str] = []
        self.commits: list[Mission] = []
        self.fail_commit = fail_commit
        self.server = MissionServer(sysid=1, compid=1, rules=ChartRules(_chart()), mission=Mission(), commit=self._commit,
                                    home=lambda: home_item(lat_deg=30.0, lon_deg=122.0))

    def collect(self, output):
        for out in output:
            if isinstance(out, Notice):
                self.texts.append(out.text)
            else:
                assert isinstance(out, Reply)
                self.sent.append((out.message, out.client.addr))

    def _commit(self, mission):
        if self.fail_commit:
            raise OSError(28, "No space left on device")
        self.commits.append(mission)

    def take(self) -> list[mavlink.MAVLink_message]:
        out, self.sent = [m for m, _ in self.sent], []
        return out

    def handle(self, msg, client=GCS, now_s=0.0):
        assert msg.get_type() in PROTOCOL_MESSAGES
        self.collect(self.server.handle(msg, client, now_s))
        return self.take()

    def tick(self, now_s):
        self.collect(self.server.tick(now_s))


def item(seq, xy, *, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=mavlink.MAV_CMD_NAV_WAYPOINT):
    lat, lon = GEO.to_latlon_deg(*xy)
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, 0, 0, 0, 0,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0)


def count(n, mission_type=mavlink.MAV_MISSION_TYPE_MISSION):
    return mavlink.MAVLink_mission_count_message(1, 1, n, mission_type)


ITEMS = [item(0, (0.0, 0.0)), item(1, (-500.0, 0.0)), item(2, (0.0, 700.0))]


def upload(h: Harness, items, client=GCS):
    replies = h.handle(count(len(items)), client)
    for it in items:
        assert replies[-1].get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
        assert replies[-1].seq == it.seq
        replies = h.handle(it, client)
    return replies


def test_upload_is_committed_only_after_the_last_item():
    h = Harness()
    replies = h.handle(count(3))
    assert [(m.get_type(), m.seq, m.target_system, m.target_component) for m in replies] == [
        ("MISSION_REQUEST_INT", 0, 255, 190)]
    h.handle(ITEMS[0])
    h.handle(ITEMS[1])
    assert h.commits == [] and h.server.mission.count == 0  # the old (empty) mission still stands
    replies = h.handle(ITEMS[2])
    assert [(m.get_type(), m.type) for m in replies] == [("MISSION_ACK", mavlink.MAV_MISSION_ACCEPTED)]
    assert len(h.commits) == 1 and np.allclose(h.server.mission.waypoints_xy_m, [(-500.0, 0.0), (0.0, 700.0)], atol=0.05)
    assert "Mission accepted: 2 waypoints" in h.texts


def test_out_of_order_and_duplicate_items_are_re_requested():
    h = Harness()
    h.handle(count(3))
    h.handle(ITEMS[0])
    assert [(m.get_type(), m.seq) for m in h.handle(ITEMS[2])] == [("MISSION_REQUEST_INT", 1)]
    assert [(m.get_type(), m.seq) for m in h.handle(ITEMS[0])] == [("MISSION_REQUEST_INT", 1)]
    h.handle(ITEMS[1])
    assert h.handle(ITEMS[2])[0].type == mavlink.MAV_MISSION_ACCEPTED


def test_silence_is_retried_then_cancelled_leaving_the_old_mission():
    h = Harness()
    upload(h, ITEMS[:2])
    old = h.server.mission
    h.handle(count(3), now_s=100.0)
    h.handle(ITEMS[0], now_s=100.0)
    t, re_requests = 100.0, 0
    for _ in range(MAX_RETRIES):
        t += ITEM_TIMEOUT_S + 0.01
        h.tick(t)
        msgs = h.take()
        assert [(m.get_type(), m.seq) for m in msgs] == [("MISSION_REQUEST_INT", 1)]
        re_requests += 1
    h.tick(t + 0.5)  # not yet: the last retry's timeout has not run out
    assert h.take() == []
    h.tick(t + ITEM_TIMEOUT_S + 0.01)
    assert [(m.get_type(), m.type) for m in h.take()] == [("MISSION_ACK", mavlink.MAV_MISSION_OPERATION_CANCELLED)]
    assert h.server.mission is old and not h.server.uploading
    assert any("timed out" in t for t in h.texts)


@pytest.mark.parametrize("bad, result", [
    (item(1, (400.0, 400.0)), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (item(1, (0.0, 9000.0)), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (item(1, (9000.0, 0.0)), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
    (item(1, (0.0, 0.0), command=mavlink.MAV_CMD_NAV_LAND), mavlink.MAV_MISSION_UNSUPPORTED),
    (item(1, (0.0, 0.0), frame=mavlink.MAV_FRAME_BODY_FRD), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
])
def test_refusals_cancel_the_transfer_with_their_result(bad, result):
    h = Harness()
    upload(h, ITEMS)
    old = h.server.mission
    h.handle(count(3))
    h.handle(ITEMS[0])
    replies = h.handle(bad)
    assert [(m.get_type(), m.type) for m in replies] == [("MISSION_ACK", result)]
    assert h.server.mission is old and not h.server.uploading
    assert h.texts[-1].startswith("Mission refused: item 1")


def test_second_client_is_denied_while_an_upload_runs_and_a_client_may_cancel():
    h = Harness()
    h.handle(count(3))
    assert h.handle(count(2), OTHER)[0].type == mavlink.MAV_MISSION_DENIED
    h.handle(ITEMS[0])
    h.handle(mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert not h.server.uploading and h.commits == []


def test_too_many_items_and_other_mission_types():
    h = Harness()
    assert h.handle(count(100_000))[0].type == mavlink.MAV_MISSION_NO_SPACE
    assert h.handle(count(3, mavlink.MAV_MISSION_TYPE_FENCE))[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    reply = h.handle(mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_RALLY))
    assert (reply[0].get_type(), reply[0].count) == ("MISSION_COUNT", 0)


def test_a_save_failure_refuses_the_upload():
    h = Harness(fail_commit=True)
    assert upload(h, ITEMS)[0].type == mavlink.MAV_MISSION_ERROR
    assert h.server.mission.count == 0


def test_lost_final_ack_is_repeated():
    h = Harness()
    upload(h, ITEMS)
    assert [(m.get_type(), m.type) for m in h.handle(ITEMS[2])] == [("MISSION_ACK", mavlink.MAV_MISSION_ACCEPTED)]
    assert len(h.commits) == 1


def test_download_gives_home_as_item_0_and_answers_legacy_requests():
    h = Harness()
    upload(h, ITEMS)
    reply = h.handle(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert reply[0].count == 3
    first = h.handle(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0))[0]
    assert (first.get_type(), first.x, first.y) == ("MISSION_ITEM_INT", 300_000_000, 1_220_000_000)
    legacy = h.handle(mavlink.MAVLink_mission_request_message(1, 1, 1, 0))[0]
    assert legacy.get_type() == "MISSION_ITEM"
    assert legacy.x == pytest.approx(ITEMS[1].x * 1e-7) and legacy.y == pytest.approx(ITEMS[1].y * 1e-7)
    assert h.handle(mavlink.MAVLink_mission_request_int_message(1, 1, 7, 0))[0].type == \
        mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_legacy_upload_gets_legacy_requests():
    h = Harness()
    h.handle(count(2))
    lat, lon = GEO.to_latlon_deg(-500.0, 0.0)
    msg = mavlink.MAVLink_mission_item_message(1, 1, 0, mavlink.MAV_FRAME_GLOBAL, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0)
    assert h.handle(msg)[0].get_type() == "MISSION_REQUEST"
    msg = mavlink.MAVLink_mission_item_message(1, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0,
                                               lat, lon, 0)
    assert h.handle(msg)[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert h.server.mission.waypoints_xy_m[0] == pytest.approx((-500.0, 0.0), abs=0.05)


def test_clear_and_messages_for_others():
    h = Harness()
    upload(h, ITEMS)
    assert h.server.handle(mavlink.MAVLink_mission_count_message(7, 1, 2, 0), GCS, 0.0) == []  # not ours
    assert h.handle(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert h.server.mission.count == 0 and h.server.handle(
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), GCS, 0.0) == []


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=3), max_size=12))
def test_any_delivery_order_commits_all_or_nothing(seqs):
    items = ITEMS + [item(3, (-800.0, 100.0))]
    h = Harness()
    h.handle(count(len(items)))
    for seq in seqs:
        h.handle(items[seq])
    if h.commits:
        assert [it.x for it in h.commits[-1].items] == [it.x for it in items]
    else:
        assert h.server.mission.count == 0


def test_build_mission_checks_sequence():
    from autopilot.mavlink.mission_items import MissionItemInt as MissionItem
    from autopilot.mavlink.mission_server import MissionRefusal
    items = [MissionItem.from_message(ITEMS[0]), MissionItem.from_message(ITEMS[2])]
    with pytest.raises(MissionRefusal):
        build_mission(items, _chart(), version=1)


# ------------------------------------------------------------------------------------------------
# the client: MissionUpload and upload_items
# ------------------------------------------------------------------------------------------------
def _wire_items():
    from autopilot.mavlink.mission_items import MissionItemInt
    return [MissionItemInt.from_message(m) for m in ITEMS]


def test_the_upload_machine_answers_requests_and_ends_on_the_ack():
    from autopilot.mavlink.mission_client import MissionUpload
    up = MissionUpload(_wire_items(), target_system=1, target_component=1, timeout_s=1.5, retries=2)
    [msg] = up.start(10.0)
    assert (msg.get_type(), msg.count, up.next_timer()) == ("MISSION_COUNT", 3, 11.5)
    [msg] = up.receive(mavlink.MAVLink_mission_request_int_message(255, 190, 2, 0), 11.0)
    assert (msg.get_type(), msg.seq, up.next_timer()) == ("MISSION_ITEM_INT", 2, 12.5)
    [msg] = up.receive(mavlink.MAVLink_mission_request_message(255, 190, 0, 0), 11.1)
    assert msg.get_type() == "MISSION_ITEM"  # the legacy request gets the legacy item
    assert up.receive(mavlink.MAVLink_mission_request_int_message(255, 190, 7, 0), 11.2) == []  # never offered
    assert up.receive(mavlink.MAVLink_mission_ack_message(255, 190, 0, 1), 11.3) == []  # another mission type
    assert up.receive(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0), 11.4) == []
    assert up.done and up.accepted and up.next_timer() is None


def test_the_upload_machine_retries_then_cancels_on_silence():
    from autopilot.mavlink.mission_client import MissionUpload, TransferTimeout
    up = MissionUpload(_wire_items(), target_system=1, target_component=1, timeout_s=1.5, retries=2)
    up.start(0.0)
    assert up.handle_timer(1.4) == []
    sent = []
    while (t := up.next_timer()) is not None:
        sent += [(t, m.get_type()) for m in up.handle_timer(t)]
    assert sent == [(1.5, "MISSION_COUNT"), (3.0, "MISSION_COUNT"), (4.5, "MISSION_ACK")]
    assert isinstance(up.error, TransferTimeout) and up.error.last_type == "MISSION_COUNT"


def test_upload_items_runs_the_machine_against_a_server():
    import asyncio

    from autopilot.mavlink.mission_client import TransferRefused, upload_items

    async def upload(server, items):
        replies: asyncio.Queue = asyncio.Queue()

        def send(msg):
            for out in server.handle(msg, GCS, 0.0):
                if isinstance(out, Reply):
                    replies.put_nowait(out.message)

        async def receive(timeout_s):
            async with asyncio.timeout(timeout_s):
                return await replies.get()

        await upload_items(items, send=send, receive=receive, target_system=1, target_component=1,
                           timeout_s=0.05, retries=1)

    h = Harness()
    asyncio.run(upload(h.server, _wire_items()))
    assert len(h.commits) == 1 and h.server.mission.count == 3
    from dataclasses import replace
    on_land = _wire_items()[:1] + [replace(_wire_items()[1], x=item(1, (400.0, 400.0)).x, y=item(1, (400.0, 400.0)).y)]
    with pytest.raises(TransferRefused) as refused:
        asyncio.run(upload(Harness().server, on_land))
    assert refused.value.result == mavlink.MAV_MISSION_INVALID_PARAM5_X
