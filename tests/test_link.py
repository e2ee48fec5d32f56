"""The MAVLink-over-asyncio-UDP endpoint: round trip, garbage, tlog format."""

from __future__ import annotations

import asyncio
import math
import random
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.codec import decode_datagram, frame_of
from autopilot.mavlink.link import MavEndpoint, parse_udp_url
from autopilot.mavlink.tlog import TlogWriter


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


# -- the fast decoder: the same messages as pymavlink's parser -----------------------------------
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _random_args(msgtype, rng) -> list:
    """Constructor arguments of ``msgtype`` with random field values (finite floats, ASCII
    text); ``rng`` a ``random.Random``."""
    args = []
    for i, ftype in enumerate(msgtype.fieldtypes):  # constructor order; array lengths are in wire order
        n = msgtype.array_lengths[msgtype.orders[i]]

        def one():
            if ftype in ("float", "double"):
                return float(np.float32(rng.uniform(-1e6, 1e6)))
            lo, hi = _INT_RANGES[ftype]
            return rng.randint(lo, hi)
        if ftype == "char":
            args.append(bytes(rng.randint(32, 126) for _ in range(rng.randint(0, max(n, 1)))))
        elif n:
            args.append([one() for _ in range(n)])
        else:
            args.append(one())
    return args


def _random_message(msgtype, rng):
    return msgtype(*_random_args(msgtype, rng))


@settings(max_examples=300, deadline=None)
@given(msgid=st.sampled_from(sorted(mavlink.mavlink_map)), seed=st.integers(0, 2**32 - 1),
       v1=st.booleans(), seq=st.integers(0, 255))
def test_the_fast_decoder_builds_what_pymavlink_builds(msgid, seed, v1, seq):
    msgtype = mavlink.mavlink_map[msgid]
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=rng.randint(1, 254), srcComponent=rng.randint(0, 255))
    mav.seq = seq
    v1 = v1 and msgid < 256  # MAVLink 1 carries only 8-bit message ids
    frames = [_random_message(msgtype, rng).pack(mav, force_mavlink1=v1) for _ in range(2)]
    data = b"".join(frames)
    fast = decode_datagram(data)
    slow = mavlink.MAVLink(None).parse_buffer(data)
    assert fast is not None and len(fast) == len(slow) == 2
    for a, b in zip(fast, slow):
        assert type(a) is type(b)
        assert a.to_dict() == b.to_dict()
        assert a.get_msgbuf() == b.get_msgbuf() and a.get_crc() == b.get_crc() and a.get_payload() == b.get_payload()
        assert vars(a.get_header()) == vars(b.get_header())


def test_the_fast_decoder_leaves_what_it_does_not_know_to_pymavlink():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = mav.heartbeat_encode(1, 2, 3, 4, 5).pack(mav)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    unknown_id = bytes([0xFD, 0, 0, 0, 0, 1, 1, 0x39, 0x30, 0, 0, 0])
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    signed = mav.heartbeat_encode(1, 2, 3, 4, 5).pack(mav)
    for data in (bad_crc, good[:-3], good + b"\x00", unknown_id, good + signed, b"garbage"):
        assert decode_datagram(data) is None
    assert [m.get_type() for m in decode_datagram(good + good)] == ["HEARTBEAT", "HEARTBEAT"]


def test_each_message_sent_has_the_next_sequence_number():
    async def run():
        seqs = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: seqs.append(m.get_seq()))
        tx = await MavEndpoint.open(sysid=1)
        tx.mav.seq = 254
        tx.send(_heartbeat(tx), rx.local_addr)
        tx.send_together([_heartbeat(tx), _heartbeat(tx)], rx.local_addr)
        tx.send_to_all(_heartbeat(tx), [rx.local_addr, rx.local_addr])  # a broadcast: one number
        await _until(lambda: len(seqs) == 5)
        for ep in (tx, rx):
            ep.close()
            await ep.wait_closed()
        return seqs

    assert asyncio.run(run()) == [254, 255, 0, 1, 1]


@settings(max_examples=200, deadline=None)
@given(msgid=st.sampled_from(sorted(mavlink.mavlink_map)), seed=st.integers(0, 2**32 - 1), seq=st.integers(0, 255))
def test_frame_of_is_what_pymavlink_packs(msgid, seed, seq):
    msgtype = mavlink.mavlink_map[msgid]
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=rng.randint(1, 254), srcComponent=rng.randint(0, 255))
    mav.seq = seq
    args = _random_args(msgtype, rng)
    assert frame_of(mav, msgtype, args) == msgtype(*args).pack(mav)
    assert mav.seq == seq  # frame_of leaves the numbering to its caller


def test_send_args_together_sends_what_send_together_sends():
    async def run():
        got = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: got.append(m))
        tx = await MavEndpoint.open(sysid=250)
        items = [(mavlink.MAVLink_heartbeat_message, (1, 2, 3, 4, 5, 3)),
                 (mavlink.MAVLink_system_time_message, (123456789, 42))]
        tx.send_args_together(items, rx.local_addr)
        tx.send_together([msgtype(*args) for msgtype, args in items], rx.local_addr)
        await _until(lambda: len(got) == 4)
        stats = tx.stats
        for ep in (tx, rx):
            ep.close()
            await ep.wait_closed()
        return got, stats

    got, stats = asyncio.run(run())
    assert [m.to_dict() for m in got[:2]] == [m.to_dict() for m in got[2:]]
    assert [m.get_seq() for m in got] == [0, 1, 2, 3]
    assert (stats.datagrams_out, stats.messages_out) == (2, 4)


def test_a_free_fleet_keeps_its_ports_below_the_kernels_ephemeral_range(tmp_path):
    from autopilot.ports import ephemeral_port_low, free_fleet_ports

    top = ephemeral_port_low()
    for _ in range(20):
        ports = free_fleet_ports(sysids=range(1, 61))
        assert 14_500 + 1000 <= ports.sim_hil and ports.vessel_peer(60) < top
    (tmp_path / "range").write_text("40000\t60999\n")
    assert ephemeral_port_low(str(tmp_path / "range")) == 40000
    assert ephemeral_port_low(str(tmp_path / "missing")) == 32768
