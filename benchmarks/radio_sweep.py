"""Where the formation breaks on a radio: paper-obstacles and paper-formation flown over a grid of
radio settings in the in-process fleet, side by side with the ideal link.

    python benchmarks/radio_sweep.py [--scenarios paper-obstacles,paper-formation]
        [--loss 0,10,20,30,50,70] [--latency 0,0.25,0.5,1,2] [--bursts off,on] [--seeds 3]
        [--jitter-ratio 0.4] [--range-m 5000] [--jobs 2] [--out runs/radio-sweep] [--udp-spot N]

Each cell is one scenario with a ``[radio]`` table built in memory (:class:`RadioSpec`): loss
(percent), latency (s), jitter = ``--jitter-ratio`` * latency (0.4 by default: the issue's stated
conditions have 0.2 s of jitter on 0.5 s of latency), bursts off or on (on: mean
:data:`BURST_MEAN_S` s every :data:`BURST_INTERVAL_S` s), range ``--range-m``, unlimited
bandwidth, flown with ``--seeds`` radio seeds (0, 1, ...); plus, per scenario, the ideal link
(no table: deterministic, flown once) and the issue's stated conditions (loss 30 %, latency
0.5 s, jitter 0.2 s, bursts 2 s every 30 s, range 5 km; the grid's cell of these settings is
that one) with every seed. Runs go to ``--jobs``
worker processes (:func:`sim.inprocess.fly`, outputs in ``OUT/runs/<cell>/``).

Printed per cell (over its seeds): completion rate, collisions (total), least separation (the
least over the seeds, m; the vessels' ``PEER_SAFE_DIST`` is printed with the table), convergence
time (mean over the runs that converged, s from the mission start; ``n/N`` converged) and its
ratio to the ideal link's, the followers' RMS slot error (``formation_rms_error_m`` of
metrics.json: from the convergence on, outside their own avoidance episodes), the
avoidance episodes (mean) and the worst peer age a follower saw (mean over seeds of the worst
follower, s). ``OUT/radio-sweep.png`` plots completion, collisions, least separation,
convergence time and RMS error against loss (one line per latency; a row per scenario and burst
setting; the ideal link dashed); ``OUT/radio-sweep.json`` has every run's figures.

``--udp-spot N`` flies the first N cells (the stated conditions first) once more with ``python
-m autopilot run --speedup max`` over UDP (a copy of the scenario file with the ``[radio]`` table,
in ``OUT/udp/``) and prints both side by side: a spot check that the in-process fleet and the
processes agree (it needs the simulator's radio over UDP).

The machine is shared: a quick check is one scenario, one loss, one latency, one seed, e.g.
``--scenarios paper-formation --loss 30 --latency 0.5 --bursts on --seeds 1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.ground.report import read_jsonl
from autopilot.ports import free_fleet_ports
from autopilot.scenario import RadioSpec, Scenario, load_scenario
from autopilot.vessel.params import params_for_vessel

REPO = Path(__file__).resolve().parent.parent
MISSIONS = REPO / "missions"
#: The issue's grid and its stated conditions.
LOSSES_PCT = (0, 10, 20, 30, 50, 70)
LATENCIES_S = (0.0, 0.25, 0.5, 1.0, 2.0)
BURST_MEAN_S, BURST_INTERVAL_S = 2.0, 30.0
RANGE_M = 5000.0
JITTER_RATIO = 0.4
STATED = dict(loss_pct=30, latency_s=0.5, jitter_s=0.2, bursts=True)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cell:
    """One radio setting of one scenario; ``radio`` None: the ideal link."""

    scenario: str
    label: str
    loss_pct: float | None = None
    latency_s: float | None = None
    jitter_s: float | None = None
    bursts: bool | None = None
    range_m: float = RANGE_M

    def spec(self, seed: int) -> RadioSpec | None:
        if self.loss_pct is None:
            return None
        return RadioSpec(loss=self.loss_pct / 100.0, latency_s=self.latency_s, jitter_s=self.jitter_s,
                         burst_mean_s=BURST_MEAN_S if self.bursts else 0.0, burst_interval_s=BURST_INTERVAL_S,
                         range_m=self.range_m, seed=seed)

    def name(self, seed: int) -> str:
        return f"{self.scenario}-{self.label}-seed{seed}".replace(" ", "")


def grid(scenarios: list[str], *, losses: list[float], latencies: list[float], bursts: list[bool],
         jitter_ratio: float, range_m: float, stated: bool = True) -> list[Cell]:
    """Per scenario: the ideal link, the stated conditions (``stated``), then the grid (a grid
    cell with the stated conditions' settings is that one, flown once)."""
    cells = []
    for sc in scenarios:
        cells.append(Cell(scenario=sc, label="ideal"))
        stated_cell = Cell(scenario=sc, label="stated", range_m=RANGE_M, **STATED)
        if stated:
            cells.append(stated_cell)
        for b in bursts:
            for lat in latencies:
                for loss in losses:
                    cell = Cell(scenario=sc, label=f"loss{loss:g}-lat{lat:g}-{'bursts' if b else 'nobursts'}",
                                loss_pct=loss, latency_s=lat, jitter_s=round(jitter_ratio * lat, 6), bursts=b,
                                range_m=range_m)
                    if not (stated and dataclasses.replace(cell, label="stated") == stated_cell):
                        cells.append(cell)
    return cells


# ------------------------------------------------------------------------------------------------
# One run
# ------------------------------------------------------------------------------------------------
def figures(scenario: Scenario, metrics: dict[str, Any], out_dir: Path, start_s: float) -> dict[str, Any]:
    """One run's figures for the table, from its metrics.json and files."""
    conv = metrics["formation_converged_s"]
    radio = metrics.get("radio") or {}
    ages = [a for a in (radio.get("worst_peer_age_s") or {}).values()]
    return {
        "completed": bool(metrics["completed"]),
        "collisions": len(metrics["collisions"]),
        "min_separation_m": metrics["min_vessel_separation_m"],
        "converged_s": None if conv is None else conv - start_s,
        "rms_error_m": metrics["formation_rms_error_m"],
        "episodes": len(metrics["avoidance"]),
        "fleet_mate_episodes": metrics.get("avoidance_fleet_mate"),
        "worst_peer_age_s": None if not ages else (math.inf if any(a is None for a in ages) else max(ages)),
    }


def fly_one(job: tuple[Cell, int, str]) -> dict[str, Any]:
    """Fly one cell with one seed in this (worker) process; its figures."""
    from sim.inprocess import fly

    cell, seed, runs_dir = job
    scenario = dataclasses.replace(load_scenario(MISSIONS / f"{cell.scenario}.toml"), radio=cell.spec(seed))
    out = Path(runs_dir) / cell.name(seed)
    wall0 = time.perf_counter()
    run = fly(scenario, out_dir=out)
    return {"cell": dataclasses.asdict(cell), "seed": seed, "wall_s": time.perf_counter() - wall0,
            **figures(scenario, run.metrics, out, run.start_s or 0.0)}


def fly_udp(cell: Cell, seed: int, out: Path) -> dict[str, Any]:
    """The same cell once over UDP: ``python -m autopilot run`` on a copy of the scenario file
    with the [radio] table (the chart's path made absolute)."""
    src = MISSIONS / f"{cell.scenario}.toml"
    text = re.sub(r'^(chart\s*=\s*)"([^"]+)"', lambda m: f'{m.group(1)}"{(src.parent / m.group(2)).resolve()}"',
                  src.read_text(), flags=re.M)
    spec = cell.spec(seed)
    if spec is not None:
        keys = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
        text += "\n[radio]\n" + "".join(f"{k} = {v!r}\n" for k, v in keys.items()
                                         if v is not None and not (isinstance(v, float) and math.isinf(v)))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{cell.scenario}.toml"
    path.write_text(text, encoding="utf-8")
    run_dir = out / "run"
    argv = [sys.executable, "-m", "autopilot", "run", str(path), "--speedup", "max", "--no-plots", "--out",
            str(run_dir), "--port-base", str(free_fleet_ports().port_base)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=3600)
    if not (run_dir / "metrics.json").exists():
        return {"error": f"exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-300:]}"}
    metrics = json.loads((run_dir / "metrics.json").read_text())
    events = read_jsonl(run_dir / "gcs-events.jsonl")
    from sim.inprocess import mission_start_s

    start = mission_start_s(events, leader=load_scenario(path).leader.sysid) or 0.0
    return figures(load_scenario(path), metrics, run_dir, start)


# ------------------------------------------------------------------------------------------------
# The table and the figure
# ------------------------------------------------------------------------------------------------
def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    conv = [r["converged_s"] for r in runs if r["converged_s"] is not None]
    rms = [r["rms_error_m"] for r in runs if r["rms_error_m"] is not None]
    seps = [r["min_separation_m"] for r in runs if r["min_separation_m"] is not None]
    ages = [r["worst_peer_age_s"] for r in runs if r["worst_peer_age_s"] is not None]
    return {
        "n": len(runs), "completion": sum(r["completed"] for r in runs) / len(runs),
        "collisions": sum(r["collisions"] for r in runs), "min_separation_m": min(seps, default=None),
        "converged_n": len(conv), "converged_s": float(np.mean(conv)) if conv else None,
        "rms_error_m": float(np.mean(rms)) if rms else None, "episodes": float(np.mean([r["episodes"] for r in runs])),
        "worst_peer_age_s": float(np.mean(ages)) if ages else None,
        "fleet_mate_episodes": sum(r.get("fleet_mate_episodes") or 0 for r in runs),
    }


def table(cells: list[Cell], by_cell: dict[Cell, dict[str, Any]]) -> str:
    def f(v, fmt):
        return "-" if v is None else (("inf" if math.isinf(v) else format(v, fmt)) if isinstance(v, float) else str(v))

    head = (f"{'scenario':16} {'radio':28} {'runs':>4} {'done':>5} {'coll':>4} {'min sep m':>9} {'conv s':>7} "
            f"{'conv/ideal':>10} {'rms m':>6} {'episodes':>8} {'age s':>6}")
    lines = [head, "-" * len(head)]
    for c in cells:
        a = by_cell.get(c)
        if a is None:
            continue
        ideal = by_cell.get(Cell(scenario=c.scenario, label="ideal"), {}).get("converged_s")
        ratio = a["converged_s"] / ideal if a["converged_s"] is not None and ideal else None
        radio = ("ideal link" if c.loss_pct is None else
                 f"{c.loss_pct:g}% {c.latency_s:g}+{c.jitter_s:g}s {'bursts' if c.bursts else 'no bursts'}")
        if c.label == "stated":
            radio = "stated: " + radio
        conv = f(a["converged_s"], ".1f") + ("" if a["converged_n"] == a["n"] else f" ({a['converged_n']}/{a['n']})")
        lines.append(f"{c.scenario:16} {radio:28} {a['n']:>4} {a['completion']:>5.2f} {a['collisions']:>4} "
                     f"{f(a['min_separation_m'], '.1f'):>9} {conv:>7} {f(ratio, '.3f'):>10} "
                     f"{f(a['rms_error_m'], '.2f'):>6} {a['episodes']:>8.1f} {f(a['worst_peer_age_s'], '.1f'):>6}")
    return "\n".join(lines)


def markdown(cells: list[Cell], by_cell: dict[Cell, dict[str, Any]], *, peer_safe_dist_m: float) -> str:
    """The sweep as Markdown for the README: per scenario and burst setting, a matrix of loss
    (rows) against latency (columns); each cell ``conv/ideal · RMS m``, with the collisions
    (``coll N``), the runs that completed or converged when not all did, and the least separation
    when below PEER_SAFE_DIST; then the ideal link's and the stated conditions' line."""
    def cell_text(a: dict[str, Any] | None, ideal_s: float | None) -> str:
        if a is None:
            return ""
        parts = []
        if a["converged_s"] is not None and ideal_s:
            parts.append(f"{a['converged_s'] / ideal_s:.2f}")
        parts.append("never" if a["converged_n"] == 0 else "" if a["rms_error_m"] is None else f"{a['rms_error_m']:.1f} m")
        if 0 < a["converged_n"] < a["n"]:
            parts.append(f"conv {a['converged_n']}/{a['n']}")
        if a["completion"] < 1.0:
            parts.append(f"done {round(a['completion'] * a['n'])}/{a['n']}")
        if a["collisions"]:
            parts.append(f"**coll {a['collisions']}**")
        if a["fleet_mate_episodes"]:
            parts.append(f"fleet-mate episodes {a['fleet_mate_episodes']}")
        if a["min_separation_m"] is not None and a["min_separation_m"] < peer_safe_dist_m:
            parts.append(f"sep {a['min_separation_m']:.0f} m")
        return " · ".join(p for p in parts if p)

    out = []
    for sc in dict.fromkeys(c.scenario for c in cells):
        ideal = by_cell.get(Cell(scenario=sc, label="ideal"))
        ideal_s = ideal["converged_s"] if ideal else None
        if ideal is not None:
            out.append(f"**{sc}**, ideal link: converged at {ideal_s or 0:.0f} s, RMS "
                       f"{ideal['rms_error_m'] or 0:.1f} m, {ideal['episodes']:.0f} avoidance episodes, least "
                       f"separation {ideal['min_separation_m'] or 0:.0f} m.")
        stated = next((c for c in cells if c.scenario == sc and c.label == "stated"), None)
        if stated is not None and stated in by_cell:
            a = by_cell[stated]
            out.append(f"Stated conditions (loss 30 %, 0.5 + 0.2 s, bursts): {cell_text(a, ideal_s)}; episodes "
                       f"{a['episodes']:.1f}, least separation {a['min_separation_m'] or 0:.0f} m.")
        for bursts in (False, True):
            mine = [c for c in cells if c.scenario == sc and c.bursts == bursts and c.loss_pct is not None]
            lats = sorted({c.latency_s for c in mine})
            losses = sorted({c.loss_pct for c in mine})
            if not mine:
                continue
            find = {(c.loss_pct, c.latency_s): c for c in mine}
            out.append("")
            out.append(f"{sc}, bursts {'on (2 s every 30 s)' if bursts else 'off'}: convergence time / the ideal "
                       "link's · RMS slot error")
            out.append("")
            out.append("| loss \\ latency | " + " | ".join(f"{v:g} s" for v in lats) + " |")
            out.append("|---|" + "---|" * len(lats))
            for loss in losses:
                row = [cell_text(by_cell.get(find.get((loss, lat))), ideal_s) for lat in lats]
                out.append(f"| {loss:g} % | " + " | ".join(row) + " |")
        out.append("")
    return "\n".join(out)


def plot(path: Path, cells: list[Cell], by_cell: dict[Cell, dict[str, Any]], *, peer_safe_dist_m: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("completion", "completion rate"), ("collisions", "collisions"), ("min_separation_m", "least separation m"),
              ("converged_s", "convergence s"), ("rms_error_m", "RMS slot error m")]
    rows = sorted({(c.scenario, c.bursts) for c in cells if c.loss_pct is not None}, key=str)
    if not rows:
        return
    fig, axes = plt.subplots(len(rows), len(panels), figsize=(4 * len(panels), 3.2 * len(rows)), squeeze=False)
    try:
        for i, (sc, bursts) in enumerate(rows):
            ideal = by_cell.get(Cell(scenario=sc, label="ideal"))
            mine = [c for c in cells if c.scenario == sc and c.bursts == bursts and c.loss_pct is not None]
            for j, (key, title) in enumerate(panels):
                ax = axes[i][j]
                for lat in sorted({c.latency_s for c in mine}):
                    pts = sorted((c.loss_pct, by_cell[c][key]) for c in mine if c.latency_s == lat and c in by_cell)
                    xs = [p[0] for p in pts if p[1] is not None]
                    ax.plot(xs, [p[1] for p in pts if p[1] is not None], marker="o", label=f"latency {lat:g} s")
                if ideal is not None and ideal[key] is not None:
                    ax.axhline(ideal[key], color="k", linestyle="--", linewidth=1, label="ideal link")
                if key == "min_separation_m":
                    ax.axhline(peer_safe_dist_m, color="r", linestyle=":", linewidth=1, label="PEER_SAFE_DIST")
                ax.set_title(f"{sc}, bursts {'on' if bursts else 'off'}: {title}", fontsize=8)
                ax.set_xlabel("loss %")
                if i == 0 and j == 0:
                    ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)


