"""The paper's experiments reproduced: runs the four paper scenarios with ``fleetpilot run`` and
regenerates the README's "The paper's experiments" section (tables and pictures) from their
``metrics.json``.

    python benchmarks/reproduce_experiments.py [--runs 3] [--jobs 1] [--work DIR] [--reuse]
        [--scenarios paper-formation ...] [--docs docs/experiments] [--readme README.md]

For each scenario (default: ``paper-formation``, ``paper-obstacles``, ``paper-multi-obstacle``,
``paper-fms-route``) it runs ``python -m autopilot run missions/<name>.toml --out
WORK/<name>-<k>`` ``--runs`` times (``--speedup max``, the default: lockstep; each run on a free
random port base; pictures only for run 1), at most ``--jobs`` runs at a time. With ``--reuse``
a run folder that already holds a ``metrics.json`` is read instead of run again.

Then it copies run 1's ``trajectory.png`` and ``formation-error.png`` to
``DOCS/<name>-trajectory.png`` / ``DOCS/<name>-formation-error.png``, writes ``DOCS/results.md``
(for each experiment a table: the paper's figure beside run 1's, and the spread over the runs)
and replaces the part of ``--readme`` between the markers ``<!-- experiments:begin -->`` and
``<!-- experiments:end -->`` with the same text (pictures linked relative to the README). The
paper's values below are quoted from its text (sec. V); everything else comes from the runs.

The paper's Follower-k is our sysid k + 1 (the leader is sysid 1). Exit status: 0 when every
run exited 0 (mission completed, no collision), 1 otherwise (the tables are still written).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autopilot.ports import free_fleet_ports
from autopilot.ground.report import FORMATION_ERROR_PICTURE, METRICS_FILE, TRAJECTORY_PICTURE

REPO = Path(__file__).resolve().parent.parent
MISSIONS = REPO / "missions"
DEFAULT_DOCS = REPO / "docs" / "experiments"
DEFAULT_README = REPO / "README.md"
BEGIN_MARKER = "<!-- experiments:begin -->"
END_MARKER = "<!-- experiments:end -->"
RUN_TIMEOUT_S = 1800.0


@dataclass(frozen=True, kw_only=True)
class PaperExperiment:
    """What the paper reports for one of our scenarios (its text, sec. V; figures by number)."""

    scenario: str
    title: str
    figures: str
    formation_s: str
    avoidance: str
    virtual_obstacles: str
    note: str


PAPER = (
    PaperExperiment(
        scenario="paper-formation", title="Formation in open water (sec. V.A.3, Table 1)",
        figures="figures 17 (trajectories) and 18 (position error)",
        formation_s="about 12 min", avoidance="none (open water)", virtual_obstacles="none",
        note="Table 1's starts, V of 60 deg and 0.2 km, leader straight to (5, 5) km.",
    ),
    PaperExperiment(
        scenario="paper-obstacles", title="Local collision avoidance (sec. V.B.1)",
        figures="figures 21 (trajectories) and 22 (position error)",
        formation_s="about 14 min",
        avoidance="follower-3 (sysid 4) 2.7-3.2 min; follower-2 (sysid 3) 4.6-5.2 min; "
                  "follower-4 (sysid 5) at a local minimum about 12 min",
        virtual_obstacles="follower-4 (sysid 5) at about 12 min",
        note="The paper's Table 2 (this experiment's starts) is lost: ours are Table 1's, so which "
             "followers meet which obstacle, and when, differ from the paper's.",
    ),
    PaperExperiment(
        scenario="paper-multi-obstacle", title="Multi-obstacle field (sec. V.B.2, Table 3)",
        figures="figures 27 (trajectories) and 28 (position error)",
        formation_s="regained at about 17 min", avoidance="from about 7.5 min", virtual_obstacles="not given",
        note="Table 3's starts, V of 60 deg and 0.5 km; the paper only draws its obstacles (figure 26), "
             "so our field of nine is a design of the same kind.",
    ),
    PaperExperiment(
        scenario="paper-fms-route", title="The formation on the FMS route across islands (figure 19)",
        figures="figure 19 (route of a ship formation)",
        formation_s="kept along the route (no time given)", avoidance="none", virtual_obstacles="none",
        note="Our island chart is drawn in figure 11's spirit (charts/make_paper_islands.py); the "
             "followers start in their slots.",
    ),
)


# ------------------------------------------------------------------------------------------------
# Runs
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class RunResult:
    scenario: str
    index: int
    out_dir: Path
    exit_code: int
    metrics: dict[str, Any] | None


def run_scenario(*, scenario: str, index: int, work_dir: Path, plots: bool, reuse: bool) -> RunResult:
    """One ``fleetpilot run`` of ``missions/<scenario>.toml`` into ``work_dir/<scenario>-<index>``."""
    out_dir = work_dir / f"{scenario}-{index}"
    metrics_path = out_dir / METRICS_FILE
    if reuse and metrics_path.exists():
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        ok = metrics.get("completed") and not metrics.get("collisions")
        return RunResult(scenario=scenario, index=index, out_dir=out_dir, exit_code=0 if ok else 1, metrics=metrics)
    ports = free_fleet_ports()
    argv = [sys.executable, "-m", "autopilot", "run", str(MISSIONS / f"{scenario}.toml"), "--out", str(out_dir),
            "--port-base", str(ports.port_base)] + ([] if plots else ["--no-plots"])
    started = time.monotonic()
    with open(work_dir / f"{scenario}-{index}.log", "w", encoding="utf-8") as log:
        proc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, timeout=RUN_TIMEOUT_S, check=False)
    metrics = json.loads(metrics_path.read_text(encoding="utf-8")) if metrics_path.exists() else None
    print(f"{scenario} run {index}: exit {proc.returncode} in {time.monotonic() - started:.0f} s wall", flush=True)
    return RunResult(scenario=scenario, index=index, out_dir=out_dir, exit_code=proc.returncode, metrics=metrics)


# ------------------------------------------------------------------------------------------------
# Tables
# ------------------------------------------------------------------------------------------------
def _minutes(t_s: float | None) -> str:
    return "never" if t_s is None else f"{t_s / 60.0:.1f} min"


def _episodes(metrics: dict[str, Any]) -> str:
    eps = sorted(metrics["avoidance"], key=lambda e: e["start_s"])
    if not eps:
        return "none"
    return "; ".join(f"sysid {e['sysid']} {e['start_s'] / 60.0:.1f}-{e['end_s'] / 60.0:.1f} min" for e in eps)


def _virtual(metrics: dict[str, Any]) -> str:
    vs = metrics["virtual_obstacles"]
    if not vs:
        return "none"
    return "; ".join(f"sysid {v['sysid']} at {v['t_s'] / 60.0:.1f} min, ({v['xy_m'][0]:.0f}, {v['xy_m'][1]:.0f}) m"
                     for v in vs)


def _metres(value: float | None) -> str:
    return "unbounded" if value is None else f"{value:.0f} m"


def _spread(values: list[float | None], *, scale: float, unit: str, digits: int, none: str = "never") -> str:
    """The range of ``values`` (None: ``none``, e.g. never converged, or an unbounded distance)."""
    known = [v for v in values if v is not None]
    missing = len(values) - len(known)
    if not known:
        return none if values else "-"
    low, high = min(known) / scale, max(known) / scale
    text = f"{low:.{digits}f} {unit}" if round(low, digits) == round(high, digits) else \
        f"{low:.{digits}f}-{high:.{digits}f} {unit}"
    return text + (f" ({missing} {none})" if missing else "")


def _sequences(results: list[RunResult]) -> str:
    """How often each order of first entries (sysids by episode start) occurred over the runs."""
    counts: dict[str, int] = {}
    for r in results:
        eps = sorted(r.metrics["avoidance"], key=lambda e: e["start_s"])
        key = ", ".join(str(e["sysid"]) for e in eps) or "none"
        counts[key] = counts.get(key, 0) + 1
    return "; ".join(f"{key} ({n} of {len(results)})" for key, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def experiment_section(*, paper: PaperExperiment, results: list[RunResult], picture_dir: str) -> str:
    """The markdown of one experiment: a table (quantity, paper, ours run 1, spread) and the pictures."""
    done = [r for r in results if r.metrics is not None]
    lines = [f"### {paper.title}: `{paper.scenario}`", "", paper.note, ""]
    if not done:
        return "\n".join(lines + ["No run of this scenario produced metrics.", ""])
    first = done[0].metrics
    n = len(done)
    def col(key: str) -> list[Any]:
        return [r.metrics[key] for r in done]
    rows = [
        ("mission completed, collisions", "completed, none",
         f"{'completed' if first['completed'] else 'NOT completed'}, {len(first['collisions']) or 'none'}",
         f"{sum(bool(c) for c in col('completed'))} of {n} completed, "
         f"{sum(len(c) for c in col('collisions'))} collisions"),
        ("formation converged (every follower within tolerance until the end)", paper.formation_s,
         _minutes(first["formation_converged_s"]),
         _spread(col("formation_converged_s"), scale=60.0, unit="min", digits=1)),
        ("avoidance episodes (sysid, start-end)", paper.avoidance, _episodes(first),
         "order of entries: " + _sequences(done)),
        ("virtual obstacles", paper.virtual_obstacles, _virtual(first),
         _spread([v["t_s"] for r in done for v in r.metrics["virtual_obstacles"]], scale=60.0, unit="min",
                 digits=1) + f" ({sum(len(c) for c in col('virtual_obstacles'))} in {n} runs)"),
        ("least clearance from obstacles and land", "-", _metres(first["min_obstacle_clearance_m"]),
         _spread(col("min_obstacle_clearance_m"), scale=1.0, unit="m", digits=0, none="unbounded")),
        ("least separation between vessels", "-", _metres(first["min_vessel_separation_m"]),
         _spread(col("min_vessel_separation_m"), scale=1.0, unit="m", digits=0, none="unbounded")),
        ("leader's FMS route length", "-", f"{first['leader_path']['length_m'] / 1000.0:.2f} km",
         _spread([r.metrics["leader_path"]["length_m"] for r in done], scale=1000.0, unit="km", digits=2)),
        ("final slot errors (sysid: m)", "-",
         ", ".join(f"{k}: {v:.1f}" for k, v in sorted(first["formation_error_final_m"].items())),
         "largest " + _spread([max(r.metrics["formation_error_final_m"].values(), default=None) for r in done],
                              scale=1.0, unit="m", digits=1)),
        ("simulated time; wall time of the run", "-",
         f"{first['sim_time_s'] / 60.0:.1f} min; {first['wall_time_s']:.0f} s",
         "wall " + _spread(col("wall_time_s"), scale=1.0, unit="s", digits=0)),
    ]
    lines += [f"| quantity | paper ({paper.figures}) | ours (run 1) | {n} run(s) |", "|---|---|---|---|"]
    lines += [f"| {q} | {p} | {o} | {s} |" for q, p, o, s in rows]
    name = paper.scenario
    lines += ["", f"![{name}: trajectories]({picture_dir}/{name}-trajectory.png)",
              f"![{name}: position error of each follower]({picture_dir}/{name}-formation-error.png)", ""]
    return "\n".join(lines)


def results_markdown(*, results: dict[str, list[RunResult]], picture_dir: str) -> str:
    parts = [f"<!-- generated by benchmarks/reproduce_experiments.py from the runs' {METRICS_FILE}; "
             "do not edit by hand -->", ""]
    for paper in PAPER:
        if paper.scenario in results:
            parts.append(experiment_section(paper=paper, results=results[paper.scenario], picture_dir=picture_dir))
    return "\n".join(parts).rstrip() + "\n"


def replace_between_markers(text: str, body: str, *, begin_marker: str = BEGIN_MARKER,
                            end_marker: str = END_MARKER) -> str:
    """``text`` with what lies between ``begin_marker`` and ``end_marker`` replaced by ``body``."""
    begin, end = text.find(begin_marker), text.find(end_marker)
    if begin < 0 or end < begin:
        raise ValueError(f"the README has no {begin_marker} ... {end_marker} pair")
    return text[: begin + len(begin_marker)] + "\n" + body + text[end:]


# ------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each scenario (default 3)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (default 1)")
    parser.add_argument("--scenarios", nargs="+", default=[p.scenario for p in PAPER],
                        choices=[p.scenario for p in PAPER])
    parser.add_argument("--work", type=Path, default=REPO / "runs" / f"experiments-{time.strftime('%Y%m%d-%H%M%S')}",
                        help="where the runs' folders go (default runs/experiments-<timestamp>)")
    parser.add_argument("--reuse", action="store_true", help="read a run folder's metrics.json instead of running it")
    parser.add_argument("--docs", type=Path, default=DEFAULT_DOCS, help="pictures and results.md (default docs/experiments)")
    parser.add_argument("--readme", type=Path, default=DEFAULT_README,
                        help="the README whose experiments section is replaced (default README.md)")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.jobs < 1:
        parser.error("--runs and --jobs must be at least 1")
    args.work.mkdir(parents=True, exist_ok=True)
    jobs = [(s, k) for s in args.scenarios for k in range(1, args.runs + 1)]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        done = list(pool.map(lambda job: run_scenario(scenario=job[0], index=job[1], work_dir=args.work,
                                                      plots=job[1] == 1, reuse=args.reuse), jobs))
    results: dict[str, list[RunResult]] = {}
    for r in done:
        results.setdefault(r.scenario, []).append(r)
    args.docs.mkdir(parents=True, exist_ok=True)
    for scenario, runs in results.items():
        for picture in (TRAJECTORY_PICTURE, FORMATION_ERROR_PICTURE):
            source = runs[0].out_dir / picture
            if source.exists():
                shutil.copyfile(source, args.docs / f"{scenario}-{picture}")
    (args.docs / "results.md").write_text(results_markdown(results=results, picture_dir="."), encoding="utf-8")
    relative = Path(os.path.relpath(args.docs.resolve(), args.readme.resolve().parent)).as_posix()
    readme = args.readme.read_text(encoding="utf-8")
    args.readme.write_text(replace_between_markers(readme, results_markdown(results=results, picture_dir=relative)),
                           encoding="utf-8")
    print(f"wrote {args.docs / 'results.md'}, the pictures in {args.docs} and {args.readme}'s experiments section")
    failed = [f"{r.scenario}-{r.index}" for r in done if r.exit_code != 0]
    if failed:
        print("runs that did not exit 0: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
