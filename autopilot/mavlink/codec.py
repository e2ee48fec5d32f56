"""MAVLink 2 frames without message objects where it pays: :func:`frame_of` frames a message
from its constructor arguments, :func:`decode_datagram` decodes a datagram of whole frames.

Decoding: a datagram holds whole frames, so it is cut into frames at their length fields and
each frame of a known message is checked (CRC with the message's CRC_EXTRA) and unpacked with
pymavlink's own message class and struct, the same message object pymavlink's ``decode``
builds, in about a third of the time of its byte-by-byte ``parse_buffer``. Signed frames are
decoded so only for a receiver with a key, whose ``mav`` is given: every frame of the datagram
must then be signed, and each signature and timestamp is checked by pymavlink's own
``check_signature`` with pymavlink's accept rule (a frame that fails is refused unless the
receiver's ``allow_unsigned_callback`` lets its message through, and counted as pymavlink
counts it). Anything else (an unsigned frame for a receiver with a key, a signed one for a
receiver without, an unknown message id, a bad length or CRC, bytes that are not MAVLink) is
None, and the caller (:class:`autopilot.mavlink.link.MavEndpoint`) gives it to
``parse_buffer`` with robust parsing, which applies the same policy.

Encoding: :func:`frame_of` is byte for byte ``msgtype(*args).pack(mav)`` (common dialect,
MAVLink 2, signed when ``mav`` signs).
"""

from __future__ import annotations

import functools
import hashlib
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
_SIGN_HEAD = struct.Struct("<BQ")
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


def frame_of(mav: mavlink.MAVLink, msgtype: type, args: tuple | list) -> bytes:
    """The unsigned MAVLink 2 frame of ``msgtype(*args)`` with ``mav``'s sequence number and
    identity, byte for byte what ``msgtype(*args).pack(mav)`` gives (payload packed with the
    class's own struct in its wire order, trailing zeros trimmed, CRC with its CRC_EXTRA, signed
    as pymavlink signs when ``mav.signing.sign_outgoing``, advancing its timestamp), without
    building the message object; ``mav.seq`` is not advanced."""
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
    signing = mav.signing
    header = _HEADER_V2.pack(_MAGIC_V2, len(payload), _IFLAG_SIGNED if signing.sign_outgoing else 0, 0, mav.seq,
                             mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
    body = header + payload
    frame = body + _CRC.pack(_crc16(body[1:] + bytes((msgtype.crc_extra,))))
    if not signing.sign_outgoing:
        return frame
    # as pymavlink's sign_packet: link id, 48-bit timestamp, first 6 bytes of SHA-256(key + all before)
    frame += _SIGN_HEAD.pack(signing.link_id, signing.timestamp)[:7]
    signing.timestamp += 1
    return frame + hashlib.sha256(signing.secret_key + frame).digest()[:6]


def decode_datagram(data: bytes, mav: mavlink.MAVLink | None = None) -> list[mavlink.MAVLink_message] | None:
    """The messages of a datagram of whole MAVLink 1/2 frames of known messages with good CRCs,
    as pymavlink's ``MAVLink.decode`` builds them (same class, fields, header, ``get_msgbuf()``,
    ``get_crc()``, ``get_signed()``): unsigned frames when ``mav`` has no key (or is None),
    MAVLink 2 signed frames when it has one, each checked and accepted or refused as pymavlink's
    decode does (the module's docstring); None if anything in it is not that (the caller then
    parses it the slow, robust way)."""
    keyed = mav is not None and mav.signing.secret_key is not None
    sig_len = _SIGNATURE_LEN if keyed else 0
    frames = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _MAGIC_V2:
            # too short, or flags other than this receiver's (signed with a key, none without)
            if i + _HEADER_LEN_V2 + _CRC_LEN > n or data[i + 2] != (_IFLAG_SIGNED if keyed else 0):
                return None
            mlen = data[i + 1]
            header_len = _HEADER_LEN_V2
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            seq, src, comp = data[i + 4], data[i + 5], data[i + 6]
        elif magic == _MAGIC_V1 and not keyed:  # MAVLink 1 cannot be signed
            if i + _HEADER_LEN_V1 + _CRC_LEN > n:
                return None
            mlen = data[i + 1]
            header_len = _HEADER_LEN_V1
            seq, src, comp, msgid = data[i + 2], data[i + 3], data[i + 4], data[i + 5]
        else:
            return None
        sig = sig_len if magic == _MAGIC_V2 else 0
        end = i + header_len + mlen + _CRC_LEN + sig
        plan = _decode_plan(msgid)
        if end > n or plan is None:
            return None
        frame = data[i:end]
        crc_at = len(frame) - _CRC_LEN - sig
        crc = frame[crc_at] | frame[crc_at + 1] << 8
        if _crc16(frame[1:crc_at] + plan.crc_extra) != crc:
            return None
        frames.append((frame, plan, magic, header_len, mlen, sig, crc, seq, src, comp, msgid))
        i = end
    out = []
    for frame, plan, magic, header_len, mlen, sig, crc, seq, src, comp, msgid in frames:
        payload = frame[header_len:len(frame) - _CRC_LEN - sig]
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
        msg._payload = frame[6:len(frame) - _CRC_LEN - sig]
        msg._crc = crc
        msg._header = mavlink.MAVLink_header(msgid, frame[2] if magic == _MAGIC_V2 else 0,
                                             frame[3] if magic == _MAGIC_V2 else 0, mlen, seq, src, comp)
        if sig:  # checked last, as pymavlink's decode does: a refused frame is skipped
            accepted, msg._signed = _accept_signed(mav, frame, src, comp, msgid)
            if not accepted:
                continue
            if msg._signed:
                msg._link_id = frame[-13]
        out.append(msg)
    return out


def _accept_signed(mav: mavlink.MAVLink, frame: bytes, src: int, comp: int, msgid: int) -> tuple[bool, bool]:
    """pymavlink's decode rule for a signed frame at a receiver with a key, its counters too:
    (accepted, signature good). A good signature and a fresh timestamp, else accepted only if
    ``allow_unsigned_callback`` allows the message."""
    signing = mav.signing
    signing.sig_count += 1
    if mav.check_signature(bytearray(frame), src, comp):
        signing.goodsig_count += 1
        return True, True
    signing.badsig_count += 1
    callback = signing.allow_unsigned_callback
    if callback is not None and callback(mav, msgid):
        signing.unsigned_count += 1
        return True, False
    signing.reject_count += 1
    return False, False
