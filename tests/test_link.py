"""The MAVLink-over-asyncio-UDP endpoint: round trip, garbage, tlog format."""

from __future__ import annotations

import asyncio
import math
import socket
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.link import MavEndpoint, TlogWriter, parse_udp_url


def _heartbeat(ep: MavEndpoint) -> mavlink.MAVLink_message:
    return ep.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 0)


async def _exchange(tmp_path):
    got: list[tuple[str, int]] = []
    a = await MavEndpoint.open(sysid=1, name="a", tlog=TlogWriter(tmp_path / "a.tlog"))
    b = await MavEndpoint.open(sysid=200, compid=190, on_message=lambda m, addr: got.append(
        (m.get_type(), m.get_srcSystem())))
    raw = await asyncio.get_running_loop().create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=b.local_addr)
    raw[0].sendto(b"\xfd\x09garbage-not-mavlink")
    bad_crc = bytearray(_heartbeat(a).pack(mavlink.MAVLink(None, srcSystem=9)))
    bad_crc[-1] ^= 0xFF
    raw[0].sendto(bytes(bad_crc))
    raw[0].sendto(bytes(range(256)))
    a.send(_heartbeat(a), b.local_addr)
    for _ in range(100):
        if got:
            break
        await asyncio.sleep(0.01)
    await asyncio.sleep(0.05)
    raw[0].close()
    stats = b.stats
    a.close(); b.close()
    await a.wait_closed(); await b.wait_closed()
    a._tlog.close()
    return got, stats


def test_round_trip_and_garbage_counted(tmp_path):
    got, stats = asyncio.run(_exchange(tmp_path))
    assert got == [("HEARTBEAT", 1)]
    assert stats.invalid_datagrams == 3
    assert stats.messages_in == 1


def test_tlog_is_timestamp_then_frame(tmp_path):
    asyncio.run(_exchange(tmp_path))
    data = (tmp_path / "a.tlog").read_bytes()
    (stamp_us,) = struct.unpack(">Q", data[:8])
    assert stamp_us > 1.6e15  # microseconds since the epoch
    parser = mavlink.MAVLink(None)
    msgs = parser.parse_buffer(data[8:])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]


async def _until(cond, *, timeout_s: float = 30.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not cond():
            await asyncio.sleep(0.005)


def _burst(to: tuple[str, int], n: int, *, first_seq: int = 0) -> None:
    """``n`` HEARTBEAT datagrams (seq first_seq...) sent at once from a plain socket: all
    queued at the receiver before its event loop runs again."""
    mav = mavlink.MAVLink(None, srcSystem=7)
    mav.seq = first_seq
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(n):
            s.sendto(mav.heartbeat_encode(0, 0, 0, 0, 0).pack(mav), to)
            mav.seq += 1


def test_a_burst_of_datagrams_is_read_in_one_wake_in_order():
    async def run():
        seqs = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: seqs.append(m.get_seq()))
        _burst(rx.local_addr, 5)
        await _until(lambda: len(seqs) == 5)
        rx.close()
        await rx.wait_closed()
        return seqs, rx.stats

    seqs, stats = asyncio.run(run())
    assert seqs == [0, 1, 2, 3, 4]
    assert stats.wakes == 1 and stats.datagrams_in == 5


def test_an_endpoint_woken_at_intervals_reads_at_once_then_in_batches():
    async def run():
        seqs = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: seqs.append(m.get_seq()), wake_interval_s=0.2)
        _burst(rx.local_addr, 1)
        await _until(lambda: len(seqs) == 1)  # the first datagram after a quiet time: read at once
        paused = not rx._transport.is_reading()
        _burst(rx.local_addr, 3, first_seq=1)  # queued while the endpoint does not listen
        await _until(lambda: len(seqs) == 4)
        rx.close()
        await rx.wait_closed()
        return seqs, rx.stats, paused

    seqs, stats, paused = asyncio.run(run())
    assert paused and seqs == [0, 1, 2, 3] and stats.wakes == 2


def test_an_endpoint_never_woken_is_read_by_its_owner():
    async def run():
        seqs = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: seqs.append(m.get_seq()), wake_interval_s=math.inf)
        _burst(rx.local_addr, 3)
        await asyncio.sleep(0.05)
        before = list(seqs)
        n = rx.read_pending()
        again = rx.read_pending()
        rx.close()
        await rx.wait_closed()
        return before, n, again, seqs, rx.stats

    before, n, again, seqs, stats = asyncio.run(run())
    assert before == [] and n == 3 and again == 0 and seqs == [0, 1, 2] and stats.wakes == 0


@pytest.mark.parametrize("interval", [-1.0, math.nan])
def test_a_bad_wake_interval_is_refused(interval):
    async def run():
        await MavEndpoint.open(sysid=9, wake_interval_s=interval)

    with pytest.raises(ValueError, match="wake_interval_s"):
        asyncio.run(run())


@pytest.mark.parametrize("url, expected", [
    ("udpin:0.0.0.0:14550", ("udpin", ("0.0.0.0", 14550))),
    ("udpout:127.0.0.1:14561", ("udpout", ("127.0.0.1", 14561))),
    ("udp:127.0.0.1:14550", ("udpin", ("127.0.0.1", 14550))),
])
def test_parse_udp_url(url, expected):
    assert parse_udp_url(url) == expected


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udpin:host", "udpout:127.0.0.1:0", "nonsense"])
def test_parse_udp_url_rejects(url):
    with pytest.raises(ValueError, match="udpin"):
        parse_udp_url(url)
