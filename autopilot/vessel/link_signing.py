"""The vessel's MAVLink 2 signing, as ArduPilot does it (GCS_Signing), without I/O.

- **The key**: the one given at start (the fleet's passphrase, ``--signing-passphrase-file``
  or the environment), else the one stored in the state directory
  (:mod:`autopilot.vessel.signing_store`), else none: unsigned, as MAVLink 2 without signing.
- **SETUP_SIGNING** (256) from a ground station, addressed to this vessel, sets the key (an
  all-zero key with timestamp 0 turns signing off), stores it and puts it on all three links at
  once. Once a key is set the links refuse whatever is not signed with it, so a new key must
  come signed with the old one.
- **The timestamp** (10 us units since 2015-01-01 UTC): at start the larger of the wall clock
  and the stored timestamp plus 60 s (:data:`autopilot.mavlink.signing.RESTORE_MARGIN_S`), then
  advancing with the host's clock; the links' own (which pymavlink raises to any timestamp
  accepted) are reported with :meth:`SigningService.observe_timestamp`. It is stored every
  :data:`autopilot.mavlink.signing.SAVE_PERIOD_S` while a key is set, so a restart never signs
  a timestamp already used, nor takes as new a stream that old frames could replay.

What the adapter must do is in :attr:`autopilot.vessel.output.CoreOutput.signing`: a
:class:`SigningChange` (the key, or None to stop signing, and the timestamp to start from).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.signing import (SAVE_PERIOD_S, TIMESTAMP_MAX, TIMESTAMP_UNITS_PER_S, SigningState,
                                       is_disable_request)
from autopilot.vessel.output import CoreOutput, Link
from autopilot.vessel.persist import StateFileError
from autopilot.vessel.signing_store import MemorySigningStore

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: The message this service takes on the ground-station link.
SIGNING_MESSAGES = frozenset({"SETUP_SIGNING"})
#: Each link's signing link id (a receiver keeps one timestamp per link id, sysid and compid).
LINK_IDS = {Link.GCS: 0, Link.SIM: 1, Link.PEER: 2}


class SigningStoreLike(Protocol):
    def load(self) -> SigningState | None: ...
    def save(self, state: SigningState) -> None: ...


@dataclass(frozen=True, kw_only=True)
class SigningChange:
    """Put ``key`` on every link (None: stop signing), its timestamp at least ``timestamp``."""

    key: bytes | None = field(repr=False)
    timestamp: int


@dataclass(frozen=True, kw_only=True)
class VesselSigning:
    """The adapter's part: the store, the key given at start (None: the stored one) and the
    wall clock's signing timestamp at start (:func:`autopilot.mavlink.signing.signing_timestamp`
    of ``time.time()``; 0 when the clock is not to be trusted)."""

    store: SigningStoreLike
    start_key: bytes | None = field(default=None, repr=False)
    wall_timestamp: int = 0


class SigningService:
    """The key, the timestamp and SETUP_SIGNING (see the module's docstring)."""

    def __init__(self, core: "VesselCore", *, signing: VesselSigning | None) -> None:
        self.core = core
        signing = signing or VesselSigning(store=MemorySigningStore())
        self.store = signing.store
        #: what went wrong loading the store (STATUSTEXT warnings at start), if anything
        self.warnings: list[str] = []
        stored: SigningState | None = None
        try:
            stored = self.store.load()
        except (StateFileError, OSError) as exc:
            self.warnings.append(f"Stored signing state ignored: {exc}")
        self.key: bytes | None = signing.start_key if signing.start_key is not None else (
            stored.key if stored is not None else None)
        restored = stored.restored_timestamp() if stored is not None else 0
        self._start_timestamp = max(signing.wall_timestamp, restored)
        self._base_ts = self._start_timestamp
        self._base_now: float | None = None
        self._next_save_s: float | None = None

    # -- the clock --------------------------------------------------------------------------------
    def timestamp(self, now: float) -> int:
        """The vessel's signing timestamp at host time ``now`` (s)."""
        if self._base_now is None:
            return self._base_ts
        return min(TIMESTAMP_MAX, self._base_ts + int((now - self._base_now) * TIMESTAMP_UNITS_PER_S))

    def observe_timestamp(self, timestamp: int, now: float) -> None:
        """A link's timestamp (it signed or accepted up to this): the clock never falls behind it."""
        if timestamp > self.timestamp(now):
            self._base_ts, self._base_now = min(TIMESTAMP_MAX, timestamp), now

    def links_change(self, now: float) -> SigningChange | None:
        """What the links start with (the adapter opens them signed), None if no key."""
        return None if self.key is None else SigningChange(key=self.key, timestamp=self.timestamp(now))

    # -- entry points --------------------------------------------------------------------------
    def start(self, out: CoreOutput, now: float) -> None:
        self._base_now = now
        if self.key is not None:
            out.signing = self.links_change(now)
            self._save(out, now, force=True)  # the restored timestamp: a crash now must not reuse it

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        if self._next_save_s is not None and now >= self._next_save_s:
            self._save(out, now, force=True)

    def next_timer(self) -> float | None:
        return self._next_save_s

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float) -> None:
        """SETUP_SIGNING (it came through the links' policy: signed with the key, if any)."""
        if msg.target_system != self.core.sysid:
            return
        key = bytes(msg.secret_key)
        if is_disable_request(key, msg.initial_timestamp):
            new_key, text = None, "Signing disabled"
        elif len(key) != 32:
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: the key is not 32 bytes")
            return
        else:
            new_key, text = key, "Signing key set"
            self.observe_timestamp(min(TIMESTAMP_MAX, int(msg.initial_timestamp)), now)
        old_key = self.key
        self.key = new_key
        if not self._save(out, now, force=True):
            self.key = old_key
            return
        out.signing = SigningChange(key=new_key, timestamp=self.timestamp(now))
        self.core.announce(out, mavlink.MAV_SEVERITY_NOTICE, text)

    def _save(self, out: CoreOutput, now: float, *, force: bool) -> bool:
        """Store the key and the timestamp; schedule the next save while a key is set. False
        (with a STATUSTEXT) when the store fails."""
        self._next_save_s = None if self.key is None else now + SAVE_PERIOD_S
        if not force:
            return True
        try:
            self.store.save(SigningState(key=self.key, timestamp=self.timestamp(now)))
        except OSError as exc:
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Signing state not saved: {exc}")
            return False
        return True
