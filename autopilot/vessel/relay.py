"""The relay: followers re-broadcast the leader's traffic they hear, so that a follower beyond
the leader's radio range still gets the leader's state and route from the vessels it hears
(a mesh's flooding with a hop limit and a sequence number).

**What a follower relays** (:meth:`Relay.heard`, frames heard directly): the leader's
GLOBAL_POSITION_INT (at most one per origin every ``state_period_s``), its route announcements
(NAMED_VALUE_INT ``ROUTE``), its formation shape (NAMED_VALUE_FLOAT ``FORM_SCL`` and ``FORM_COL``,
:mod:`autopilot.vessel.shape_link`), its route transfer messages to another follower (the mission
protocol's), and a follower's mission-protocol messages to the leader. Never its own frames,
never a frame addressed to itself (nobody else needs it); the leader relays nothing. Each is
sent as a TUNNEL to the fleet (:mod:`autopilot.mavlink.tunnel`: the frame's bytes as received,
signature and all) with ``hops_left = hops - 1``, ``relay_origin`` this vessel and its next
``relay_seq``.

**What a receiver does** (:meth:`Relay.unwrap`, every vessel): a relay event (``relay_origin``,
``relay_seq``) is taken once; its inner frame is decoded with the fleet's signing key (the
inner frame's own signature and its stream's timestamps are checked, as a link checks them;
unsigned frames only without a key), taken once whether it came directly or relayed (a direct
copy and relayed copies of one frame count once: :meth:`Relay.heard` reports a direct frame
already had by relay as a duplicate), and handed back for the core to treat as heard from its
origin. A frame with ``hops_left`` >= 1 is relayed again by a follower (``hops_left`` one less,
never more than its own ``hops`` allows), under the same rules.

**Bandwidth**: every relay spends tokens of a bucket filled at ``rate_bps`` bits per second and
holding at most :data:`BUCKET_S` seconds of it; a relay the bucket cannot pay for is dropped
(counted in ``over_budget``). The cost of one relay is ``8 * (len(frame) + TUNNEL_OVERHEAD_BYTES)``
bits: a TUNNEL's header, relay header, CRC and signature around the frame.

**Clock**: ``now`` is the clock the service is given (the vessel's clock), seconds; the state
rate, the bucket and the duplicate windows (:data:`DEDUP_WINDOW_S`) run on it.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_server import PROTOCOL_MESSAGES
from autopilot.mavlink.telemetry import SHAPE_NAMES
from autopilot.mavlink.signing import SigningMAVLink, SigningSetup, apply_signing
from autopilot.mavlink.tunnel import (MAX_RELAYED_FRAME_BYTES, RELAY_SEQ_MODULUS, RelayedFrame, RelayFormatError,
                                      decode_relayed_frame, is_relay_tunnel, relay_tunnel, relayed_frame_of)
from autopilot.scenario import Scenario
from autopilot.vessel.output import CoreOutput, Link, To

if TYPE_CHECKING:
    from autopilot.vessel.params import Params

#: The leader's route announcement: NAMED_VALUE_INT with this name, value = the route version.
ROUTE_VERSION_NAME = "ROUTE"
#: A frame or relay event seen is remembered this long (s of the service's clock) ...
DEDUP_WINDOW_S = 10.0
#: ... and at most this many of each.
DEDUP_MAX_ENTRIES = 2048
#: The bucket holds at most this many seconds of ``rate_bps``.
BUCKET_S = 1.0
#: A TUNNEL's bytes around the relayed frame: MAVLink 2 header 10, TUNNEL fields before the
#: payload 5, relay header 4, CRC 2, signature 13.
TUNNEL_OVERHEAD_BYTES = 34


@dataclass(frozen=True, kw_only=True)
class RelayParams:
    """``hops``: relay hops a frame may make (0: this vessel relays nothing; 1: its direct
    hearing only); ``state_period_s``: least time between two relayed states of one origin, s;
    ``rate_bps``: the relay's bandwidth, bit/s."""

    hops: int = 1
    state_period_s: float = 1.0
    rate_bps: float = 16000.0

    def __post_init__(self) -> None:
        if not 0 <= self.hops <= 255 or self.hops != int(self.hops):
            raise ValueError(f"hops ({self.hops}) must be an integer 0-255")
        if not self.state_period_s > 0.0:
            raise ValueError(f"state_period_s ({self.state_period_s:g}) must be > 0")
        # the bucket must hold the largest relay, or it could never be paid for
        if not self.rate_bps * BUCKET_S >= 8 * (MAX_RELAYED_FRAME_BYTES + TUNNEL_OVERHEAD_BYTES):
            raise ValueError(f"rate_bps ({self.rate_bps:g}) must carry one largest relay "
                             f"({8 * (MAX_RELAYED_FRAME_BYTES + TUNNEL_OVERHEAD_BYTES)} bits) per {BUCKET_S:g} s")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "RelayParams":
        """From the vessel parameters in force (:data:`RELAY_PARAM_NAMES`)."""
        values: dict[str, float | int] = {f: float(params[name]) for f, name in RELAY_PARAM_NAMES.items()}
        values["hops"] = int(values["hops"])
        return cls(**values)


