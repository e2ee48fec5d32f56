"""The peer table: the latest state heard from every other vessel, with its age (issue 5 item 1).

A peer unheard for longer than a timeout is stale and leaves the formation computation until it
is heard again. Each state carries two times (issue 12): ``time_s``, the *sender's* stamp (its
GLOBAL_POSITION_INT ``time_boot_ms``: the sender's vessel clock, which is simulation time in SITL,
the fleet's common time, as GPS time is on real boats), and ``received_s``, when it reached this
vessel (this vessel's clock). The age of a report is measured from the sender's stamp,

    age_s = now_s - time_s,

so a report that spent 0.5 s on a radio is 0.5 s old when it arrives, and a peer is
dead-reckoned from where it *was* at ``time_s`` (:meth:`PeerState.predicted_xy_m`,
:meth:`PeerTable.estimates`): ``xy(now) = xy + velocity * age_s``, heading unchanged.

Checks (issue 11): a state stamped more than :data:`FUTURE_TOLERANCE_S` after the table's
``now_s`` is refused, and an entry held from such a future (the vessel's own clock went back:
the switch from host to simulation time, or a clock once poisoned) no longer blocks newer
states; a position that jumps from the fresh entry held faster than ``max_speed_mps`` allows
(``|dxy| > max_speed_mps * dt + JUMP_SLACK_M``) is refused, so one forged position cannot throw
a peer across the chart (once the held entry is stale, anything is taken again). Refusals are
counted by reason in :attr:`PeerTable.rejected`. Positions are local metres (x east, y north); velocities
(east, north) in m/s; headings and courses radians clockwise from north. (GLOBAL_POSITION_INT's
``vx`` is north and ``vy`` east, in cm/s: the link converts before calling ``update``.)
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from autopilot.geo import course_of

#: A reasonable staleness timeout, seconds: at 5 Hz positions this is 15 missed messages, and
#: about MAVSDK's heartbeat watchdog (3 s).
DEFAULT_PEER_TIMEOUT_S = 3.0
#: A stamp this far after the table's now is from the future, s.
FUTURE_TOLERANCE_S = 1.0
#: Distance any position may move between two receipts on top of the speed bound (jitter in
#: the receipt stamps, the peer's own position noise), m.
JUMP_SLACK_M = 50.0
#: The speed bound is the vessel's top speed times this (current, overshoot).
SPEED_MARGIN = 2.0


@dataclass(frozen=True, kw_only=True)
class PeerState:
    """One peer's state as received."""

    sysid: int
    xy_m: tuple[float, float]
    velocity_xy_mps: tuple[float, float]
    heading_rad: float
    #: the sender's stamp: its vessel clock when it sent this (simulation seconds in SITL)
    time_s: float
    #: when it reached this vessel, this vessel's clock, s (None: not recorded, e.g. a test's state)
    received_s: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.sysid, bool) or not isinstance(self.sysid, int) or not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be an integer 1-255, got {self.sysid!r}")
        xy = (float(self.xy_m[0]), float(self.xy_m[1]))
        vel = (float(self.velocity_xy_mps[0]), float(self.velocity_xy_mps[1]))
        if not all(math.isfinite(v) for v in (*xy, *vel, self.heading_rad, self.time_s)):
            raise ValueError(f"peer {self.sysid}: every field must be finite")
        if self.received_s is not None and not math.isfinite(self.received_s):
            raise ValueError(f"peer {self.sysid}: received_s must be finite")
        object.__setattr__(self, "xy_m", xy)
        object.__setattr__(self, "velocity_xy_mps", vel)

    @classmethod
    def from_course_speed(
        cls, *, sysid: int, xy_m: tuple[float, float], course_rad: float, speed_mps: float,
        heading_rad: float | None = None, time_s: float, received_s: float | None = None,
    ) -> "PeerState":
        """From course over ground and speed; the heading defaults to the course."""
        vel = (speed_mps * math.sin(course_rad), speed_mps * math.cos(course_rad))
        return cls(sysid=sysid, xy_m=xy_m, velocity_xy_mps=vel,
                   heading_rad=course_rad if heading_rad is None else heading_rad, time_s=time_s,
                   received_s=received_s)

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity_xy_mps)

    @property
    def course_rad(self) -> float:
        """Course over ground, clockwise from north in [-pi, pi); the heading when still."""
        return course_of(*self.velocity_xy_mps) if self.speed_mps > 1e-9 else self.heading_rad

    def age_s(self, now_s: float) -> float:
        """Seconds since the sender stamped it: ``now_s - time_s`` (its time on the air included)."""
        return now_s - self.time_s

    def predicted_xy_m(self, now_s: float) -> np.ndarray:
        """Position dead-reckoned from the sender's stamp to ``now_s`` at the reported velocity,
        local metres: ``xy + velocity * (now_s - time_s)``."""
        dt = now_s - self.time_s
        return np.array([self.xy_m[0] + dt * self.velocity_xy_mps[0], self.xy_m[1] + dt * self.velocity_xy_mps[1]])


