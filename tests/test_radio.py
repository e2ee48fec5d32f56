"""The radio model (sim/radio.py): its statistics match its settings within confidence bounds for
the sample size, and its mechanics (range, FIFO, the bandwidth's queue, the ideal link,
determinism) are exact.

Bounds: a rate estimated from N independent trials is within 4 standard errors,
4 sqrt(p (1 - p) / N), of its setting (a run is seeded, so each test is one fixed draw; 4 sigma
leaves a chance of about 6e-5 that a correct model fails with a new seed).
"""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import stats as sps

from autopilot.scenario import RadioSpec
from sim.radio import Radio

FRAME = bytes(40)  # a GLOBAL_POSITION_INT frame is 40 bytes unsigned
NEAR = {1: (0.0, 0.0), 2: (100.0, 0.0), 3: (0.0, 100.0)}


def frame(sender: int, n: int, size: int = 40) -> bytes:
    """A distinct frame: sender and sequence number in its first bytes."""
    return bytes([sender]) + n.to_bytes(4, "big") + bytes(max(0, size - 5))


def seq_of(f: bytes) -> int:
    return int.from_bytes(f[1:5], "big")


def fly(radio: Radio, *, n: int, period_s: float, sender: int = 1, positions=None, size: int = 40):
    """``sender`` sends frame k at k * period_s, a step at every send time before it; returns
    every receiver's (step time, frame) deliveries, after a last step 100 s on."""
    got: dict[int, list[tuple[float, bytes]]] = {r: [] for r in radio.sysids}
    positions = positions or {s: NEAR.get(s, (0.0, 0.0)) for s in radio.sysids}
    for k in range(n + 1):
        t = k * period_s if k < n else n * period_s + 100.0
        for r, frames in radio.step(t, positions).items():
            got[r] += [(t, f) for f in frames]
        if k < n:
            radio.transmit(sender, frame(sender, k, size), t_s=t)
    return got


def within_sigmas(estimate: float, p: float, n: int, k: float = 4.0) -> bool:
    return abs(estimate - p) <= k * math.sqrt(p * (1 - p) / n)


# ------------------------------------------------------------------------------------------------
def test_ideal_link_delivers_everything_at_the_next_step_with_no_random_draw(monkeypatch):
    def no_draws(*args, **kwargs):
        raise AssertionError("the ideal link drew a random number")

    monkeypatch.setattr(np.random, "default_rng", no_draws)
    radio = Radio(None, sysids=(3, 1, 2))
    assert radio.step(0.0, {}) == {1: [], 2: [], 3: []}
    radio.transmit(2, b"b", t_s=0.0)
    radio.transmit(1, b"a", t_s=0.0)
    radio.transmit(1, b"c", t_s=0.0)
    assert radio.step(0.1, {}) == {1: [b"b"], 2: [b"a", b"c"], 3: [b"a", b"c", b"b"]}  # ties: sender, then order
    assert radio.step(0.2, {}) == {1: [], 2: [], 3: []}
    s = radio.stats()
    assert s["ideal"] is True and s["settings"] == {}
    assert s["transmissions"] == {"1": 2, "2": 1, "3": 0} and s["deliveries"] == {"1": 1, "2": 2, "3": 3}
    assert all(v == {"range": 0, "random": 0, "burst": 0, "queue": 0} for v in s["losses"].values())
    json.dumps(s)


def test_worst_peer_age_is_the_longest_silence_from_each_sender():
    radio = Radio(None, sysids=(1, 2))
    for k in range(50):  # 1 sends at 5 Hz (every other step of 0.1 s), 2 never
        t = k * 0.1
        radio.step(t, {})
        if k % 2 == 0:
            radio.transmit(1, b"x", t_s=t)
    ages = radio.stats()["worst_peer_age_s"]
    assert ages["2"]["1"] == pytest.approx(0.2)  # heard at 0.1 (age 0.1), 0.2 (age 0.2), 0.3 (age 0.1)...
    assert ages["1"]["2"] is None  # never heard


def test_independent_loss_rate_matches_its_setting():
    loss, n = 0.3, 20_000
    radio = Radio(RadioSpec(loss=loss, seed=1), sysids=(1, 2, 3))
    got = fly(radio, n=n, period_s=0.1)
    for r in (2, 3):
        lost = 1 - len(got[r]) / n
        assert within_sigmas(lost, loss, n), (r, lost)
        assert radio.stats()["losses"][str(r)]["random"] == n - len(got[r])
    # the two receivers' losses are independent: both lose a frame about loss^2 of the time
    both = n - len({seq_of(f) for _, f in got[2]} | {seq_of(f) for _, f in got[3]})
    assert within_sigmas(both / n, loss**2, n)


