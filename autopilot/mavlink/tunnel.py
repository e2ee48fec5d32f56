"""The relay's wire: one MAVLink frame carried whole inside a TUNNEL (message 385).

A vessel that relays another's frame (:mod:`autopilot.vessel.relay` decides which) puts the
frame's bytes as it received them (``msg.get_msgbuf()``: header, payload, CRC and, when signed,
the original sender's signature) in a TUNNEL broadcast to the fleet (``target_system`` 0):

- ``payload_type`` :data:`RELAY_PAYLOAD_TYPE`, in MAV_TUNNEL_PAYLOAD_TYPE's private range
  (the MAVLink specification: values above 32767 are local, never registered);
- ``payload`` (``payload_length`` bytes, little-endian):

  | bytes | field | meaning |
  |---|---|---|
  | 0 | ``hops_left`` | how many more times a receiver may relay it (0: never again) |
  | 1 | ``relay_origin`` | the sysid of the vessel that first relayed the frame |
  | 2-3 | ``relay_seq`` | that vessel's relay sequence number (mod 65536) |
  | 4.. | ``frame`` | the original MAVLink 1 or 2 frame, byte for byte (at most 124 bytes) |

A re-relayed frame keeps ``relay_origin``, ``relay_seq`` and ``frame`` and carries a smaller
``hops_left``, so a receiver recognises one relay event however many paths bring it, and the
inner frame keeps its original sender, sequence number, time stamp and signature: the
receiver checks that signature with the fleet's key (:func:`decode_relayed_frame`), never the
relayer's word for it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.codec import decode_datagram

#: MAV_TUNNEL_PAYLOAD_TYPE of a relayed frame (private range: > 32767).
RELAY_PAYLOAD_TYPE = 0xF1E7
#: TUNNEL's payload array, bytes.
TUNNEL_PAYLOAD_BYTES = 128
_HEADER = struct.Struct("<BBH")
#: The longest frame a TUNNEL carries after the relay header, bytes.
MAX_RELAYED_FRAME_BYTES = TUNNEL_PAYLOAD_BYTES - _HEADER.size
#: ``relay_seq`` counts modulo this.
RELAY_SEQ_MODULUS = 1 << 16


class RelayFormatError(ValueError):
    """A TUNNEL of :data:`RELAY_PAYLOAD_TYPE` whose payload is not a relayed frame (too short,
    a length beyond the array); ``str()`` says what."""


@dataclass(frozen=True, kw_only=True, slots=True)
class RelayedFrame:
    """One relayed frame: ``hops_left`` (0-255), ``relay_origin`` (sysid 1-255),
    ``relay_seq`` (0-65535) and the original ``frame`` bytes (1-124)."""

    hops_left: int
    relay_origin: int
    relay_seq: int
    frame: bytes

    def __post_init__(self) -> None:
        if not 0 <= self.hops_left <= 255:
            raise ValueError(f"hops_left {self.hops_left} outside 0-255")
        if not 1 <= self.relay_origin <= 255:
            raise ValueError(f"relay_origin {self.relay_origin} outside 1-255")
        if not 0 <= self.relay_seq < RELAY_SEQ_MODULUS:
            raise ValueError(f"relay_seq {self.relay_seq} outside 0-65535")
        if not 1 <= len(self.frame) <= MAX_RELAYED_FRAME_BYTES:
            raise ValueError(f"a relayed frame is 1-{MAX_RELAYED_FRAME_BYTES} bytes, got {len(self.frame)}")


def is_relay_tunnel(msg: mavlink.MAVLink_message) -> bool:
    """True for a TUNNEL of :data:`RELAY_PAYLOAD_TYPE` (whatever its payload)."""
    return msg.get_type() == "TUNNEL" and msg.payload_type == RELAY_PAYLOAD_TYPE


def relay_tunnel(relayed: RelayedFrame) -> mavlink.MAVLink_tunnel_message:
    """The TUNNEL that carries ``relayed``, to the whole fleet (target 0/0)."""
    payload = _HEADER.pack(relayed.hops_left, relayed.relay_origin, relayed.relay_seq) + relayed.frame
    return mavlink.MAVLink_tunnel_message(0, 0, RELAY_PAYLOAD_TYPE, len(payload),
                                          list(payload) + [0] * (TUNNEL_PAYLOAD_BYTES - len(payload)))


def relayed_frame_of(msg: mavlink.MAVLink_message) -> RelayedFrame:
    """The relayed frame a relay TUNNEL (:func:`is_relay_tunnel`) carries; raises
    :class:`RelayFormatError` if its payload cannot be one."""
    length = int(msg.payload_length)
    if not _HEADER.size < length <= TUNNEL_PAYLOAD_BYTES:
        raise RelayFormatError(f"relay TUNNEL payload_length {length}: not {_HEADER.size + 1}-{TUNNEL_PAYLOAD_BYTES}")
    payload = bytes(msg.payload[:length])
    hops_left, origin, seq = _HEADER.unpack_from(payload)
    if origin == 0:
        raise RelayFormatError("relay TUNNEL with relay_origin 0")
    return RelayedFrame(hops_left=hops_left, relay_origin=origin, relay_seq=seq, frame=payload[_HEADER.size:])


def decode_relayed_frame(frame: bytes, mav: mavlink.MAVLink | None) -> mavlink.MAVLink_message | None:
    """The one message of a relayed ``frame``, decoded and checked as a link checks a datagram
    (:func:`autopilot.mavlink.codec.decode_datagram`): with ``mav``'s key, only a frame signed
    with it whose timestamp ``mav``'s streams take (its replay rule); without a key, only an
    unsigned frame. None if it is not exactly one such good frame (refused, bad CRC, unknown
    message, trailing bytes)."""
    msgs = decode_datagram(frame, mav)
    if msgs is None or len(msgs) != 1:
        return None
    return msgs[0]