@dataclass(frozen=True, kw_only=True)
class PeerEstimate:
    """What the table knows of one peer now: ``valid`` is False when it was never heard
    (``state`` None, ``age_s`` inf) or its entry is older than the timeout. ``xy_m`` the peer
    dead-reckoned to now (local m, ``state.xy_m + state.velocity_xy_mps * age_s``; None if never
    heard); its velocity and heading are the report's (``state``)."""

    valid: bool
    age_s: float
    state: PeerState | None
    xy_m: tuple[float, float] | None = None


class PeerTable:
    """The latest state per sysid. Not thread-safe; one owner (the vessel's event loop).
    ``max_speed_mps``: the fastest a peer can move (inf: no jump check); ``stale_s``: an entry
    older than this no longer bounds the next position."""

    def __init__(self, *, max_speed_mps: float = math.inf, stale_s: float = DEFAULT_PEER_TIMEOUT_S) -> None:
        self._latest: dict[int, PeerState] = {}
        self.max_speed_mps = max_speed_mps
        self.stale_s = stale_s
        #: refusals by reason: "future", "jump"
        self.rejected: Counter[str] = Counter()

    def update(self, state: PeerState, *, now_s: float | None = None) -> bool:
        """Record a received state; a state stamped earlier than the one held (a late UDP
        datagram) is ignored; with ``now_s`` (the table's clock), a stamp from the future is
        refused and a held one from the future dropped (see the module's docstring); a jump
        faster than ``max_speed_mps`` is refused. Returns True if it was recorded."""
        held = self._latest.get(state.sysid)
        if now_s is not None:
            if state.time_s > now_s + FUTURE_TOLERANCE_S:
                self.rejected["future"] += 1
                return False
            if held is not None and held.time_s > now_s + FUTURE_TOLERANCE_S:
                held = None
        if held is not None and state.time_s < held.time_s:
            return False
        if held is not None and implausible_jump(held, state, max_speed_mps=self.max_speed_mps, stale_s=self.stale_s):
            self.rejected["jump"] += 1
            return False
        self._latest[state.sysid] = state
        return True

    def age_s(self, sysid: int, now_s: float) -> float:
        """Seconds since the sender stamped the latest state held; inf if never heard."""
        held = self._latest.get(sysid)
        return math.inf if held is None else now_s - held.time_s

    def lookup(self, sysid: int, now_s: float, timeout_s: float) -> PeerEstimate:
        """The peer's latest state with its age and validity (age <= timeout: a peer is stale
        once unheard for *longer* than the timeout)."""
        _check_timeout(timeout_s)
        held = self._latest.get(sysid)
        if held is None:
            return PeerEstimate(valid=False, age_s=math.inf, state=None)
        return _estimate(held, now_s, timeout_s)

    def estimates(self, now_s: float, timeout_s: float) -> dict[int, PeerEstimate]:
        """Every peer ever heard, dead-reckoned to ``now_s``, with its validity (fresh: age <=
        ``timeout_s``), by sysid (sorted)."""
        _check_timeout(timeout_s)
        return {s: _estimate(p, now_s, timeout_s) for s, p in sorted(self._latest.items())}

    def fresh(self, now_s: float, timeout_s: float) -> dict[int, PeerState]:
        """The entries no older than ``timeout_s``, by sysid (sorted)."""
        _check_timeout(timeout_s)
        return {s: p for s, p in sorted(self._latest.items()) if now_s - p.time_s <= timeout_s}

    def __contains__(self, sysid: object) -> bool:
        return sysid in self._latest

    def __len__(self) -> int:
        return len(self._latest)

    def __iter__(self) -> Iterator[int]:
        return iter(sorted(self._latest))


def _estimate(held: PeerState, now_s: float, timeout_s: float) -> PeerEstimate:
    age = held.age_s(now_s)
    x, y = held.predicted_xy_m(now_s)
    return PeerEstimate(valid=age <= timeout_s, age_s=age, state=held, xy_m=(float(x), float(y)))


def implausible_jump(held: PeerState, new: PeerState, *, max_speed_mps: float, stale_s: float) -> bool:
    """``new`` is farther from the fresh ``held`` than a vessel at ``max_speed_mps`` could go in
    the time between them, plus :data:`JUMP_SLACK_M`; a stale ``held`` bounds nothing."""
    dt_s = new.time_s - held.time_s
    if dt_s > stale_s or not math.isfinite(max_speed_mps):
        return False
    jump_m = math.hypot(new.xy_m[0] - held.xy_m[0], new.xy_m[1] - held.xy_m[1])
    return jump_m > max_speed_mps * max(dt_s, 0.0) + JUMP_SLACK_M


def _check_timeout(timeout_s: float) -> None:
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise ValueError(f"timeout_s must be positive and finite, got {timeout_s!r}")