def test_bursts_have_their_mean_length_and_interval():
    """Bursts of mean 2 s every 30 s, sampled by a frame every 0.1 s for 20000 s (about 625
    bursts): the fraction of frames lost is the chain's pi_B = 2 / 32 within 4 standard errors
    of a two-state Markov chain's occupation time (sigma^2 = 2 pi_B pi_G / ((lambda + mu) T));
    runs of lost frames last 2 s on average and the gaps between them 30 s, within 4 standard
    errors of an exponential mean (mean / sqrt(bursts)) plus one sample period (and, for the
    gaps, the bursts too short to be sampled, a fraction period / burst mean of them, which
    merge two gaps into one)."""
    mean_s, interval_s, period_s, duration_s = 2.0, 30.0, 0.1, 20_000.0
    n = int(duration_s / period_s)
    radio = Radio(RadioSpec(burst_mean_s=mean_s, burst_interval_s=interval_s, seed=3), sysids=(1, 2))
    got = fly(radio, n=n, period_s=period_s)
    received = np.zeros(n, dtype=bool)
    received[[seq_of(f) for _, f in got[2]]] = True
    pi_b = mean_s / (mean_s + interval_s)
    rate = 1 / mean_s + 1 / interval_s
    sigma = math.sqrt(2 * pi_b * (1 - pi_b) / (rate * duration_s))
    assert abs((~received).mean() - pi_b) <= 4 * sigma
    assert radio.stats()["losses"]["2"]["burst"] == int((~received).sum())
    # runs of lost (bursts) and received (intervals) frames
    edges = np.flatnonzero(np.diff(received.astype(int))) + 1
    runs = np.split(received, edges)[1:-1]  # whole runs only
    bursts = [len(r) * period_s for r in runs if not r[0]]
    gaps = [len(r) * period_s for r in runs if r[0]]
    assert len(bursts) > 400
    assert abs(np.mean(bursts) - mean_s) <= 4 * mean_s / math.sqrt(len(bursts)) + period_s
    assert abs(np.mean(gaps) - interval_s) <= 4 * interval_s / math.sqrt(len(gaps)) + period_s \
        + interval_s * period_s / mean_s
    # exponential: the lengths' standard deviation is about their mean
    assert np.std(bursts) == pytest.approx(np.mean(bursts), rel=0.2)


def test_latency_and_jitter_are_uniform_on_their_interval():
    """A frame every second (so FIFO never binds), probed every 2 ms from latency to latency +
    jitter + 10 ms: the delays are uniform on [latency, latency + jitter] by the
    Kolmogorov-Smirnov test (its statistic within the 0.1 % critical value, 1.95 / sqrt(N), plus
    one probe's quantisation, 2 ms / jitter)."""
    latency_s, jitter_s, probe_s, n = 0.5, 0.2, 0.002, 2000
    radio = Radio(RadioSpec(latency_s=latency_s, jitter_s=jitter_s, seed=5), sysids=(1, 2))
    delays = []
    for k in range(n):
        radio.transmit(1, frame(1, k), t_s=float(k))
        for j in range(int((jitter_s + 0.01) / probe_s) + 1):
            t = k + latency_s + j * probe_s
            if radio.step(t, NEAR)[2]:
                delays.append(t - k)
                break
    assert len(delays) == n
    assert min(delays) >= latency_s - 1e-9 and max(delays) <= latency_s + jitter_s + probe_s + 1e-9
    d = sps.kstest((np.array(delays) - latency_s) / jitter_s, "uniform").statistic
    assert d <= 1.95 / math.sqrt(n) + probe_s / jitter_s
    assert abs(np.mean(delays) - (latency_s + jitter_s / 2)) <= 4 * jitter_s / math.sqrt(12 * n) + probe_s


def test_a_pair_never_reorders():
    radio = Radio(RadioSpec(jitter_s=1.0, seed=2), sysids=(1, 2))
    got = fly(radio, n=2000, period_s=0.01)
    assert [seq_of(f) for _, f in got[2]] == list(range(2000))  # jitter 100 periods, still in order


