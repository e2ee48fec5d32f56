"""MAVLink 2 over UDP on asyncio: pymavlink's codec on an asyncio datagram endpoint.

Every process of the fleet (vessel autopilots, the simulator, the ground station) talks through
:class:`MavEndpoint`: ``datagram_received`` feeds pymavlink's ``parse_buffer`` and hands each
decoded message to a callback; nothing blocks the event loop (no ``mavutil`` ``recv_match``).
A datagram that is not valid MAVLink is counted and dropped, never raised. UDP keeps message
boundaries, so the parser is reset after every datagram: a truncated frame cannot poison the
next one.

Decoding: a datagram holds whole frames, so it is cut into frames at their length fields and
each unsigned frame of a known message is checked (CRC with the message's CRC_EXTRA) and
unpacked with pymavlink's own message class and struct (:func:`decode_datagram`), the same
message object pymavlink's ``decode`` builds, in about a third of the time of its byte-by-byte
``parse_buffer``; anything else (a signed frame, an unknown message id, a bad length or CRC,
bytes that are not MAVLink) goes to ``parse_buffer`` with robust parsing, as before.

Receiving: each wake of the event loop reads every datagram queued on the socket (up to
:data:`MAX_DATAGRAMS_PER_WAKE`), in order, so a burst costs one loop iteration rather than one
per datagram. An endpoint opened with ``wake_interval_s`` > 0 is woken at most once per that
interval (after a wake it stops listening for the interval, then reads what queued meanwhile
in one go): for a receiver that needs no datagram the moment it comes, such as a ground
station's display, which would otherwise wake, and make the machine switch to it, for every
telemetry message; a datagram after a quiet interval is still read at once. With
``wake_interval_s=math.inf`` the endpoint is never woken: its owner pulls with
:meth:`MavEndpoint.read_pending` when it wants the news (e.g. just before a control step).

Sending encodes with the endpoint's own sysid/compid and sequence number (MAVLink 2, common
dialect). An optional :class:`TlogWriter` records every message in and out in the ``.tlog``
format that pymavlink's ``mavlogdump.py``, MAVExplorer and QGroundControl read: an 8-byte
big-endian timestamp in microseconds since the Unix epoch, then the raw frame.
"""

from __future__ import annotations

import asyncio
import functools
import math
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from pymavlink.dialects.v20 import common as mavlink

try:  # pymavlink's own choice of CRC (autopilot.mavlink.link needs no more than pymavlink does)
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - pymavlink falls back to its pure-Python CRC too
    def _crc16(data: bytes, initial: int = 0xFFFF) -> int:
        crc = mavlink.x25crc()
        crc.crc = initial
        crc.accumulate(data)
        return crc.crc

Address = tuple[str, int]
MessageHandler = Callable[[mavlink.MAVLink_message, Address], None]

_HEADER_LEN_V1 = 6
#: The most datagrams one wake reads from the socket before the event loop runs other work.
MAX_DATAGRAMS_PER_WAKE = 256
#: The largest UDP datagram read (the largest a UDP/IPv4 socket can receive).
MAX_DATAGRAM_BYTES = 65_535
#: Receive buffer asked for by an endpoint woken at intervals, which must hold an interval's
#: traffic (the kernel caps it at net.core.rmem_max), bytes.
PACED_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


_MAGIC_V1 = mavlink.PROTOCOL_MARKER_V1
_MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
_HEADER_LEN_V2 = 10
_CRC_LEN = 2


@dataclass(frozen=True)
class _DecodePlan:
    """How to build one message type from its unpacked payload: the message class, its struct,
    CRC_EXTRA, and per constructor argument the index of its first item in the unpacked tuple
    and its item count (0: a scalar, 1: a char field, n > 1: an array), as pymavlink's
    ``MAVLink.decode`` orders them."""

    msgtype: type
    unpacker: struct.Struct
    crc_extra: bytes
    fields: tuple[tuple[int, int], ...]


