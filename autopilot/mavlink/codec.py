"""MAVLink 2 frames without message objects where it pays: :func:`frame_of` frames a message
from its constructor arguments, :func:`decode_datagram` decodes a datagram of whole frames.

Decoding: a datagram holds whole frames, so it is cut into frames at their length fields and
each unsigned frame of a known message is checked (CRC with the message's CRC_EXTRA) and
unpacked with pymavlink's own message class and struct, the same message object pymavlink's
``decode`` builds, in about a third of the time of its byte-by-byte ``parse_buffer``;
anything else (a signed frame, an unknown message id, a bad length or CRC, bytes that are not
MAVLink) is None, and the caller (:class:`autopilot.mavlink.link.MavEndpoint`) gives it to
``parse_buffer`` with robust parsing.

Encoding: :func:`frame_of` is byte for byte ``msgtype(*args).pack(mav)`` (common dialect,
MAVLink 2, unsigned).
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

try:  # pymavlink's own choice of CRC (this codec needs no more than pymavlink does)
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - pymavlink falls back to its pure-Python CRC too
    def _crc16(data: bytes, initial: int = 0xFFFF) -> int:
        crc = mavlink.x25crc()
        crc.crc = initial
        crc.accumulate(data)
        return crc.crc

_HEADER_LEN_V1 = 6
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
