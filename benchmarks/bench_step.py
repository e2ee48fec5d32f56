"""Control quality against the lockstep period: the same scenario flown at two ``[sim] step_s``.

    python benchmarks/bench_step.py [SCENARIO ...] [--steps 0.1,0.2] [--keep DIR]

For each scenario (default ``missions/paper-obstacles.toml``) and each step (the control period:
one HIL frame and one autopilot step per vessel per step; the vessel model integrates exactly
whatever the step), runs ``python -m autopilot run`` on a copy of the scenario with that
``[sim] step_s`` and compares, with times counted from the leader's mission start (its
"Planning" STATUSTEXT: the start's simulation time depends on how fast the fleet steps while
the ground station uploads and arms, and the vessels hold meanwhile, so raw times differ by a
few seconds):

- the leader's cross-track error from its planned route (mean, 95th percentile, max), metres;
- each follower's slot error after the formation first converged (mean, max), metres;
- the formation's convergence time, the avoidance episodes and the mission's duration;
- the least clearance to obstacles and between vessels, the collisions;
- how far apart the trajectories of the two runs are (each vessel, same time from the start);
- wall time and real-time factor of each run.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench_fleet import REPO, free_port_base

from autopilot.navigation.planner import plan_mission_route
from autopilot.scenario import load_scenario

DEFAULT_SCENARIO = REPO / "missions" / "paper-obstacles.toml"


def with_step(scenario: Path, step_s: float) -> Path:
    """A copy of the scenario with ``[sim] step_s``, next to it (relative charts resolve)."""
    text = scenario.read_text(encoding="utf-8")
    if re.search(r"(?m)^\[sim\]", text):
        if re.search(r"(?m)^step_s\s*=", text):
            text = re.sub(r"(?m)^step_s\s*=.*$", f"step_s = {step_s}", text)
        else:
            text = re.sub(r"(?m)^\[sim\]\s*$", f"[sim]\nstep_s = {step_s}", text)
    else:
        text += f"\n[sim]\nstep_s = {step_s}\n"
    path = scenario.parent / f".bench-step-{step_s:g}-{scenario.name}"
    path.write_text(text, encoding="utf-8")
    return path


def fly(scenario: Path, out: Path) -> int:
    argv = [sys.executable, "-m", "autopilot", "run", str(scenario), "--no-plots", "--out", str(out),
            "--port-base", str(free_port_base())]
    with open(out.parent / f"{out.name}.stdout", "w", encoding="utf-8") as stdout:
        return subprocess.run(argv, stdout=stdout, stderr=subprocess.STDOUT, cwd=REPO, timeout=3600).returncode


def mission_start_s(out: Path, leader: int) -> float:
    for line in (out / "gcs-events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e["sysid"] == leader and e["text"].startswith("Planning") and e["t_s"] is not None:
            return float(e["t_s"])
    raise SystemExit(f"{out}: no leader 'Planning' event")


def trajectories(out: Path) -> dict[int, dict[str, np.ndarray]]:
    rows: dict[int, list] = {}
    with (out / "trajectory.csv").open() as f:
        for r in csv.DictReader(f):
            rows.setdefault(int(r["sysid"]), []).append(
                (float(r["t_s"]), float(r["x_m"]), float(r["y_m"]),
                 float(r["slot_error_m"]) if r["slot_error_m"] else math.nan))
    return {s: dict(zip(("t", "x", "y", "err"), np.array(v).T)) for s, v in rows.items()}


def cross_track_m(route_xy_m: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance from each point to the polyline."""
    p = np.column_stack((x, y))
    best = np.full(len(p), np.inf)
    for a, b in zip(route_xy_m[:-1], route_xy_m[1:]):
        ab = b - a
        u = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(p - (a + u[:, None] * ab)).T))
    return best