def test_bandwidth_bounds_the_throughput():
    """100-byte frames offered at 20 per second to a 9600 bit/s transmitter (12 per second):
    what arrives by T is what the transmitter can send by T, and the rest is dropped from the
    queue (one second of bandwidth by default: at most 12 frames wait)."""
    bandwidth_bps, size, period_s, n = 9600.0, 100, 0.05, 2000
    radio = Radio(RadioSpec(bandwidth_bps=bandwidth_bps, seed=0), sysids=(1, 2))
    got = fly(radio, n=n, period_s=period_s, size=size)
    per_frame_s = 8 * size / bandwidth_bps
    by_100 = sum(1 for t, _ in got[2] if t <= 100.0)
    assert abs(by_100 - 100.0 / per_frame_s) <= 1
    s = radio.stats()
    assert len(got[2]) + s["losses"]["1"]["queue"] == n
    waits = [t - seq_of(f) * period_s for t, f in got[2] if t < n * period_s]  # delivered while sending
    assert max(waits) <= 1.0 + per_frame_s + period_s  # the queue holds one second of bandwidth


def test_a_full_queue_drops_the_oldest_waiting_frame():
    # airtime 1 s per frame, room for two waiting: of five handed in at once, the first goes on
    # the air at once, the second and third (the oldest waiting) are dropped
    radio = Radio(RadioSpec(bandwidth_bps=8 * 40, queue_bytes=80), sysids=(1, 2))
    for k in range(5):
        radio.transmit(1, frame(1, k), t_s=0.0)
    got = {t: [seq_of(f) for f in radio.step(t, NEAR)[2]] for t in (0.5, 1.0, 2.0, 3.0, 4.0)}
    assert got == {0.5: [], 1.0: [0], 2.0: [3], 3.0: [4], 4.0: []}
    assert radio.stats()["losses"]["1"]["queue"] == 2


def test_nothing_beyond_range():
    radio = Radio(RadioSpec(range_m=1000.0), sysids=(1, 2, 3))
    where = {1: (0.0, 0.0), 2: (999.0, 0.0), 3: (600.0, 801.0)}  # 3 at 1000.2 m
    got = fly(radio, n=100, period_s=0.1, positions=where)
    assert len(got[2]) == 100 and got[3] == []
    assert radio.stats()["losses"]["3"] == {"range": 100, "random": 0, "burst": 0, "queue": 0}
    radio.transmit(1, b"x", t_s=200.0)
    assert radio.step(200.1, {**where, 3: (600.0, 799.0)})[3] == [b"x"]  # in range at the end of its airtime


def _hand_in_and_step(spec: RadioSpec, plan, shuffle: random.Random | None):
    radio = Radio(spec, sysids=(1, 2, 3, 4))
    out = []
    for k, per_sender in enumerate(plan):
        t = k * 0.1
        where = {s: (300.0 * s * math.cos(0.01 * k * s), 300.0 * math.sin(0.01 * k)) for s in radio.sysids}
        out.append(radio.step(t, where))
        sends = [(s, frame(s, 100 * k + i)) for s, count in zip(radio.sysids, per_sender) for i in range(count)]
        if shuffle is not None:  # different senders interleaved differently, each sender's order kept
            order = [s for s, _ in sends]
            shuffle.shuffle(order)
            queues = {s: [f for s2, f in sends if s2 == s] for s in radio.sysids}
            sends = [(s, queues[s].pop(0)) for s in order]
        for s, f in sends:
            radio.transmit(s, f, t_s=t)
    return out, radio.stats()


@settings(max_examples=25, deadline=None)
@given(
    loss=st.floats(0.0, 0.9), latency_s=st.floats(0.0, 1.0), jitter_s=st.floats(0.0, 1.0),
    burst_mean_s=st.sampled_from([0.0, 0.5, 2.0]), bandwidth_bps=st.sampled_from([math.inf, 4000.0, 20000.0]),
    range_m=st.sampled_from([math.inf, 700.0]), seed=st.integers(0, 2**32),
    plan=st.lists(st.tuples(*[st.integers(0, 3)] * 4), min_size=5, max_size=40), shuffle_seed=st.integers(0, 99),
)
def test_the_result_does_not_depend_on_how_senders_interleave(loss, latency_s, jitter_s, burst_mean_s, bandwidth_bps,
                                                              range_m, seed, plan, shuffle_seed):
    spec = RadioSpec(loss=loss, latency_s=latency_s, jitter_s=jitter_s, burst_mean_s=burst_mean_s, burst_interval_s=3.0,
                     bandwidth_bps=bandwidth_bps, range_m=range_m, seed=seed)
    plan = plan + [(0, 0, 0, 0)] * 40  # let everything arrive
    a = _hand_in_and_step(spec, plan, None)
    b = _hand_in_and_step(spec, plan, random.Random(shuffle_seed))
    assert a == b
    steps, stats = a
    delivered = sum(len(v) for step in steps for v in step.values())
    losses = sum(v for r in stats["losses"].values() for k, v in r.items() if k != "queue")
    sent_on_air = sum(sum(p) for p in plan) - sum(r["queue"] for r in stats["losses"].values())
    assert delivered + losses == 3 * sent_on_air  # every frame on the air is received or lost by each other vessel


