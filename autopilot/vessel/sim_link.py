"""The simulator link's gate: which HIL frames the vessel believes (issue 11, item 2).

A frame on the simulator link (HIL_STATE_QUATERNION, OBSTACLE_DISTANCE) is taken only if all of
these hold, each a pure function below:

1. **identity** (:func:`identity_ok`): its MAVLink source is the simulator's system and component
   (:data:`autopilot.mavlink.hil.SIM_SYSID`, :data:`~autopilot.mavlink.hil.SIM_COMPID`);
2. **address** (:func:`address_verdict`): it comes from the address learned from the first
   frame taken. Another address is *re-learned* only on a plausible frame: after the link has
   been silent for ``SIM_TIMEOUT_S`` (the simulator restarted elsewhere) and with a plausible
   stamp, or after :attr:`SimLinkLimits.resync_frames` consecutive frames from that one address
   that are plausible steps from each other. A signed frame (MAVLink 2 signing, checked by the
   link before the core sees it) with a plausible stamp may re-learn at once: the ``signed``
   argument of :meth:`SimLinkGate.admit` is that hook (the core passes True for a frame that came
   signed to a vessel that has a key);
3. **time** (:func:`time_verdict`): ``time_usec`` (simulation time, microseconds) moves forward
   by plausible steps. With ``T_last`` the last state taken, a stamp is *from the future* when
   ``T > T_last + step_max_s + future_bound_s`` and *far in the past* when
   ``T < T_last - past_bound_s``; both are dropped. So that a simulator that really jumped (a
   vessel paused for longer than its socket's buffer) is followed, :attr:`SimLinkLimits.resync_frames`
   consecutive frames from the learned address, each a plausible step from the one before,
   move ``T_last`` to theirs.

Every drop is counted by reason (:attr:`SimLinkGate.dropped`); the first of each reason is
reported once (a STATUSTEXT from the core). Times in seconds (simulation time for stamps, the
host's monotonic clock for ``now``).
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass

from autopilot.mavlink.hil import SIM_COMPID, SIM_SYSID
from autopilot.mavlink.link import Address


class Drop(enum.Enum):
    """Why a simulator-link frame was dropped."""

    IDENTITY = "not the simulator's sysid/compid"
    ADDRESS = "from an address other than the simulator's"
    FUTURE = "stamped in the future"
    PAST = "stamped far in the past"


@dataclass(frozen=True, kw_only=True)
class SimLinkLimits:
    """Bounds on the simulator's stamps, seconds of simulation time."""

    #: the largest plausible step between two frames (the lockstep's period)
    step_max_s: float = 0.1
    #: slack beyond one step before a stamp counts as from the future
    future_bound_s: float = 5.0
    #: how far back a stamp may be (a repeated or reordered datagram) before it is dropped
    past_bound_s: float = 1.0
    #: consecutive mutually plausible frames that re-learn an address or re-synchronise the clock
    resync_frames: int = 5

    def __post_init__(self) -> None:
        for name in ("step_max_s", "future_bound_s", "past_bound_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.resync_frames < 1:
            raise ValueError(f"resync_frames must be >= 1, got {self.resync_frames!r}")


def identity_ok(src_sysid: int, src_compid: int) -> bool:
    """The frame's MAVLink source is the simulator's."""
    return src_sysid == SIM_SYSID and src_compid == SIM_COMPID


def time_verdict(time_s: float, last_s: float | None, limits: SimLinkLimits) -> Drop | None:
    """None if ``time_s`` is a plausible stamp after ``last_s`` (None: nothing taken yet, any
    finite stamp is), else :attr:`Drop.FUTURE` or :attr:`Drop.PAST` (see the module's docstring)."""
    if not math.isfinite(time_s):
        return Drop.FUTURE
    if last_s is None:
        return None
    if time_s > last_s + limits.step_max_s + limits.future_bound_s:
        return Drop.FUTURE
    if time_s < last_s - limits.past_bound_s:
        return Drop.PAST
    return None


def foreign_address_ok(*, link_live: bool, plausible: bool, signed: bool = False) -> bool:
    """May a frame from an address other than the learned one be taken (and its address
    learned)? A signed frame may (the signing hook); an unsigned one only once the link has gone
    silent, and only if ``plausible`` (its stamp, or a run of them, see the module's docstring)."""
    return signed or (plausible and not link_live)


class SimLinkGate:
    """The gate's state for one vessel: the learned address, the last stamp taken, the run of
    mutually plausible frames seen towards a resync, the drop counts."""

    def __init__(self, limits: SimLinkLimits | None = None) -> None:
        self.limits = limits or SimLinkLimits()
        self.address: Address | None = None
        #: the last HIL state's stamp taken, simulation s
        self.last_time_s: float | None = None
        self.dropped: Counter[Drop] = Counter()
        self._run_addr: Address | None = None
        self._run_last_s: float | None = None
        self._run_length = 0

    def admit(self, *, src_sysid: int, src_compid: int, addr: Address, time_s: float, link_live: bool,
              is_state: bool, signed: bool = False) -> Drop | None:
        """None to take the frame (its address is then learned and, for a HIL state
        (``is_state``), its stamp is the last), else the reason it is dropped (counted).
        ``link_live``: a state was taken within the vessel's SIM_TIMEOUT_S."""
        verdict = self._verdict(src_sysid=src_sysid, src_compid=src_compid, addr=addr, time_s=time_s,
                                link_live=link_live, is_state=is_state, signed=signed)
        if verdict is not None:
            self.dropped[verdict] += 1
            return verdict
        self.address = addr
        if is_state:
            self.last_time_s = time_s if self.last_time_s is None else max(self.last_time_s, time_s)
            self._run_length = 0
        return None

    def _verdict(self, *, src_sysid: int, src_compid: int, addr: Address, time_s: float, link_live: bool,
                 is_state: bool, signed: bool) -> Drop | None:
        if not identity_ok(src_sysid, src_compid):
            return Drop.IDENTITY
        timing = time_verdict(time_s, self.last_time_s, self.limits)
        if self.address is None or addr == self.address:
            if timing is None:
                return None
            if is_state and self._resynced(addr, time_s):
                self.last_time_s = None  # the simulator really jumped: follow it
                return None
            return timing
        if link_live and not signed:
            return Drop.ADDRESS
        plausible = timing is None or (is_state and self._resynced(addr, time_s))
        if not foreign_address_ok(link_live=link_live, plausible=plausible, signed=signed):
            return Drop.ADDRESS
        if not plausible:
            return timing  # signed, but stamped implausibly: the address does not move either
        if timing is not None:
            self.last_time_s = None
        return None

    def _resynced(self, addr: Address, time_s: float) -> bool:
        """Count ``time_s`` into the run of mutually plausible states from ``addr``; True once
        the run is :attr:`SimLinkLimits.resync_frames` long."""
        if not (addr == self._run_addr and time_verdict(time_s, self._run_last_s, self.limits) is None
                and self._run_last_s is not None and time_s >= self._run_last_s):
            self._run_addr, self._run_length = addr, 0
        self._run_last_s = time_s
        self._run_length += 1
        return self._run_length >= self.limits.resync_frames