#: RelayParams field -> the vessel parameter (autopilot.vessel.params) it is built from.
RELAY_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "hops": "RLY_HOPS",
    "state_period_s": "RLY_STATE_S",
    "rate_bps": "RLY_RATE_BPS",
})


@dataclass(kw_only=True)
class RelayCounters:
    """What the relay did (counts since start)."""

    relayed: int = 0        # TUNNELs sent (first hops and re-relays)
    unwrapped: int = 0      # relayed frames handed to the core
    duplicates: int = 0     # relay events or frames already had (direct or relayed)
    refused: int = 0        # inner frames the signing policy or the decoder refused
    malformed: int = 0      # relay TUNNELs whose payload is not a relayed frame
    over_budget: int = 0    # relays dropped for the bandwidth bound
    too_long: int = 0       # frames too long for a TUNNEL


class RecentKeys:
    """Keys seen within ``window_s`` of the given clock, at most ``max_entries`` (oldest out
    first): the relay's duplicate filter."""

    def __init__(self, *, window_s: float = DEDUP_WINDOW_S, max_entries: int = DEDUP_MAX_ENTRIES) -> None:
        self.window_s, self.max_entries = window_s, max_entries
        self._seen_s: OrderedDict[Hashable, float] = OrderedDict()

    def __contains__(self, key: Hashable) -> bool:
        return key in self._seen_s

    def add(self, key: Hashable, now: float) -> None:
        seen = self._seen_s
        seen[key] = now
        seen.move_to_end(key)
        while seen and (len(seen) > self.max_entries or next(iter(seen.values())) < now - self.window_s):
            seen.popitem(last=False)


