"""The in-process fleet flies paper-obstacles as the real processes do.

The same mission, ``missions/paper-obstacles.toml``, flown two ways: by ``fleetpilot run
--speedup max`` (the simulator and five vessel processes over loopback UDP; the session's one
run, the ``flights`` fixture that tests/test_experiments.py asserts on too) and by the
in-process fleet (:func:`sim.inprocess.fly`: the same vessel cores, world and ground-station
steps in one process, every message as MAVLink bytes). Both must give the same outcome: the
mission completes with no collision, the same followers avoid the same obstacles in the same
episodes, starting and ending at the same times, the same follower sets the virtual obstacle,
and the formation converges at the same time, all within the spread of repeated UDP runs.

Times are counted from the leader's mission start (its "Planning" STATUSTEXT): a real run starts
it some 5-11 s of simulation time in (the processes come up while the simulator steps), the
in-process fleet at t = 0.

The spread, measured on 2026-12-16 on the project's shared 2-core machine (load 1.7-3.7, the
other engineers' work included):

- UDP: twelve ``fleetpilot run missions/paper-obstacles.toml --speedup max --no-plots --out
  /tmp/po-N --port-base <free>``, one at a time (13-24 s of wall time each; two of them the
  processes' side of benchmarks/bench_inprocess.py), times read from each run's metrics.json
  (``avoidance``, ``virtual_obstacles``, ``formation_converged_s``) minus its leader's "Planning"
  time in gcs-events.jsonl (4.8-11.0 s); the obstacle is the one nearest the follower as its
  episode began;
- in-process: three :func:`sim.inprocess.fly` runs (9.7-10.2 s of wall time each), identical to
  the tenth of a second (one process, no asynchrony: deterministic).

=========================  =================  ======  ==========
from the start, s          UDP, 12 runs       spread  in-process
=========================  =================  ======  ==========
5 at obstacle 1, start     174.0-175.0        1.0     174.4
5 at obstacle 1, end       212.0-214.2        2.2     213.4
3 at obstacle 1, start     175.2-175.8        0.6     175.2
3 at obstacle 1, end       196.4-196.8        0.4     196.8
3 at obstacle 3, start     588.8-593.6        4.8     590.0
3 at obstacle 3, end       645.8-650.4        4.6     647.0
5 at obstacle 3, start     609.4-613.8        4.4     610.6
5 at obstacle 3, end       693.4-698.4        5.0     694.8
5's virtual obstacle       624.4-629.0        4.6     625.6
  its x, y (m)             2987.7-2988.6,     0.9,    2987.7,
                           3325.8-3326.5      0.7     3325.9
formation converged        850.0-854.0        4.0     855.0
=========================  =================  ======  ==========

(convergence per UDP run: 850.0, 852.6, 850.4, 851.0, 852.4, 853.0, 853.0, 850.6, 854.0, 851.2,
853.8, 850.8; three runs with the vessel process from before the sans-I/O core, the same day:
851.8, 852.8, 852.6, the virtual obstacle's x up to 2988.7.)

Every episode and the virtual obstacle of the in-process fleet lie within the UDP runs' range,
so the one UDP run of a session differs from it by at most that range: the tolerance of the
episodes' and the virtual obstacle's times is the largest spread, 5.0 s; of its place, the
largest spread over all fifteen UDP runs, 1.0 m, and half a metre more. The convergence time
lies 1.0 s after the latest UDP run, and this is understood: it hangs on when a peer's state
arrives, a race over UDP (a state that comes before the receiver's own frame of the same
instant is stamped a step early, and the peer looks 1.5 m ahead); the in-process fleet
delivers the states of an instant after every frame of it, and delivering them as soon as they
are sent (in the scenario's order) converges at 843.0 s instead: the UDP runs lie between the
two. One more UDP run, on a machine at load 5 (three fleets' tests at once), converged at
848.8 s, so the spread over all thirteen is 5.2 s. The tolerance is that spread plus the offset,
5.2 + 1.0 s, plus one sample of trajectory.csv (1 s: convergence is read from its rows), rounded
up: 8.0 s.
"""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(1200)]

SCENARIO = "paper-obstacles"
#: the largest difference allowed in an avoidance episode's start or end and in the virtual
#: obstacle's time, s from the mission start (the UDP runs' largest spread)
EPISODE_TOLERANCE_S = 5.0
#: the largest difference allowed in the formation's convergence time, s from the mission start
#: (the UDP runs' spread, the in-process fleet's offset from them and one trajectory sample)
CONVERGENCE_TOLERANCE_S = 8.0
#: the largest difference allowed in the virtual obstacle's place, per coordinate, m (the UDP
#: runs' spread and half a metre)
VIRTUAL_OBSTACLE_TOLERANCE_M = 1.5


def episodes_from_start(flight) -> list[tuple[int, int, float, float]]:
    """``(sysid, obstacle, start_s, end_s)`` of every avoidance episode, the obstacle the one
    nearest the follower as the episode began, times from the mission start; in the order of
    (obstacle, sysid), which does not hang on which of two followers began a second earlier."""
    t0 = flight.start_s
    assert t0 is not None, "no 'Planning' STATUSTEXT from the leader"
    rows = [(e["sysid"], flight.nearest_obstacle(e["sysid"], e["start_s"]), e["start_s"] - t0, e["end_s"] - t0)
            for e in flight.episodes()]
    return sorted(rows, key=lambda r: (r[1], r[0]))


@pytest.fixture(scope="module")
def both(flights, flights_in_process):
    return flights(SCENARIO), flights_in_process(SCENARIO)


def test_both_complete_the_mission_with_no_collision(both):
    for flight in both:
        m = flight.metrics
        assert m["completed"] is True and m["collisions"] == [], flight.output[-3000:]
        assert m["min_obstacle_clearance_m"] > 0.0


def test_the_same_followers_avoid_the_same_obstacles_at_the_same_times(both):
    udp, in_process = both
    a, b = episodes_from_start(udp), episodes_from_start(in_process)
    assert [(sysid, obstacle) for sysid, obstacle, _, _ in a] == [(sysid, obstacle) for sysid, obstacle, _, _ in b]
    for (sysid, obstacle, start_a, end_a), (_, _, start_b, end_b) in zip(a, b):
        assert start_b == pytest.approx(start_a, abs=EPISODE_TOLERANCE_S), (sysid, obstacle, a, b)
        assert end_b == pytest.approx(end_a, abs=EPISODE_TOLERANCE_S), (sysid, obstacle, a, b)


def test_the_same_follower_sets_the_virtual_obstacle_at_the_same_time(both):
    udp, in_process = both
    a, b = udp.metrics["virtual_obstacles"], in_process.metrics["virtual_obstacles"]
    assert [v["sysid"] for v in a] == [v["sysid"] for v in b]
    for va, vb in zip(a, b):
        assert vb["t_s"] - in_process.start_s == pytest.approx(va["t_s"] - udp.start_s, abs=EPISODE_TOLERANCE_S)
        assert vb["xy_m"] == pytest.approx(va["xy_m"], abs=VIRTUAL_OBSTACLE_TOLERANCE_M)


def test_the_formation_converges_at_the_same_time(both):
    udp, in_process = both
    converged = [f.metrics["formation_converged_s"] for f in both]
    assert None not in converged
    assert converged[1] - in_process.start_s == pytest.approx(converged[0] - udp.start_s,
                                                              abs=CONVERGENCE_TOLERANCE_S)