@functools.cache
def _decode_plan(msgid: int) -> _DecodePlan | None:
    msgtype = mavlink.mavlink_map.get(msgid)
    if msgtype is None:
        return None
    lengths = msgtype.lengths
    fields = []
    for i, order in enumerate(msgtype.orders):
        tip = sum(lengths[:order])
        if msgtype.fieldtypes[i] == "char":
            fields.append((tip, 1))
        else:
            fields.append((tip, lengths[order] if lengths[order] > 1 else 0))
    return _DecodePlan(msgtype=msgtype, unpacker=msgtype.unpacker, crc_extra=bytes((msgtype.crc_extra,)),
                       fields=tuple(fields))


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def frame_of(mav: mavlink.MAVLink, msgtype: type, args: tuple | list) -> bytes:
    """The unsigned MAVLink 2 frame of ``msgtype(*args)`` with ``mav``'s sequence number and
    identity, byte for byte what ``msgtype(*args).pack(mav)`` gives (payload packed with the
    class's own struct in its wire order, trailing zeros trimmed, CRC with its CRC_EXTRA),
    without building the message object; ``mav.seq`` is not advanced."""
    wire: list = [None] * len(args)
    for i, order in enumerate(msgtype.orders):
        wire[order] = args[i]
    flat: list = []
    for value in wire:
        if isinstance(value, list):
            flat.extend(value)
        else:
            flat.append(value)
    payload = msgtype.unpacker.pack(*flat)
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 trims trailing zeros (keeps one byte)
    msgid = msgtype.id
    header = _HEADER_V2.pack(_MAGIC_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                             msgid & 0xFFFF, msgid >> 16)
    body = header + payload
    return body + _CRC.pack(_crc16(body[1:] + bytes((msgtype.crc_extra,))))


def decode_datagram(data: bytes) -> list[mavlink.MAVLink_message] | None:
    """The messages of a datagram of whole, unsigned MAVLink 1/2 frames of known messages with
    good CRCs, as pymavlink's ``MAVLink.decode`` builds them (same class, fields, header,
    ``get_msgbuf()``, ``get_crc()``); None if anything in it is not that (the caller then
    parses it the slow, robust way)."""
    out = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _MAGIC_V2:
            if i + _HEADER_LEN_V2 + _CRC_LEN > n or data[i + 2]:  # too short, or signed/unknown flags
                return None
            mlen = data[i + 1]
            header_len = _HEADER_LEN_V2
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            seq, src, comp = data[i + 4], data[i + 5], data[i + 6]
        elif magic == _MAGIC_V1:
            if i + _HEADER_LEN_V1 + _CRC_LEN > n:
                return None
            mlen = data[i + 1]
            header_len = _HEADER_LEN_V1
            seq, src, comp, msgid = data[i + 2], data[i + 3], data[i + 4], data[i + 5]
        else:
            return None
        end = i + header_len + mlen + _CRC_LEN
        plan = _decode_plan(msgid)
        if end > n or plan is None:
            return None
        frame = data[i:end]
        crc = frame[-2] | frame[-1] << 8
        if _crc16(frame[1:-2] + plan.crc_extra) != crc:
            return None
        payload = frame[header_len:-2]
        size = plan.unpacker.size
        if mlen < size:
            payload += bytes(size - mlen)  # MAVLink 2 trims trailing zeros
        elif mlen > size:
            payload = payload[:size]  # fields of a newer dialect: not ours
        t = plan.unpacker.unpack(payload)
        args = [t[tip] if count == 0 else (t[tip].rstrip(b"\x00") if count == 1 else list(t[tip:tip + count]))
                for tip, count in plan.fields]
        try:
            msg = plan.msgtype(*args)
        except Exception:  # as pymavlink's decode: a payload its class refuses is bad data
            return None
        msg._msgbuf = bytearray(frame)
        msg._payload = frame[6:-2]
        msg._crc = crc
        msg._header = mavlink.MAVLink_header(msgid, 0, frame[3] if magic == _MAGIC_V2 else 0, mlen, seq, src, comp)
        out.append(msg)
        i = end
    return out


