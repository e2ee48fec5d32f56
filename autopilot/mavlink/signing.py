"""MAVLink 2 message signing, as ArduPilot and MAVProxy do it, on pymavlink's own signing.

A signed frame carries incompat flag 0x01 and 13 more bytes: the sender's link id (1 byte), a
timestamp (6 bytes, little-endian, in units of 10 us since 2015-01-01 00:00 UTC, i.e. Unix
time minus :data:`SIGNING_EPOCH_UNIX_S`) and the signature, the first 6 bytes of
SHA-256(secret key [32] + header + payload + CRC + link id + timestamp). pymavlink signs and
checks (``MAVLink.signing``); this module holds the fleet's conventions around it:

- **the key** is SHA-256 of the passphrase's bytes (:func:`key_of_passphrase`), exactly what
  MAVProxy's ``signing setup PASS`` sends in SETUP_SIGNING and ``signing key PASS`` signs with;
- **the passphrase** comes from a file (``--signing-passphrase-file``) or from the environment
  variable :data:`PASSPHRASE_ENV` (:func:`passphrase_from`; the file wins);
- **the accept policy** once a key is set: a message must be signed with the key, and its
  timestamp must be above the last one of its stream (link id, sysid, compid) or, for a new
  stream, at most 60 s behind ours (pymavlink's check); unsigned or wrongly signed messages
  are refused, except RADIO_STATUS and RADIO (a telemetry radio's own, unsigned, as MAVProxy
  accepts them; :func:`allow_unsigned`);
- **timestamps** (:func:`signing_timestamp`) follow the wall clock; a vessel persists its last
  one (:class:`SigningState`) so that after a restart it never signs, nor accepts as new, a
  timestamp it has already used (ArduPilot's rule: saved every :data:`SAVE_PERIOD_S`, restored
  plus :data:`RESTORE_MARGIN_S`).

:class:`SigningMAVLink` is pymavlink's ``MAVLink`` with one fix: pymavlink records a stream's
timestamp before it checks the signature, so one forged frame with a far-future timestamp
would make every later genuine frame of that stream "old"; here a frame that fails the check
leaves the stream's timestamp as it was.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

#: Unix time of the signing epoch, 2015-01-01 00:00:00 UTC, s.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
#: Signing timestamp units per second (one unit is 10 us).
TIMESTAMP_UNITS_PER_S = 100_000
#: The largest signing timestamp (48 bits).
TIMESTAMP_MAX = (1 << 48) - 1
#: A vessel saves its signing timestamp at least this often, s (ArduPilot: 30 s).
SAVE_PERIOD_S = 30.0
#: At start a vessel's signing timestamp is the stored one plus this, s (ArduPilot: 60 s):
#: more than the longest a timestamp can have run on unsaved.
RESTORE_MARGIN_S = 60.0
#: The environment variable that carries the fleet's passphrase (the option's file wins).
PASSPHRASE_ENV = "FLEETPILOT_SIGNING_PASSPHRASE"
#: Messages accepted unsigned on a signed link: a telemetry radio's own (MAVProxy's list).
#: RADIO (166) is ArduPilot's dialect's, not common's: its id only.
MSG_ID_RADIO = 166
UNSIGNED_ALLOWED_IDS = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, MSG_ID_RADIO})
KEY_BYTES = 32


class PassphraseError(ValueError):
    """The passphrase cannot be had (a missing, empty or unreadable file): one line."""


def key_of_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of ``passphrase``: SHA-256 of its bytes (UTF-8; for an ASCII
    passphrase exactly MAVProxy's ``passphrase_to_key``)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 UTC) of Unix time ``unix_s`` (s);
    0 before the epoch, at most :data:`TIMESTAMP_MAX`."""
    return min(TIMESTAMP_MAX, max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S)))