def test_a_seed_gives_one_run_and_another_seed_another():
    spec = RadioSpec(loss=0.5, jitter_s=0.3, burst_mean_s=1.0, burst_interval_s=5.0, seed=11)
    plan = [(1, 2, 0, 1)] * 200
    assert _hand_in_and_step(spec, plan, None) == _hand_in_and_step(spec, plan, None)
    other = RadioSpec(loss=0.5, jitter_s=0.3, burst_mean_s=1.0, burst_interval_s=5.0, seed=12)
    assert _hand_in_and_step(spec, plan, None) != _hand_in_and_step(other, plan, None)


def test_stats_are_json_with_the_settings():
    radio = Radio(RadioSpec(loss=0.1, range_m=5000.0, seed=4), sysids=(1, 2))
    fly(radio, n=10, period_s=0.1)
    s = json.loads(json.dumps(radio.stats()))
    assert s["ideal"] is False
    assert s["settings"] == {"range_m": 5000.0, "loss": 0.1, "latency_s": 0.0, "jitter_s": 0.0, "burst_mean_s": 0.0,
                             "burst_interval_s": 30.0, "bandwidth_bps": None, "queue_bytes": None, "seed": 4}
    assert s["transmissions"] == {"1": 10, "2": 0}


# ------------------------------------------------------------------------------------------------
# The in-process fleet's peer traffic goes over the radio
# ------------------------------------------------------------------------------------------------
def _fly_briefly(tmp_path, radio: RadioSpec | None, *, duration_s: float = 30.0):
    import dataclasses

    from autopilot.scenario import load_scenario
    from sim.inprocess import fly

    missions = Path(__file__).resolve().parent.parent / "missions"
    scenario = dataclasses.replace(load_scenario(missions / "paper-obstacles.toml"), radio=radio)
    run = fly(scenario, duration_s=duration_s, out_dir=tmp_path)
    return run, json.loads((tmp_path / "sim-summary.json").read_text())["radio"]


def test_the_in_process_fleet_sends_every_peer_message_once_on_the_ideal_link(tmp_path):
    run, radio = _fly_briefly(tmp_path, None)
    assert radio["ideal"] is True
    sent, got = sum(radio["transmissions"].values()), sum(radio["deliveries"].values())
    # each vessel's state at 5 Hz once (a broadcast), every frame to the 4 others by the next step
    assert all(140 <= n <= 400 for n in radio["transmissions"].values()), radio["transmissions"]
    assert 4 * sent - 4 * 10 <= got <= 4 * sent  # the last step's frames are still on the air
    ages = run.metrics["radio"]["worst_peer_age_s"]
    # the state stream's period, 0.2 s; 0.4 where the stream skips a beat (its deadline, t + 0.2,
    # is sometimes a rounding above the step two on)
    assert set(ages) == {"2", "3", "4", "5"} and all(0.2 - 1e-9 <= a <= 0.4 + 1e-9 for a in ages.values())


def test_the_in_process_fleet_loses_peer_messages_beyond_range(tmp_path):
    run, radio = _fly_briefly(tmp_path, RadioSpec(range_m=900.0, loss=0.2, seed=3))
    assert radio["ideal"] is False and radio["settings"]["range_m"] == 900.0
    losses = radio["losses"]
    assert all(losses[k]["range"] > 0 for k in "12345") and losses["1"]["random"] > 0
    # followers 2 and 4 start 825 and 781 m from the leader, 3 and 5 1.5 and 1.8 km
    ages = run.metrics["radio"]["worst_peer_age_matrix_s"]
    assert ages["3"]["1"] is None and ages["5"]["1"] is None
    assert ages["2"]["1"] is not None and ages["4"]["1"] is not None
