"""MAVLink 2 over UDP on asyncio: pymavlink's codec on an asyncio datagram endpoint.

Every process of the fleet (vessel autopilots, the simulator, the ground station) talks through
:class:`MavEndpoint`: ``datagram_received`` feeds pymavlink's ``parse_buffer`` and hands each
decoded message to a callback; nothing blocks the event loop (no ``mavutil`` ``recv_match``).
A datagram that is not valid MAVLink is counted and dropped, never raised. UDP keeps message
boundaries, so the parser is reset after every datagram: a truncated frame cannot poison the
next one.

Decoding: a datagram of whole frames of known messages, unsigned (or, for an endpoint with a
key, signed) is decoded at once (:func:`autopilot.mavlink.codec.decode_datagram`); anything
else (an unknown message id, a bad length or CRC, bytes that are not MAVLink, an unsigned
frame at an endpoint with a key) goes to ``parse_buffer`` with robust parsing.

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
dialect; :func:`autopilot.mavlink.codec.frame_of` for frames given by constructor arguments).

Signing (:mod:`autopilot.mavlink.signing`): an endpoint given a
:class:`~autopilot.mavlink.signing.SigningSetup` (at :meth:`MavEndpoint.open` or later with
:meth:`MavEndpoint.set_signing`) signs every frame it sends with its key, link id and a
timestamp kept at or above the wall clock's, and accepts only messages signed with the key
(RADIO_STATUS and RADIO excepted) whose timestamps move forward per stream; every datagram then
is checked as pymavlink checks it (the fast path takes a datagram of signed frames only and
checks each with pymavlink's ``check_signature``; anything unsigned goes to pymavlink's parser).
What the policy refuses is counted in :attr:`LinkStats.signing_refused`, not as invalid.
An optional :class:`autopilot.mavlink.tlog.TlogWriter` records every message in and out.
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.codec import decode_datagram, frame_of
from autopilot.mavlink.signing import SigningMAVLink, SigningSetup, apply_signing, signing_timestamp
from autopilot.mavlink.tlog import TlogWriter

Address = tuple[str, int]
MessageHandler = Callable[[mavlink.MAVLink_message, Address], None]

#: The most datagrams one wake reads from the socket before the event loop runs other work.
MAX_DATAGRAMS_PER_WAKE = 256
#: The largest UDP datagram read (the largest a UDP/IPv4 socket can receive).
MAX_DATAGRAM_BYTES = 65_535
#: Receive buffer asked for by an endpoint woken at intervals, which must hold an interval's
#: traffic (the kernel caps it at net.core.rmem_max), bytes.
PACED_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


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
    #: messages refused by the signing policy (unsigned, wrongly signed, replayed)
    signing_refused: int = 0

    def as_dict(self) -> dict[str, int | dict[str, int]]:
        """The counters as plain JSON-able values (``by_type_in`` sorted by type)."""
        return {"datagrams_in": self.datagrams_in, "bytes_in": self.bytes_in, "wakes": self.wakes,
                "messages_in": self.messages_in,
                "invalid_datagrams": self.invalid_datagrams, "datagrams_out": self.datagrams_out,
                "bytes_out": self.bytes_out, "messages_out": self.messages_out, "send_errors": self.send_errors,
                "signing_refused": self.signing_refused, "by_type_in": dict(sorted(self.by_type_in.items()))}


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
        signing: SigningSetup | None = None,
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
        self.mav = SigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.set_signing(signing)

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
        signing: SigningSetup | None = None,
    ) -> "MavEndpoint":
        """Bind ``local_addr`` (or an ephemeral loopback port) and return the endpoint.

        ``remote_addr`` is where :meth:`send` goes when no address is given; without it, a
        reply goes to whoever sent last. ``wake_interval_s`` (wall s, >= 0, ``math.inf`` for
        never): the shortest time between two wakes of this endpoint by incoming datagrams (see
        the module's docstring); 0, the default, reads each datagram as it comes. Raises
        OSError if the address cannot be bound, ValueError for a bad ``wake_interval_s``.
        ``signing``: sign and check with this key and link id (None: unsigned, as MAVLink 2
        without signing)."""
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
                            tlog=tlog, name=name, sock=sock, wake_interval_s=wake_interval_s,
                            signing=signing),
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

    def set_signing(self, setup: SigningSetup | None) -> None:
        """Sign (and require signatures) with ``setup`` from now on; None: unsigned again."""
        apply_signing(self.mav, setup)

    @property
    def signing_timestamp(self) -> int:
        """The timestamp the next signed frame gets (10 us units since 2015; 0 unsigned)."""
        return self.mav.signing.timestamp if self.mav.signing.secret_key is not None else 0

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
        signing = self.mav.signing
        rejected_before = signing.reject_count
        # with a key, the fast path takes only signed frames (and checks them as pymavlink
        # does); an unsigned frame always goes to pymavlink's parser, which applies the policy
        msgs = decode_datagram(data, self.mav)
        slow = msgs is None
        if slow:
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises a few non-MAVError types on hostile input
                msgs = None
            finally:
                self._reset_parser()
        refused = signing.reject_count - rejected_before
        self.stats.signing_refused += refused
        if msgs is None:
            self.stats.invalid_datagrams += 1
            return
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        # refused frames are BAD_DATA in the slow path's list, left out of the fast path's
        if len(good) + (refused if slow else 0) != len(msgs) or not (msgs or refused):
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
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2  # as pymavlink starts a parse
        self.mav.have_prefix_error = False

    # -- sending ------------------------------------------------------------------------------
    def _pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """The frame of ``msg`` with this endpoint's next sequence number (pymavlink's ``pack``
        uses ``mav.seq`` but, unlike its ``MAVLink.send``, does not advance it); signed if the
        endpoint signs, its timestamp first raised to the wall clock's."""
        self._refresh_signing_clock()
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def _refresh_signing_clock(self) -> None:
        """A signed frame's timestamp is never behind the wall clock (MAVProxy raises it every
        10 s only): a receiver takes a new stream only within 60 s of its own timestamp, and a
        vessel just restarted is up to 60 s ahead (its stored timestamp + 60 s), so a sender
        lagging the clock would be refused by it."""
        signing = self.mav.signing
        if signing.sign_outgoing:
            signing.timestamp = max(signing.timestamp, signing_timestamp(time.time()))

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

    def send_args_together(self, items: list[tuple[type, tuple | list]], addr: Address | None = None, *,
                           prefix: list[bytes] | None = None) -> None:
        """As :meth:`send_together`, for messages given as (message class, constructor
        arguments): framed by :func:`frame_of` without building the message objects (the
        simulator's two HIL messages per vessel per step), signed as :meth:`send` signs.
        ``prefix``: whole MAVLink frames of other senders, sent as they are (not re-framed nor
        re-signed: the simulator's radio deliveries) at the head of the same datagram."""
        self._refresh_signing_clock()
        frames = list(prefix) if prefix else []
        for msgtype, args in items:
            frames.append(frame_of(self.mav, msgtype, args))
            self.mav.seq = (self.mav.seq + 1) % 256
        self._send_datagram(frames, addr)

    def send_frames(self, frames: list[bytes], addr: Address | None = None) -> None:
        """Whole MAVLink frames (of any sender), as they are, in one datagram."""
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
