"""The in-process fleet against the real processes: one scenario both ways, side by side.

    python benchmarks/bench_inprocess.py [SCENARIO] [--runs 1] [--keep DIR]

Each round flies SCENARIO (default ``missions/paper-obstacles.toml``) twice on this machine, one
after the other so both see the same load: once with :func:`sim.inprocess.fly` (every vessel's
core, the world and the ground station's part in this process, one core of the CPU) and once
with ``python -m autopilot run SCENARIO --speedup max --no-plots`` (the simulator and one
process per vessel over loopback UDP, on a free port base). For each it prints the wall time,
the simulated time, the speed (simulated seconds per wall second; for the processes the
launcher's whole run, start-up and report included, as ``metrics.json`` has it, and the
stepping alone from ``sim-summary.json``), and the outcome both ways (completion, convergence and
avoidance episodes, times from the leader's mission start), then the ratio of the speeds.

The load average before each round is printed: on a shared machine compare rounds at a low load.
Nothing here asserts a time (the tests do not time anything).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from autopilot.ground.report import GCS_EVENTS_FILE, read_jsonl
from autopilot.ports import free_fleet_ports
from autopilot.scenario import load_scenario
from sim.inprocess import fly, mission_start_s

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = REPO / "missions" / "paper-obstacles.toml"


def outcome(metrics: dict, t0: float) -> str:
    conv = metrics["formation_converged_s"]
    eps = ", ".join(f"{a['sysid']} {a['start_s'] - t0:.1f}-{a['end_s'] - t0:.1f}" for a in metrics["avoidance"])
    return (f"completed={metrics['completed']}, converged "
            f"{'never' if conv is None else f'{conv - t0:.1f} s'}, episodes [{eps}] (s from the start at {t0:.1f} s)")


def in_process(scenario_path: Path, out: Path) -> tuple[float, float, str]:
    scenario = load_scenario(scenario_path)
    wall0 = time.perf_counter()
    run = fly(scenario, out_dir=out)
    wall_s = time.perf_counter() - wall0
    assert run.metrics is not None
    return wall_s, run.end_s, outcome(run.metrics, run.start_s or 0.0)


def processes(scenario_path: Path, out: Path) -> tuple[float, float, float, str]:
    scenario = load_scenario(scenario_path)
    argv = [sys.executable, "-m", "autopilot", "run", str(scenario_path), "--speedup", "max", "--no-plots",
            "--out", str(out), "--port-base", str(free_fleet_ports().port_base)]
    wall0 = time.perf_counter()
    with open(out.parent / f"{out.name}.stdout", "w", encoding="utf-8") as stdout:
        status = subprocess.run(argv, stdout=stdout, stderr=subprocess.STDOUT, cwd=REPO, timeout=3600).returncode
    wall_s = time.perf_counter() - wall0
    if status != 0:
        raise SystemExit(f"fleetpilot run exited with {status}; see {out.parent / (out.name + '.stdout')}")
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    summary = json.loads((out / "sim-summary.json").read_text(encoding="utf-8"))
    t0 = mission_start_s(read_jsonl(out / GCS_EVENTS_FILE), leader=scenario.leader.sysid)
    return wall_s, metrics["sim_time_s"], summary["realtime_factor"], outcome(metrics, t0 or 0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--runs", type=int, default=1, help="rounds (each: in-process, then processes)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the outputs in this folder")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench-inprocess-"))
    root.mkdir(parents=True, exist_ok=True)
    ratios = []
    for k in range(1, args.runs + 1):
        print(f"round {k}: load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
        wall_a, sim_a, out_a = in_process(args.scenario, root / f"inprocess-{k}")
        print(f"  in-process : {wall_a:7.1f} s wall, {sim_a:7.1f} s simulated, {sim_a / wall_a:6.1f} sim s/wall s; "
              f"{out_a}")
        wall_b, sim_b, stepping_b, out_b = processes(args.scenario, root / f"processes-{k}")
        print(f"  processes  : {wall_b:7.1f} s wall, {sim_b:7.1f} s simulated, {sim_b / wall_b:6.1f} sim s/wall s "
              f"({stepping_b:.1f} stepping alone); {out_b}")
        ratios.append((sim_a / wall_a) / (sim_b / wall_b))
        print(f"  speed ratio in-process / processes: {ratios[-1]:.2f}")
    if len(ratios) > 1:
        print(f"speed ratio over {len(ratios)} rounds: {min(ratios):.2f}-{max(ratios):.2f}")
    print(f"outputs in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