_TLOG_STAMP = struct.Struct(">Q")


def _unix_time_us() -> int:
    """Microseconds since the Unix epoch (the tlog's timestamp)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Append MAVLink frames to a ``.tlog`` file (timestamp, then the frame)."""

    def __init__(self, path: Path, *, clock_us: Callable[[], int] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: BinaryIO | None = open(path, "ab")  # buffered: one system call per 8 KiB
        self._clock_us = clock_us or _unix_time_us

    def write(self, frame: bytes | bytearray) -> None:
        if self._file is not None:
            self._file.write(_TLOG_STAMP.pack(self._clock_us()))
            self._file.write(frame)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass(kw_only=True)
class LinkStats:
    """Counters of one endpoint; ``invalid_datagrams`` counts what was not valid MAVLink;
    bytes are UDP payload bytes (MAVLink frames), not counting IP/UDP headers."""

    datagrams_in: int = 0
    messages_in: int = 0
    invalid_datagrams: int = 0
    messages_out: int = 0
    send_errors: int = 0
    by_type_in: dict[str, int] = field(default_factory=dict)
    bytes_in: int = 0
    #: times the event loop woke this endpoint for incoming datagrams (each wake reads them all)
    wakes: int = 0
    datagrams_out: int = 0
    bytes_out: int = 0

    def as_dict(self) -> dict[str, int | dict[str, int]]:
        """The counters as plain JSON-able values (``by_type_in`` sorted by type)."""
        return {"datagrams_in": self.datagrams_in, "bytes_in": self.bytes_in, "wakes": self.wakes,
                "messages_in": self.messages_in,
                "invalid_datagrams": self.invalid_datagrams, "datagrams_out": self.datagrams_out,
                "bytes_out": self.bytes_out, "messages_out": self.messages_out, "send_errors": self.send_errors,
                "by_type_in": dict(sorted(self.by_type_in.items()))}


class MavEndpoint(asyncio.DatagramProtocol):
    """One UDP socket speaking MAVLink 2; open with :meth:`open`.

    ``on_message(msg, addr)`` is called in the event loop for each decoded message. A handler
    that raises is a bug in this program, not bad input: the exception goes to the event loop's
    exception handler (logged with its traceback; a process may install one that shuts down),
    never silently swallowed (the datagrams after it stay queued for the next wake).
    """

    def __init__(
        self,
        *,
        sysid: int,
        compid: int,
        on_message: MessageHandler | None,
        default_remote: Address | None,
        tlog: TlogWriter | None,
        name: str,
        sock: socket.socket | None = None,
        wake_interval_s: float = 0.0,
    ) -> None:
        self.name = name
        self.sysid = sysid
        self.compid = compid
        self.default_remote = default_remote
        self.last_remote: Address | None = None
        self.stats = LinkStats()
        self._on_message = on_message
        self._tlog = tlog
        self._transport: asyncio.DatagramTransport | None = None
        self._sock = sock
        self._wake_interval_s = wake_interval_s
        self._resume_handle: asyncio.TimerHandle | None = None
        self._closed = asyncio.get_running_loop().create_future()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True

    # -- life cycle ---------------------------------------------------------------------------
    @classmethod
    async def open(
        cls,
        *,
        sysid: int,
        compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        local_addr: Address | None = None,
        remote_addr: Address | None = None,
        on_message: MessageHandler | None = None,
        tlog: TlogWriter | None = None,
        name: str = "link",
        wake_interval_s: float = 0.0,
    ) -> "MavEndpoint":
        """Bind ``local_addr`` (or an ephemeral loopback port) and return the endpoint.

        ``remote_addr`` is where :meth:`send` goes when no address is given; without it, a
        reply goes to whoever sent last. ``wake_interval_s`` (wall s, >= 0, ``math.inf`` for
        never): the shortest time between two wakes of this endpoint by incoming datagrams (see
        the module's docstring); 0, the default, reads each datagram as it comes. Raises
        OSError if the address cannot be bound, ValueError for a bad ``wake_interval_s``."""
        if not wake_interval_s >= 0.0:
            raise ValueError(f"wake_interval_s must be >= 0 s (or math.inf), got {wake_interval_s!r}")
        host, port = local_addr or ("127.0.0.1", 0)
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, 0, socket.SOCK_DGRAM, 0, socket.AI_PASSIVE)[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if wake_interval_s > 0.0:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, PACED_RECEIVE_BUFFER_BYTES)
            sock.bind(sockaddr)
            loop = asyncio.get_running_loop()
            _, protocol = await loop.create_datagram_endpoint(
                lambda: cls(sysid=sysid, compid=compid, on_message=on_message, default_remote=remote_addr,
                            tlog=tlog, name=name, sock=sock, wake_interval_s=wake_interval_s),
                sock=sock,
            )
        except BaseException:
            sock.close()
            raise
        if math.isinf(wake_interval_s):
            protocol._transport.pause_reading()  # never woken: the owner pulls with read_pending()
        return protocol

    @property
    def local_addr(self) -> Address:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[:2]

    def set_handler(self, on_message: MessageHandler | None) -> None:
        self._on_message = on_message

    def close(self) -> None:
        if self._resume_handle is not None:
            self._resume_handle.cancel()
            self._resume_handle = None
        if self._transport is not None:
            self._transport.close()

    async def wait_closed(self) -> None:
        await self._closed

    async def __aenter__(self) -> "MavEndpoint":
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()
        await self.wait_closed()

    # -- asyncio.DatagramProtocol -------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None
        if not self._closed.done():
            self._closed.set_result(None)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a peer that is not up yet: expected on loopback, counted.
        self.stats.send_errors += 1

    def datagram_received(self, data: bytes, addr: Address) -> None:
        """The event loop's wake: this datagram, then every other one queued on the socket."""
        self.stats.wakes += 1
        if self._wake_interval_s > 0.0 and self._transport is not None and not math.isinf(self._wake_interval_s):
            self._transport.pause_reading()
            self._resume_handle = asyncio.get_running_loop().call_later(self._wake_interval_s, self._resume)
        self._handle_datagram(data, addr)
        self.read_pending(limit=MAX_DATAGRAMS_PER_WAKE - 1)

    def read_pending(self, *, limit: int = MAX_DATAGRAMS_PER_WAKE) -> int:
        """Read and hand over the datagrams queued on the socket now, at most ``limit``;
        returns how many were read. Never blocks."""
        if self._sock is None or self._transport is None:
            return 0
        n = 0
        while n < limit:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # an ICMP error of an earlier send, as the transport reports it
                self.error_received(exc)
                n += 1
                continue
            n += 1
            self._handle_datagram(data, addr)
        return n

    def _resume(self) -> None:
        self._resume_handle = None
        if self._transport is not None and not self._transport.is_closing():
            self._transport.resume_reading()  # what queued meanwhile wakes us at once

    def _handle_datagram(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        msgs = decode_datagram(data) if self.mav.signing.secret_key is None else None
        if msgs is None:
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises a few non-MAVError types on hostile input
                msgs = None
            finally:
                self._reset_parser()
        if msgs is None:
            self.stats.invalid_datagrams += 1
            return
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if len(good) != len(msgs) or not msgs:
            self.stats.invalid_datagrams += 1
        if not good:
            return
        self.last_remote = addr
        for msg in good:
            self.stats.messages_in += 1
            mtype = msg.get_type()
            self.stats.by_type_in[mtype] = self.stats.by_type_in.get(mtype, 0) + 1
            if self._tlog is not None:
                self._tlog.write(bytes(msg.get_msgbuf()))
            if self._on_message is not None:
                self._on_message(msg, addr)

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = _HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    # -- sending ------------------------------------------------------------------------------
    def _pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """The frame of ``msg`` with this endpoint's next sequence number (pymavlink's ``pack``
        uses ``mav.seq`` but, unlike its ``MAVLink.send``, does not advance it)."""
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def send(self, msg: mavlink.MAVLink_message, addr: Address | None = None) -> None:
        """Encode ``msg`` (an ``mavlink.MAVLink_*_message``) and send it to ``addr``, else the
        default remote, else whoever sent last. Without a destination nothing is sent."""
        dest = addr or self.default_remote or self.last_remote
        frame = self._pack(msg)
        if dest is None or self._transport is None:
            return
        self._transport.sendto(frame, dest)
        self.stats.messages_out += 1
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(frame)
        if self._tlog is not None:
            self._tlog.write(frame)

    def send_together(self, msgs: list[mavlink.MAVLink_message], addr: Address | None = None) -> None:
        """Encode ``msgs`` in order (one sequence number each) and send them in ONE datagram
        (a receiver's parser returns them in order, as it does for ArduPilot's batched UDP
        output): one system call and one wake-up of the receiver instead of one per message."""
        self._send_datagram([self._pack(msg) for msg in msgs], addr)

    def send_args_together(self, items: list[tuple[type, tuple | list]], addr: Address | None = None) -> None:
        """As :meth:`send_together`, for messages given as (message class, constructor
        arguments): framed by :func:`frame_of` without building the message objects (the
        simulator's two HIL messages per vessel per step). Unsigned only: an endpoint that signs
        builds the messages and packs them as :meth:`send_together` does."""
        if self.mav.signing.sign_outgoing:
            self.send_together([msgtype(*args) for msgtype, args in items], addr)
            return
        frames = []
        for msgtype, args in items:
            frames.append(frame_of(self.mav, msgtype, args))
            self.mav.seq = (self.mav.seq + 1) % 256
        self._send_datagram(frames, addr)

    def _send_datagram(self, frames: list[bytes], addr: Address | None) -> None:
        """``frames`` in one datagram to ``addr``, else the default remote, else whoever sent last."""
        dest = addr or self.default_remote or self.last_remote
        if dest is None or self._transport is None or not frames:
            return
        datagram = b"".join(frames)
        self._transport.sendto(datagram, dest)
        self.stats.messages_out += len(frames)
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(datagram)
        if self._tlog is not None:
            for frame in frames:
                self._tlog.write(frame)

    def send_to_all(self, msg: mavlink.MAVLink_message, addrs: list[Address]) -> None:
        """Encode once (one sequence number, as a broadcast) and send to every address."""
        if self._transport is None or not addrs:
            return
        frame = self._pack(msg)
        for dest in addrs:
            self._transport.sendto(frame, dest)
        self.stats.messages_out += len(addrs)
        self.stats.datagrams_out += len(addrs)
        self.stats.bytes_out += len(frame) * len(addrs)
        if self._tlog is not None:
            self._tlog.write(frame)


def parse_udp_url(url: str) -> tuple[str, Address]:
    """A pymavlink-style URL (``udpin:0.0.0.0:14550``, ``udpout:127.0.0.1:14561``,
    ``udp:HOST:PORT`` = udpin) to (mode, (host, port)); raises ValueError with a one-line
    message on anything else."""
    try:
        scheme, host, port_s = url.split(":")
        port = int(port_s)
    except ValueError:
        raise ValueError(f"{url!r} is not a MAVLink UDP URL such as udpin:0.0.0.0:14550 "
                         "or udpout:127.0.0.1:14561") from None
    scheme = {"udp": "udpin"}.get(scheme, scheme)
    if scheme not in ("udpin", "udpout") or not 0 < port < 65536:
        raise ValueError(f"{url!r}: use udpin:HOST:PORT or udpout:HOST:PORT with a port in 1-65535")
    return scheme, (host, port)