# ------------------------------------------------------------------------------------------------
def _numbers(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def report_again(path: Path, *, out: Path) -> int:
    """The table, the figure and the Markdown of a finished sweep (its radio-sweep.json)."""
    results = json.loads(path.read_text())["runs"]
    cells = list(dict.fromkeys(Cell(**r["cell"]) for r in results))
    by_cell = {c: aggregate([r for r in results if Cell(**r["cell"]) == c]) for c in cells}
    safe_m = params_for_vessel(load_scenario(MISSIONS / f"{cells[0].scenario}.toml"))["PEER_SAFE_DIST"]
    print(table(cells, by_cell))
    out.mkdir(parents=True, exist_ok=True)
    plot(out / "radio-sweep.png", cells, by_cell, peer_safe_dist_m=safe_m)
    (out / "radio-sweep.md").write_text(markdown(cells, by_cell, peer_safe_dist_m=safe_m) + "\n")
    print(f"\n{out / 'radio-sweep.png'}, {out / 'radio-sweep.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="paper-obstacles,paper-formation")
    ap.add_argument("--loss", default=",".join(f"{v:g}" for v in LOSSES_PCT), help="percent, comma-separated")
    ap.add_argument("--latency", default=",".join(f"{v:g}" for v in LATENCIES_S), help="s, comma-separated")
    ap.add_argument("--bursts", default="off,on", help="off, on or both")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jitter-ratio", type=float, default=JITTER_RATIO, help="jitter_s = ratio * latency_s")
    ap.add_argument("--range-m", type=float, default=RANGE_M)
    ap.add_argument("--no-stated", action="store_true", help="leave out the stated-conditions point")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="default: a new folder under the system's temp")
    ap.add_argument("--udp-spot", type=int, default=0, metavar="N")
    ap.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                    help="no flights: the table, figure and Markdown again from a sweep's radio-sweep.json")
    args = ap.parse_args(argv)
    if args.from_json is not None:
        return report_again(args.from_json, out=args.out or args.from_json.parent)

    bursts = [{"off": False, "on": True}[b.strip()] for b in args.bursts.split(",") if b.strip()]
    cells = grid([s.strip() for s in args.scenarios.split(",") if s.strip()], losses=_numbers(args.loss),
                 latencies=_numbers(args.latency), bursts=bursts, jitter_ratio=args.jitter_ratio,
                 range_m=args.range_m, stated=not args.no_stated)
    out = args.out or Path(tempfile.mkdtemp(prefix="radio-sweep-"))
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jobs = [(c, seed, str(out / "runs")) for c in cells for seed in (range(1) if c.loss_pct is None else range(args.seeds))]
    print(f"{len(jobs)} runs in {args.jobs} processes; jitter = {args.jitter_ratio:g} * latency; bursts: mean "
          f"{BURST_MEAN_S:g} s every {BURST_INTERVAL_S:g} s; range {args.range_m:g} m; outputs in {out}", flush=True)
    wall0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for r in pool.map(fly_one, jobs):
            results.append(r)
            print(f"  {Cell(**r['cell']).name(r['seed'])}: completed={r['completed']} conv={r['converged_s']} "
                  f"episodes={r['episodes']} ({r['wall_s']:.0f} s)", flush=True)
    by_cell = {c: aggregate([r for r in results if Cell(**r["cell"]) == c]) for c in cells}
    safe_m = params_for_vessel(load_scenario(MISSIONS / f"{cells[0].scenario}.toml"))["PEER_SAFE_DIST"]
    print(f"\n{len(results)} runs in {time.perf_counter() - wall0:.0f} s; PEER_SAFE_DIST {safe_m:g} m; conv s from "
          "the mission start (mean of the runs that converged); age: the worst peer age a follower saw\n")
    print(table(cells, by_cell))
    (out / "radio-sweep.json").write_text(json.dumps({"runs": results}, indent=1, default=str) + "\n")
    plot(out / "radio-sweep.png", cells, by_cell, peer_safe_dist_m=safe_m)
    (out / "radio-sweep.md").write_text(markdown(cells, by_cell, peer_safe_dist_m=safe_m) + "\n")
    print(f"\n{out / 'radio-sweep.png'}, {out / 'radio-sweep.json'}, {out / 'radio-sweep.md'}")
    if args.udp_spot:
        spot = sorted((c for c in cells if c.loss_pct is not None), key=lambda c: c.label != "stated")[:args.udp_spot]
        print("\nUDP spot check (fleetpilot run --speedup max, seed 0) beside the in-process fleet:")
        for c in spot:
            udp = fly_udp(c, 0, out / "udp" / c.name(0))
            mine = next(r for r in results if Cell(**r["cell"]) == c and r["seed"] == 0)
            keys = ("completed", "collisions", "min_separation_m", "converged_s", "rms_error_m", "episodes")
            print(f"  {c.name(0)}\n    in-process {json.dumps({k: mine[k] for k in keys})}\n    udp        "
                  f"{json.dumps({k: udp.get(k) for k in keys}) if 'error' not in udp else udp['error']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
