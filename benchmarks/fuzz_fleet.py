"""Fuzz a whole fleet for longer than the test suite does (issue 11) and print what it found.

    PYTHONPATH=$PWD python benchmarks/fuzz_fleet.py [SCENARIO] [--per-step N] [--seeds 1 2 3]

For each seed: the scenario flown in one process (:mod:`sim.inprocess`) plain, then again with
``--per-step`` fuzzed datagrams (every ``common`` message type, random, extreme and NaN fields,
from strangers: :mod:`sim.fuzz`) given to every vessel on every link each step. Prints the
datagrams and messages sent, what the vessels dropped (simulator-link frames by reason, peer
messages, peer-table refusals, commands refused), and the anomalies: a run whose completion,
end time (beyond 1 s), final slot errors (beyond 1 m) or collisions differ from the plain run's,
or an exception from a core (a bug: its traceback is printed). Exit 0 with no anomaly, 1 with.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

from autopilot.scenario import load_scenario
from sim.fuzz import COMMON_MESSAGES, FuzzedFleet
from sim.inprocess import fly

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "missions" / "paper-formation.toml"


def anomalies(plain, fuzzed) -> list[str]:
    found = []
    if fuzzed.completed != plain.completed:
        found.append(f"completed {fuzzed.completed} ({fuzzed.reason}), plain {plain.completed}")
    if abs(fuzzed.end_s - plain.end_s) > 1.0:
        found.append(f"ended at {fuzzed.end_s:.1f} s, plain at {plain.end_s:.1f} s")
    for sysid, error_m in plain.final_errors_m().items():
        if abs(fuzzed.final_errors_m().get(sysid, float("inf")) - error_m) > 1.0:
            found.append(f"vessel {sysid} final slot error {fuzzed.final_errors_m().get(sysid)} m, plain {error_m:.1f} m")
    if len(fuzzed.collisions) != len(plain.collisions):
        found.append(f"{len(fuzzed.collisions)} collisions, plain {len(plain.collisions)}")
    return found


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO)
    p.add_argument("--per-step", type=int, default=2, help="fuzzed datagrams per vessel, link and step")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    plain = fly(scenario)
    print(f"{scenario.name}: plain run {plain.summary()}")
    total_anomalies = 0
    print(f"{'seed':>6} {'datagrams':>10} {'messages':>9} {'types':>6} {'undecodable':>11} {'wall s':>7} "
          f"{'sim drops':>28} {'peer drops':>10} {'peer table':>18} {'refused ids':>11}  anomalies")
    for seed in args.seeds:
        fleet = FuzzedFleet(scenario, seed=seed, per_step=args.per_step)
        t0 = time.perf_counter()
        try:
            fuzzed = fleet.run()
        except Exception:  # noqa: BLE001  a core that raises on input is the anomaly we look for
            print(f"{seed:>6} an exception from the fleet after {fleet.sent} datagrams:")
            traceback.print_exc()
            total_anomalies += 1
            continue
        wall_s = time.perf_counter() - t0
        sim_drops: Counter[str] = Counter()
        peer_table: Counter[str] = Counter()
        peer_drops = refused = 0
        for core in fleet.cores.values():
            sim_drops.update({d.name.lower(): n for d, n in core.sim_link.dropped.items()})
            peer_table.update(core.peers.rejected)
            peer_drops += core.invalid_peer_messages
            refused += len(core.commands.refused_senders)
        found = anomalies(plain, fuzzed)
        total_anomalies += len(found)
        sims = ",".join(f"{k}:{v}" for k, v in sorted(sim_drops.items())) or "-"
        table = ",".join(f"{k}:{v}" for k, v in sorted(peer_table.items())) or "-"
        print(f"{seed:>6} {fleet.sent:>10} {sum(fleet.sent_by_type.values()):>9} "
              f"{len(fleet.sent_by_type):>3}/{len(COMMON_MESSAGES)} {fleet.undecodable:>11} {wall_s:>7.1f} "
              f"{sims:>28} {peer_drops:>10} {table:>18} {refused:>11}  {'; '.join(found) or 'none'}")
    print(f"anomalies: {total_anomalies}")
    return 1 if total_anomalies else 0


if __name__ == "__main__":
    sys.exit(main())
