"""The vessels' radio: a seeded broadcast medium in simulation time, through which all
vessel-to-vessel traffic passes (peer states, the leader's route and its acks).

Pure: no I/O, no wall clock. The simulator hands in what each vessel sends
(:meth:`Radio.transmit`, once per message: a broadcast, not one per recipient) and, once per
step, asks what has arrived (:meth:`Radio.step`); both the UDP lockstep and the in-process
fleet use it the same way. Settings: :class:`autopilot.scenario.RadioSpec` (the scenario's
``[radio]`` table); ``None`` is the ideal link.

**The model** (times in seconds of simulation time, distances in metres, sizes in bytes):

- *Transmitter*, one per vessel, serial: a frame handed in at t_in waits in the vessel's queue
  until the transmitter is free, then is on the air for its airtime ``8 * len / bandwidth_bps``:
  start = max(t_in, end of the previous frame), end = start + airtime. When the bytes waiting
  (frames not yet on the air) exceed the queue's capacity (``queue_bytes``, default one second of
  bandwidth), the oldest waiting frame is dropped (``losses[sender]["queue"]``). With unlimited
  bandwidth the airtime is 0 and nothing waits.
- *Reception*, decided at the end of the airtime, for every other vessel (the positions are
  those of the step in which the airtime ends), in this order of reasons:
  beyond ``range_m`` (distance > range_m: ``"range"``, a hard edge), else in a burst of that
  directed pair (``"burst"``), else lost at random with probability ``loss`` (``"random"``),
  else received.
- *Bursts* (Gilbert-Elliott, in continuous time, one independent chain per directed pair):
  two states, good G and bad B; everything is lost in B, ``loss`` applies in G. The holding
  times are exponential: mean ``burst_interval_s`` in G (rate lambda = 1 / burst_interval_s,
  G -> B) and ``burst_mean_s`` in B (rate mu = 1 / burst_mean_s, B -> G). The chain starts at
  t = 0 in its stationary distribution; the fraction of time in bursts is
  pi_B = lambda / (lambda + mu) = burst_mean_s / (burst_mean_s + burst_interval_s) and bursts
  start on average every burst_mean_s + burst_interval_s. ``burst_mean_s = 0``: no bursts.
- *Delay*: arrival = end + ``latency_s`` + U * ``jitter_s``, U ~ U(0, 1), then FIFO per directed
  pair (a serial radio does not reorder): arrival = max(arrival, the pair's previous arrival).
  A frame is delivered by the first step whose time is at or after its arrival.
- *Ideal link* (spec ``None``): every frame reaches every other vessel at its hand-in time, so
  it is delivered by the next step; no random draw at all.

**Random numbers**: numpy Generators seeded from ``SeedSequence([seed, stream, sender,
receiver])``: per directed pair one stream for its burst chain and one for its frames (two
uniforms per frame and receiver, the loss draw and the jitter draw, always drawn, in range or
not, so runs that differ only in ``loss`` see the same numbers). Nothing depends on the order
in which different senders' frames are handed in within a step: queues are per sender, streams
per pair, and deliveries are sorted by (arrival, sender sysid, the sender's order).

**Statistics** (:meth:`Radio.stats`, JSON-ready, ``sim-summary.json``'s ``radio``): frames handed
in per sender, delivered per receiver, lost per receiver by reason (``queue``: dropped by that
vessel as sender), and the worst peer age per receiver and sender: at each step, the step's time
minus the hand-in time of the latest frame from that sender delivered to that receiver, the
maximum over the run from the first such delivery (``null`` if none ever came).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from autopilot.scenario import RadioSpec

#: Times within this of each other are the same instant (a step's time is k * step_s, an
#: arrival a sum of floats), s.
TIME_TOLERANCE_S = 1e-9
#: Uniforms drawn from a stream at a time (the sequence does not depend on it).
DRAW_BLOCK = 512
#: Loss reasons, as :meth:`Radio.stats` counts them.
LOSS_REASONS = ("range", "random", "burst", "queue")
#: Stream numbers of the seed sequence.
_CHAIN_STREAM, _FRAME_STREAM = 1, 2


class _Uniforms:
    """A seeded stream of U(0, 1) numbers, drawn in blocks of :data:`DRAW_BLOCK`."""

    def __init__(self, entropy: Sequence[int]) -> None:
        self._rng = np.random.default_rng(np.random.SeedSequence(list(entropy)))
        self._block: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._block):
            self._block, self._i = self._rng.random(DRAW_BLOCK).tolist(), 0
        self._i += 1
        return self._block[self._i - 1]


class _BurstChain:
    """The Gilbert-Elliott chain of one directed pair, advanced lazily to non-decreasing times:
    holding times -mean * ln(1 - U), mean ``good_mean_s`` in G and ``bad_mean_s`` in B."""

    def __init__(self, stream: _Uniforms, *, good_mean_s: float, bad_mean_s: float) -> None:
        self._u, self._means = stream, (good_mean_s, bad_mean_s)
        self.bad = stream.next() < bad_mean_s / (bad_mean_s + good_mean_s)  # stationary at t = 0
        self._flip_s = self._holding_s()

    def _holding_s(self) -> float:
        return -self._means[self.bad] * math.log1p(-self._u.next())

    def bad_at(self, t_s: float) -> bool:
        while self._flip_s <= t_s:
            self.bad = not self.bad
            self._flip_s += self._holding_s()
        return self.bad


@dataclass(kw_only=True)
class _Pair:
    """One directed pair's state: its streams, its frames in flight (arrival order), the
    latest arrival (FIFO), the hand-in time of the latest frame delivered and the worst age."""

    frames: _Uniforms | None = None
    chain: _BurstChain | None = None
    in_flight: deque[tuple[float, int, bytes, float]] = field(default_factory=deque)  # arrival, order, frame, t_in
    last_arrival_s: float = -math.inf
    last_delivered_sent_s: float | None = None
    worst_age_s: float | None = None


@dataclass(kw_only=True)
class _Transmitter:
    """One vessel's serial transmitter: frames waiting (t_in, order, frame), frames on the air
    (end of airtime, order, frame, t_in), when it is free next, s."""

    waiting: deque[tuple[float, int, bytes]] = field(default_factory=deque)
    waiting_bytes: int = 0
    on_air: deque[tuple[float, int, bytes, float]] = field(default_factory=deque)
    free_s: float = -math.inf
    handed_in: int = 0

    def advance(self, t_s: float, *, bandwidth_bps: float) -> None:
        """Put on the air every waiting frame whose start, max(t_in, free), is at or before ``t_s``."""
        while self.waiting and max(self.waiting[0][0], self.free_s) <= t_s + TIME_TOLERANCE_S:
            t_in, order, frame = self.waiting.popleft()
            self.waiting_bytes -= len(frame)
            start_s = max(t_in, self.free_s)
            self.free_s = start_s + 8.0 * len(frame) / bandwidth_bps
            self.on_air.append((self.free_s, order, frame, t_in))


class Radio:
    """The radio of the vessels ``sysids`` with ``spec`` (None: the ideal link); see the
    module's docstring for the model."""

    def __init__(self, spec: RadioSpec | None, *, sysids: Sequence[int]) -> None:
        self.spec = spec
        self.sysids = tuple(sorted(sysids))
        if len(set(self.sysids)) != len(self.sysids):
            raise ValueError(f"Radio: repeated sysids in {sysids!r}")
        self._tx = {s: _Transmitter() for s in self.sysids}
        self._pairs = {(s, r): self._new_pair(s, r) for s in self.sysids for r in self.sysids if r != s}
        self._deliveries = {s: 0 for s in self.sysids}
        self._losses = {s: dict.fromkeys(LOSS_REASONS, 0) for s in self.sysids}
        self._ideal: list[tuple[int, int, bytes, float]] = []  # the ideal link's frames: sender, order, frame, t_in

    @property
    def ideal(self) -> bool:
        return self.spec is None

    def _new_pair(self, sender: int, receiver: int) -> _Pair:
        spec = self.spec
        if spec is None:
            return _Pair()
        chain = None
        if spec.burst_mean_s > 0:
            chain = _BurstChain(_Uniforms([spec.seed, _CHAIN_STREAM, sender, receiver]),
                                good_mean_s=spec.burst_interval_s, bad_mean_s=spec.burst_mean_s)
        return _Pair(frames=_Uniforms([spec.seed, _FRAME_STREAM, sender, receiver]), chain=chain)

    # -- the air ---------------------------------------------------------------------------------
    def transmit(self, sender: int, frame: bytes, *, t_s: float) -> None:
        """``sender`` puts ``frame`` (one MAVLink frame or several, bytes) on the air at ``t_s``
        (s of simulation time): every other vessel may receive it."""
        tx = self._tx.get(sender)
        if tx is None:
            raise ValueError(f"Radio: sysid {sender} is not one of the fleet's {self.sysids}")
        order = tx.handed_in
        tx.handed_in += 1
        spec = self.spec
        if spec is None:
            self._ideal.append((sender, order, bytes(frame), t_s))
            return
        tx.advance(t_s, bandwidth_bps=spec.bandwidth_bps)
        tx.waiting.append((t_s, order, bytes(frame)))
        tx.waiting_bytes += len(frame)
        tx.advance(t_s, bandwidth_bps=spec.bandwidth_bps)
        capacity = spec.queue_capacity_bytes
        while tx.waiting and tx.waiting_bytes > capacity:  # a full queue drops its oldest
            _, _, dropped = tx.waiting.popleft()
            tx.waiting_bytes -= len(dropped)
            self._losses[sender]["queue"] += 1

    def step(self, t_s: float, positions_xy_m: Mapping[int, tuple[float, float]]) -> dict[int, list[bytes]]:
        """Run the air up to ``t_s`` (s): for each vessel, the frames that arrive by then, in
        arrival order (ties: by sender sysid, then the sender's order). ``positions_xy_m``: each
        vessel's position now (local x east, y north, m), for the range of the frames whose
        airtime ends in this step."""
        if self.spec is None:
            arrived: dict[int, list[tuple[float, int, int, bytes, float]]] = {r: [] for r in self.sysids}
            keep = []
            for sender, order, frame, t_in in self._ideal:
                if t_in > t_s + TIME_TOLERANCE_S:
                    keep.append((sender, order, frame, t_in))
                    continue
                for r in self.sysids:
                    if r != sender:
                        arrived[r].append((t_in, sender, order, frame, t_in))
            self._ideal = keep
        else:
            for sender in self.sysids:
                tx = self._tx[sender]
                tx.advance(t_s, bandwidth_bps=self.spec.bandwidth_bps)
                while tx.on_air and tx.on_air[0][0] <= t_s + TIME_TOLERANCE_S:
                    self._receive(sender, *tx.on_air.popleft(), positions_xy_m)
            arrived = {r: [] for r in self.sysids}
            for (sender, r), pair in self._pairs.items():
                while pair.in_flight and pair.in_flight[0][0] <= t_s + TIME_TOLERANCE_S:
                    arrival_s, order, frame, t_in = pair.in_flight.popleft()
                    arrived[r].append((arrival_s, sender, order, frame, t_in))
        out: dict[int, list[bytes]] = {}
        for r, items in arrived.items():
            items.sort(key=lambda a: a[:3])
            for _, sender, _, _, t_in in items:
                pair = self._pairs[(sender, r)]
                pair.last_delivered_sent_s = t_in if pair.last_delivered_sent_s is None \
                    else max(pair.last_delivered_sent_s, t_in)
            out[r] = [a[3] for a in items]
            self._deliveries[r] += len(items)
        for pair in self._pairs.values():
            if pair.last_delivered_sent_s is not None:
                age_s = t_s - pair.last_delivered_sent_s
                pair.worst_age_s = age_s if pair.worst_age_s is None else max(pair.worst_age_s, age_s)
        return out

    def _receive(self, sender: int, end_s: float, order: int, frame: bytes, t_in: float,
                 positions_xy_m: Mapping[int, tuple[float, float]]) -> None:
        """The end of a frame's airtime: each other vessel receives it (in flight to it) or not."""
        spec = self.spec
        assert spec is not None
        finite_range = math.isfinite(spec.range_m)
        if finite_range:
            sx, sy = positions_xy_m[sender]
        for r in self.sysids:
            if r == sender:
                continue
            pair = self._pairs[(sender, r)]
            u_loss, u_jitter = pair.frames.next(), pair.frames.next()
            if finite_range:
                rx, ry = positions_xy_m[r]
                if math.hypot(rx - sx, ry - sy) > spec.range_m:
                    self._losses[r]["range"] += 1
                    continue
            if pair.chain is not None and pair.chain.bad_at(end_s):
                self._losses[r]["burst"] += 1
                continue
            if u_loss < spec.loss:
                self._losses[r]["random"] += 1
                continue
            arrival_s = max(end_s + spec.latency_s + u_jitter * spec.jitter_s, pair.last_arrival_s)
            pair.last_arrival_s = arrival_s
            pair.in_flight.append((arrival_s, order, frame, t_in))

    # -- what happened ---------------------------------------------------------------------------
    def settings(self) -> dict[str, Any]:
        """The spec's fields (JSON: an unlimited range or bandwidth, and the default queue, are
        null); empty for the ideal link."""
        if self.spec is None:
            return {}
        return {f.name: (None if isinstance(v := getattr(self.spec, f.name), float) and math.isinf(v) else v)
                for f in fields(self.spec)}

    def worst_peer_age_s(self) -> dict[int, dict[int, float | None]]:
        """receiver -> sender -> the worst peer age over the run so far, s (None: never heard)."""
        return {r: {s: self._pairs[(s, r)].worst_age_s for s in self.sysids if s != r} for r in self.sysids}

    def stats(self) -> dict[str, Any]:
        """The run's radio, JSON-ready (sysids as strings): ``ideal``, ``settings``,
        ``transmissions`` (frames handed in per sender), ``deliveries`` (frames delivered per
        receiver), ``losses`` (per receiver: ``range``, ``random``, ``burst``; ``queue``: that
        vessel's frames dropped as sender), ``worst_peer_age_s`` (receiver -> sender -> s, null:
        never heard); see the module's docstring."""
        def rounded(v: float | None) -> float | None:
            return None if v is None else round(v, 6)

        return {
            "ideal": self.ideal,
            "settings": self.settings(),
            "transmissions": {str(s): self._tx[s].handed_in for s in self.sysids},
            "deliveries": {str(s): n for s, n in self._deliveries.items()},
            "losses": {str(s): dict(v) for s, v in self._losses.items()},
            "worst_peer_age_s": {str(r): {str(s): rounded(a) for s, a in row.items()}
                                 for r, row in self.worst_peer_age_s().items()},
        }