class Relay:
    """One vessel's relay (the module's docstring). ``sysid``: this vessel; ``leader``: the
    leader's sysid; ``fleet``: every vessel's sysid; ``relays``: whether this vessel relays
    (a follower); the parameters and the signing key come with :meth:`update`."""

    def __init__(self, *, sysid: int, leader: int, fleet: frozenset[int], relays: bool,
                 params: RelayParams = RelayParams(), key: bytes | None = None) -> None:
        self.sysid, self.leader, self.fleet, self.relays = sysid, leader, fleet, relays
        self.params = params
        self.counters = RelayCounters()
        self._params_of: object = None
        self._key: bytes | None = None
        self._decoder = SigningMAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._set_key(key)
        self._frames = RecentKeys()   # inner frames' bytes had (direct or relayed)
        self._events = RecentKeys()   # (relay_origin, relay_seq) had
        self._seq = 0
        self._state_at_s: dict[int, float] = {}
        self._tokens_bits = params.rate_bps * BUCKET_S
        self._bucket_s: float | None = None
        self._leader_relayed = False  # (the first relayed frame of the leader's is a log line)

    @classmethod
    def for_vessel(cls, scenario: Scenario, *, sysid: int, relays: bool) -> "Relay":
        """Vessel ``sysid``'s relay in ``scenario``'s fleet."""
        return cls(sysid=sysid, leader=scenario.leader.sysid, fleet=frozenset(v.sysid for v in scenario.vessels),
                   relays=relays)

    def take(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float, *, params: "Params",
             key: bytes | None) -> mavlink.MAVLink_message | None:
        """A peer's frame as the core takes it: a relay TUNNEL unwrapped (:meth:`unwrap`), any
        other frame checked by :meth:`heard`; the message to handle as heard from its origin, or
        None (a duplicate, refused, this vessel's own). ``params``: the parameters in force,
        ``key``: the fleet's signing key (:meth:`update`)."""
        self.update(params=params, values=params.values, key=key)
        if is_relay_tunnel(msg):
            return self.unwrap(out, msg, now)
        return None if self.heard(out, msg, now) else msg

    # -- settings ------------------------------------------------------------------------------
    def update(self, *, params: object, values: Mapping[str, float], key: bytes | None) -> None:
        """The parameters in force (``values``; rebuilt only when ``params``, their holder, is a
        new object) and the fleet's signing key (None: unsigned)."""
        if params is not self._params_of:
            self._params_of = params
            self.params = RelayParams.from_params(values)
        if key != self._key:
            self._set_key(key)

    def _set_key(self, key: bytes | None) -> None:
        self._key = key
        # the decoder only checks (it never signs); a new key starts every stream afresh
        apply_signing(self._decoder, None if key is None else SigningSetup(key=key))

    # -- frames heard directly -------------------------------------------------------------------
    def heard(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float) -> bool:
        """A frame heard directly from its sender: True if it is a duplicate (a relayed copy
        came first; the caller drops it); relayed (into ``out``) if this vessel relays it."""
        src = msg.get_srcSystem()
        kind = self._kind(msg, src)
        if kind is None:
            return False
        frame = bytes(msg.get_msgbuf())
        if frame in self._frames:
            self.counters.duplicates += 1
            return True
        self._frames.add(frame, now)
        if self.relays and self.params.hops >= 1 and self._wanted(msg, src, kind, now):
            seq, self._seq = self._seq, (self._seq + 1) % RELAY_SEQ_MODULUS
            self._send(out, frame, hops_left=self.params.hops - 1, origin=self.sysid, seq=seq, now=now)
        return False

    # -- relayed frames --------------------------------------------------------------------------
    def unwrap(self, out: CoreOutput, tunnel: mavlink.MAVLink_message, now: float) -> mavlink.MAVLink_message | None:
        """A relay TUNNEL (:func:`autopilot.mavlink.tunnel.is_relay_tunnel`): its inner message,
        to be treated as heard from its origin, or None (a duplicate, refused, malformed, or
        this vessel's own); relayed again (into ``out``) if hops are left and this vessel relays it."""
        try:
            relayed = relayed_frame_of(tunnel)
        except RelayFormatError:
            self.counters.malformed += 1
            return None
        event = (relayed.relay_origin, relayed.relay_seq)
        if event in self._events or relayed.frame in self._frames:
            self.counters.duplicates += 1
            return None
        msg = decode_relayed_frame(relayed.frame, self._decoder if self._key is not None else None)
        if msg is None:
            self.counters.refused += 1
            return None
        self._events.add(event, now)
        self._frames.add(relayed.frame, now)
        src = msg.get_srcSystem()
        if src == self.sysid:
            return None  # our own frame, relayed back
        if src == self.leader and not self._leader_relayed:
            self._leader_relayed = True
            out.log(f"relay: the leader's traffic heard through {tunnel.get_srcSystem()} "
                    f"(relayed first by {relayed.relay_origin})")
        kind = self._kind(msg, src)
        if (relayed.hops_left >= 1 and self.relays and self.params.hops >= 1 and kind is not None
                and self._wanted(msg, src, kind, now)):
            self._send(out, relayed.frame, hops_left=min(relayed.hops_left, self.params.hops) - 1,
                       origin=relayed.relay_origin, seq=relayed.relay_seq, now=now)
        self.counters.unwrapped += 1
        return msg

    # -- policy ----------------------------------------------------------------------------------
    def _kind(self, msg: mavlink.MAVLink_message, src: int) -> str | None:
        """"state", "route", "shape" or None (not the leader's traffic: never relayed)."""
        mtype = msg.get_type()
        if src == self.leader:
            if mtype == "GLOBAL_POSITION_INT":
                return "state"
            if mtype in PROTOCOL_MESSAGES or mtype == "NAMED_VALUE_INT" and msg.name == ROUTE_VERSION_NAME:
                return "route"
            if mtype == "NAMED_VALUE_FLOAT" and msg.name in SHAPE_NAMES:
                return "shape"
            return None
        if src in self.fleet and mtype in PROTOCOL_MESSAGES and msg.target_system == self.leader:
            return "route"
        return None

    def _wanted(self, msg: mavlink.MAVLink_message, src: int, kind: str, now: float) -> bool:
        """Whether to relay a frame of the leader's traffic: not one for this vessel alone, a
        state not sooner than ``state_period_s`` after the last relayed one of its origin."""
        if src == self.sysid or getattr(msg, "target_system", 0) == self.sysid:
            return False
        if kind == "state":
            last = self._state_at_s.get(src)
            period = self.params.state_period_s
            if last is not None and last <= now < last + period:
                return False
            self._state_at_s[src] = now
        return True

    def _send(self, out: CoreOutput, frame: bytes, *, hops_left: int, origin: int, seq: int, now: float) -> None:
        if len(frame) > MAX_RELAYED_FRAME_BYTES:
            self.counters.too_long += 1
            return
        if not self._spend(8 * (len(frame) + TUNNEL_OVERHEAD_BYTES), now):
            self.counters.over_budget += 1
            return
        self._events.add((origin, seq), now)
        out.send(Link.PEER, relay_tunnel(RelayedFrame(hops_left=hops_left, relay_origin=origin, relay_seq=seq,
                                                      frame=frame)), To.FLEET)
        self.counters.relayed += 1

    def _spend(self, bits: int, now: float) -> bool:
        """Take ``bits`` from the bucket (filled at ``rate_bps`` since the last call, at most
        BUCKET_S of it); False if it does not hold them."""
        rate = self.params.rate_bps
        if self._bucket_s is not None and now > self._bucket_s:
            self._tokens_bits = min(rate * BUCKET_S, self._tokens_bits + rate * (now - self._bucket_s))
        self._bucket_s = now  # (a clock that went back refills from there on)
        if self._tokens_bits < bits:
            return False
        self._tokens_bits -= bits
        return True