def analyse(scenario_path: Path, out: Path) -> dict:
    sc = load_scenario(scenario_path)
    leader = sc.leader.sysid
    t0 = mission_start_s(out, leader)
    metrics = json.loads((out / "metrics.json").read_text())
    traj = trajectories(out)
    route = plan_mission_route(sc.chart, start_xy_m=sc.leader.xy_m, waypoints_xy_m=list(sc.mission.waypoints_xy_m),
                               method=sc.mission.planner, safety_distance_m=sc.mission.safety_distance_m)
    lead = traj[leader]
    moving = lead["t"] >= t0 + 30.0  # the first half minute is the turn onto the route
    xte = cross_track_m(np.asarray(route.waypoints_xy_m, float), lead["x"][moving], lead["y"][moving])
    conv = metrics.get("formation_converged_s")
    slot = {}
    for s, tr in traj.items():
        if s == leader:
            continue
        after = tr["t"] >= conv if conv is not None else np.zeros(len(tr["t"]), bool)
        e = tr["err"][after]
        slot[s] = (float(np.nanmean(e)) if e.size else math.nan, float(np.nanmax(e)) if e.size else math.nan)
    return {
        "t0": t0, "metrics": metrics, "traj": traj,
        "xte": (float(xte.mean()), float(np.percentile(xte, 95)), float(xte.max())),
        "slot": slot,
        "converged_after_start_s": None if conv is None else conv - t0,
        "duration_s": metrics["sim_time_s"] - t0,
        "episodes": [(a["sysid"], round(a["start_s"] - t0, 1), round(a["end_s"] - t0, 1))
                     for a in metrics.get("avoidance", [])],
    }


def apart_m(a: dict, b: dict) -> dict[int, tuple[float, float]]:
    """Per vessel, mean and max distance between the two runs at the same time from the start."""
    out = {}
    for s in a["traj"]:
        ta, tb = a["traj"][s], b["traj"][s]
        rel = ta["t"] - a["t0"]
        keep = (rel >= 0) & (rel <= min(a["duration_s"], b["duration_s"]))
        xb = np.interp(rel[keep] + b["t0"], tb["t"], tb["x"])
        yb = np.interp(rel[keep] + b["t0"], tb["t"], tb["y"])
        d = np.hypot(ta["x"][keep] - xb, ta["y"][keep] - yb)
        out[s] = (float(d.mean()), float(d.max()))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path, default=[DEFAULT_SCENARIO])
    parser.add_argument("--steps", default="0.1,0.2", help="the two step_s to compare (default 0.1,0.2)")
    parser.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the runs' outputs in DIR")
    args = parser.parse_args()
    steps = [float(x) for x in args.steps.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench-step-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for scenario in (p.resolve() for p in args.scenarios):
            results = []
            for k, step_s in enumerate(steps):
                path = with_step(scenario, step_s)
                try:
                    out = work / f"{scenario.stem}-{k + 1}-step{step_s:g}"
                    status = fly(path, out)
                    results.append((step_s, status, analyse(path, out)))
                finally:
                    path.unlink(missing_ok=True)
            print(f"{scenario.name}: times from the leader's mission start")
            for step_s, status, r in results:
                m = r["metrics"]
                print(f"  step {step_s:g} s: exit {status}, {m['sim_time_s']:.0f} s simulated in {m['wall_time_s']:.1f} s "
                      f"wall ({m['realtime_factor']:.1f}x); mission {r['duration_s']:.1f} s, converged "
                      + ("never" if r["converged_after_start_s"] is None else f"{r['converged_after_start_s']:.0f} s")
                      + f", collisions {len(m['collisions'])}, min clearance {m['min_obstacle_clearance_m']:.1f} m, "
                      f"min separation {m['min_vessel_separation_m']:.1f} m")
                print(f"    leader cross-track mean/p95/max {r['xte'][0]:.2f}/{r['xte'][1]:.2f}/{r['xte'][2]:.2f} m; "
                      "slot error after convergence mean/max: "
                      + ", ".join(f"{s}: {v[0]:.1f}/{v[1]:.1f}" for s, v in sorted(r["slot"].items())) + " m")
                print("    avoidance (sysid, start, end s): " + ", ".join(f"{e}" for e in r["episodes"]))
            if len(results) == 2:
                apart = apart_m(results[0][2], results[1][2])
                print("  trajectories apart, mean/max m: " + ", ".join(
                    f"{s}: {v[0]:.1f}/{v[1]:.1f}" for s, v in sorted(apart.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