def allow_unsigned(mav: mavlink.MAVLink, msgid: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: only a radio's RADIO_STATUS / RADIO."""
    return msgid in UNSIGNED_ALLOWED_IDS


def is_disable_request(secret_key: bytes | list[int], initial_timestamp: int) -> bool:
    """SETUP_SIGNING's way to turn signing off: an all-zero key and timestamp 0."""
    return initial_timestamp == 0 and not any(secret_key)


def passphrase_from(file: Path | None, environ: Mapping[str, str] = os.environ) -> str | None:
    """The passphrase: the first line of ``file`` (without its line end) if given, else
    :data:`PASSPHRASE_ENV` if set and not empty, else None (no signing). Raises
    :class:`PassphraseError` (one line) for a file that is missing, unreadable or empty."""
    if file is not None:
        try:
            text = Path(file).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise PassphraseError(f"--signing-passphrase-file {file}: no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise PassphraseError(f"--signing-passphrase-file {file}: cannot be read "
                                  f"({getattr(exc, 'strerror', None) or exc})") from None
        lines = text.splitlines()
        passphrase = lines[0] if lines else ""
        if not passphrase:
            raise PassphraseError(f"--signing-passphrase-file {file}: the first line is empty")
        return passphrase
    return environ.get(PASSPHRASE_ENV) or None


@dataclass(frozen=True, kw_only=True, repr=False)
class SigningSetup:
    """What an endpoint signs with: ``key`` (32 bytes), its ``link_id`` (0-255, one per link of
    a process), the ``initial_timestamp`` (10 us units since 2015; an endpoint signs every
    frame with at least the wall clock's timestamp) and pymavlink's
    ``allow_unsigned_callback(mav, msgid)``: which messages are taken unsigned or wrongly
    signed (default :func:`allow_unsigned`: RADIO_STATUS and RADIO only)."""

    key: bytes
    link_id: int = 0
    initial_timestamp: int = 0
    allow_unsigned_callback: Callable[[mavlink.MAVLink, int], bool] = field(default=allow_unsigned, repr=False)

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be 0-255, got {self.link_id}")
        if not 0 <= self.initial_timestamp <= TIMESTAMP_MAX:
            raise ValueError(f"initial_timestamp must be 0..2^48-1, got {self.initial_timestamp}")


def apply_signing(mav: mavlink.MAVLink, setup: SigningSetup | None) -> None:
    """Set (or with None clear) ``mav``'s signing as pymavlink's ``setup_signing`` /
    ``disable_signing`` do: sign outgoing frames, refuse unsigned ones but :func:`allow_unsigned`.
    A new key forgets the streams' timestamps; the timestamp never goes back."""
    signing = mav.signing
    if setup is None:
        signing.secret_key = None
        signing.sign_outgoing = False
        signing.allow_unsigned_callback = None
        signing.link_id = 0
        return
    if signing.secret_key != setup.key:
        signing.stream_timestamps = {}
    signing.secret_key = setup.key
    signing.sign_outgoing = True
    signing.allow_unsigned_callback = setup.allow_unsigned_callback
    signing.link_id = setup.link_id
    signing.timestamp = max(signing.timestamp, setup.initial_timestamp)


class SigningMAVLink(mavlink.MAVLink):
    """pymavlink's ``MAVLink`` whose signature check cannot be poisoned (module docstring)."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        before = self.signing.stream_timestamps.get(stream_key)
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            if before is None:
                self.signing.stream_timestamps.pop(stream_key, None)
            else:
                self.signing.stream_timestamps[stream_key] = before
        return ok


@dataclass(frozen=True, kw_only=True)
class SigningState:
    """What a vessel persists: its ``key`` (None: no signing) and the last ``timestamp`` it
    signed or accepted (10 us units since 2015)."""

    key: bytes | None = field(repr=False)
    timestamp: int = 0

    def __post_init__(self) -> None:
        if self.key is not None and len(self.key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.timestamp <= TIMESTAMP_MAX:
            raise ValueError(f"a signing timestamp is 0..2^48-1, got {self.timestamp}")

    def restored_timestamp(self) -> int:
        """The timestamp to start from after a restart: the stored one plus
        :data:`RESTORE_MARGIN_S`."""
        return min(TIMESTAMP_MAX, self.timestamp + int(RESTORE_MARGIN_S * TIMESTAMP_UNITS_PER_S))

    def as_json(self) -> dict:
        return {"version": 1, "key_hex": None if self.key is None else self.key.hex(), "timestamp": self.timestamp}

    @classmethod
    def from_json(cls, data: object) -> "SigningState":
        """Raises ValueError (one line) on anything but what :meth:`as_json` writes."""
        if not isinstance(data, dict) or data.get("version") != 1:
            raise ValueError("not a version-1 signing file")
        key_hex, timestamp = data.get("key_hex"), data.get("timestamp")
        if key_hex is not None and not isinstance(key_hex, str):
            raise ValueError("key_hex is not a string")
        if not isinstance(timestamp, int) or isinstance(timestamp, bool):
            raise ValueError("timestamp is not an integer")
        try:
            key = None if key_hex is None else bytes.fromhex(key_hex)
        except ValueError:
            raise ValueError("key_hex is not hexadecimal") from None
        return cls(key=key, timestamp=timestamp)


def wall_clock_setup(key: bytes | None, *, link_id: int = 0, unix_s: float | None = None) -> SigningSetup | None:
    """The setup of a process that keeps no signing state (a ground station, the simulator):
    its timestamp from the wall clock (``unix_s``, default now), as MAVProxy does; None
    without a key."""
    if key is None:
        return None
    import time

    return SigningSetup(key=key, link_id=link_id,
                        initial_timestamp=signing_timestamp(time.time() if unix_s is None else unix_s))
