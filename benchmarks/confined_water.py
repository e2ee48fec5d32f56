"""The formation in confined water with and without adaptation (issue 13): one scenario (default
``missions/confined-strait.toml``) flown twice with ``fleetpilot run``, as it is (the leader
adapts the formation to the water: ``FORM_ADAPT`` = 1, the parameter's default) and with
``[params] FORM_ADAPT = 0`` (the open-water V everywhere, as before issue 13), then the two
side by side.

    python benchmarks/confined_water.py [--scenario missions/confined-strait.toml] [--work DIR]
        [--reuse] [--docs docs/confined] [--readme README.md] [--no-readme]

The run without adaptation is a copy of the scenario file in ``WORK/without/`` with
``FORM_ADAPT = 0`` added to its ``[params]`` table (the table made if it has none), next to a
copy of its chart (the same relative path), so the copy is the scenario in every other key.
Both runs: ``python -m autopilot run FILE --speedup max --out WORK/<with|without>/run`` on a free
port base, one after the other (never two fleets at once on a shared machine). With
``--reuse`` a run folder that already holds a ``metrics.json`` is read instead of flown again.

Writes ``DOCS/strait-compare.png`` (each run's trajectories over the chart, one panel per run,
the leader's track coloured by the formation's scale when trajectory.csv carries it, the
column drawn thick) and ``DOCS/strait-compare.md`` (a table of both runs' metrics; the file
names keep the default scenario's, ``--name`` changes them), prints the table, and replaces the
part of ``--readme`` between ``<!-- confined:begin -->`` and ``<!-- confined:end -->`` with the
same table and the picture (unless ``--no-readme``). Every number comes from the runs'
metrics.json; a key the code in use does not write is shown as "-".

When the code in use has no ``FORM_ADAPT`` parameter (before issue 13's adaptation is merged)
the scenario as it is already flies without adaptation: it is flown once, as the "without"
run, the "with" column says so, and the exit status is 1. Exit status 0 when both runs
completed with no collision, 1 otherwise (the table and picture are still written).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.ground.report import METRICS_FILE, TRAJECTORY_FILE, read_trajectory
from autopilot.ports import free_fleet_ports
from autopilot.scenario import Scenario, load_scenario
from autopilot.vessel.params import PARAM_SPECS
from reproduce_experiments import DEFAULT_README, RUN_TIMEOUT_S, replace_between_markers

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = REPO / "missions" / "confined-strait.toml"
DEFAULT_DOCS = REPO / "docs" / "confined"
BEGIN_MARKER = "<!-- confined:begin -->"
END_MARKER = "<!-- confined:end -->"
ADAPT_PARAM = "FORM_ADAPT"


@dataclass(frozen=True, kw_only=True)
class Run:
    """One ``fleetpilot run`` of the comparison (``metrics`` None: not flown, or no metrics.json)."""

    label: str
    scenario: Scenario | None
    out_dir: Path | None
    exit_code: int | None
    metrics: dict[str, Any] | None
    note: str = ""


# ------------------------------------------------------------------------------------------------
# The scenario without adaptation, and the runs
# ------------------------------------------------------------------------------------------------
def with_param(text: str, name: str, value: int) -> str:
    """A scenario file's text with ``name = value`` in its ``[params]`` table: an existing
    ``name`` line replaced, else the line put first in the table, else the table appended."""
    line = f"{name} = {value}"
    if name in tomllib.loads(text).get("params", {}):
        out = re.sub(rf"^{name}[ \t]*=.*$", line, text, count=1, flags=re.M)
    elif (header := re.search(r"^\[params\][^\n]*(\n|$)", text, flags=re.M)) is not None:
        head = text[:header.end()]
        out = head + ("" if head.endswith("\n") else "\n") + line + "\n" + text[header.end():]
    else:
        out = text.rstrip("\n") + f"\n\n[params]\n{line}\n"
    assert tomllib.loads(out)["params"][name] == value
    return out


def write_without_adaptation(scenario_path: Path, folder: Path) -> Path:
    """``folder/<name>.toml``: the scenario with ``FORM_ADAPT = 0``, its chart copied beside it."""
    scenario = load_scenario(scenario_path)
    folder.mkdir(parents=True, exist_ok=True)
    if scenario.world.chart_path is not None:
        relative = scenario.world.chart_path.relative_to(scenario_path.parent)
        (folder / relative).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(scenario.world.chart_path, folder / relative)
    copy = folder / scenario_path.name
    copy.write_text(with_param(scenario_path.read_text(encoding="utf-8"), ADAPT_PARAM, 0), encoding="utf-8")
    return copy


def fly(path: Path, out_dir: Path, *, label: str, reuse: bool, log_path: Path) -> Run:
    """``python -m autopilot run path --speedup max --out out_dir`` (or its metrics, with ``reuse``)."""
    scenario = load_scenario(path)
    metrics_path = out_dir / METRICS_FILE
    if not (reuse and metrics_path.exists()):
        argv = [sys.executable, "-m", "autopilot", "run", str(path), "--speedup", "max", "--out", str(out_dir),
                "--port-base", str(free_fleet_ports().port_base)]
        started = time.monotonic()
        with open(log_path, "w", encoding="utf-8") as log:
            proc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, timeout=RUN_TIMEOUT_S, check=False)
        print(f"{label}: exit {proc.returncode} in {time.monotonic() - started:.0f} s wall ({log_path})", flush=True)
    metrics = json.loads(metrics_path.read_text(encoding="utf-8")) if metrics_path.exists() else None
    ok = metrics is not None and metrics.get("completed") and not metrics.get("collisions")
    return Run(label=label, scenario=scenario, out_dir=out_dir, exit_code=0 if ok else 1, metrics=metrics)


# ------------------------------------------------------------------------------------------------
# The table
# ------------------------------------------------------------------------------------------------
def _num(value: Any, fmt: str, unit: str = "", *, none: str = "-") -> str:
    if value is None:
        return none
    return f"{value:{fmt}}{unit}"


def _scaled(value: float | None, factor: float) -> float | None:
    return None if value is None else value * factor


def _changes(metrics: dict[str, Any]) -> str:
    """The shapes the formation went through, in short: the least scale of the V and when it
    was first commanded, the column's first time, and the whole V's last return."""
    changes = metrics.get("formation_changes")
    if changes is None:
        return "-"
    if not changes:
        return "none"
    changes = sorted(changes, key=lambda c: c["t_s"])
    words = []
    scaled = [c for c in changes if c["shape"] == "scaled"]
    if scaled:
        least = min(scaled, key=lambda c: (c["scale"], c["t_s"]))
        words.append(f"V scaled down to {least['scale']:.2f} at {least['t_s'] / 60.0:.1f} min")
    column = [c for c in changes if c["shape"] == "column"]
    if column:
        words.append(f"column at {column[0]['t_s'] / 60.0:.1f} min")
    if changes[-1]["shape"] == "V":
        words.append(f"the whole V again at {changes[-1]['t_s'] / 60.0:.1f} min")
    return "; ".join(words) + f" ({len(changes)} events)"


ROWS: tuple[tuple[str, Any], ...] = (
    ("mission completed", lambda m: "yes" if m["completed"] else "no"),
    ("collisions (land: a hull touching it)",
     lambda m: "none" if not m["collisions"] else
     f"{len(m['collisions'])} ({sum(c['with'] == 'land' for c in m['collisions'])} land)"),
    ("least clearance of a hull's edge from land", lambda m: _num(m.get("min_land_clearance_m"), ".0f", " m")),
    ("least clearance from obstacles and land",
     lambda m: _num(m["min_obstacle_clearance_m"], ".0f", " m", none="unbounded")),
    ("least separation between vessels", lambda m: _num(m["min_vessel_separation_m"], ".0f", " m", none="unbounded")),
    ("formation converged", lambda m: _num(_scaled(m["formation_converged_s"], 1 / 60.0), ".1f", " min", none="never")),
    ("followers in tolerance after the first convergence (least)",
     lambda m: "-" if "formation_in_tolerance_fraction" not in m else
     _num(_scaled(m["formation_in_tolerance_fraction"], 100.0), ".0f", " %", none="never converged")),
    ("RMS slot error after convergence",
     lambda m: _num(m["formation_rms_error_m"], ".1f", " m", none="never converged")),
    ("final slot errors (sysid: m)",
     lambda m: ", ".join(f"{k}: {v:.1f}" for k, v in sorted(m["formation_error_final_m"].items()))),
    ("avoidance episodes (caused by land)",
     lambda m: f"{len(m['avoidance'])} ({sum(e.get('cause') == 'land' for e in m['avoidance'])})"),
    ("virtual obstacles", lambda m: str(len(m["virtual_obstacles"]))),
    ("formation changes", _changes),
    ("leader's route (FMS): length, least clearance",
     lambda m: f"{m['leader_path']['length_m'] / 1000.0:.2f} km, "
               f"{_num(m['leader_path']['min_clearance_m'], '.0f', ' m')}"),
    ("simulated time; wall time", lambda m: f"{m['sim_time_s'] / 60.0:.1f} min; {m['wall_time_s']:.0f} s"),
)


def table_rows(runs: list[Run]) -> list[list[str]]:
    """[quantity, value of each run] for every row."""
    rows = []
    for i, (quantity, value) in enumerate(ROWS):
        rows.append([quantity] + [value(r.metrics) if r.metrics is not None else
                                  ((r.note or "no metrics") if i == 0 else "-") for r in runs])
    return rows


def markdown(runs: list[Run], *, name: str, picture: str, command: str) -> str:
    lines = [f"<!-- generated by benchmarks/confined_water.py from the runs' {METRICS_FILE}; do not edit by hand -->",
             "", f"`{command}`", "",
             "| quantity | " + " | ".join(r.label for r in runs) + " |", "|---|" + "---|" * len(runs)]
    lines += ["| " + " | ".join(row) + " |" for row in table_rows(runs)]
    lines += ["", f"![{name}: with and without adaptation]({picture})", ""]
    return "\n".join(lines)


def text_table(runs: list[Run]) -> str:
    rows = [["quantity"] + [r.label for r in runs]] + table_rows(runs)
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    out = [" | ".join(cell.ljust(w) for cell, w in zip(row, widths)) for row in rows]
    out.insert(1, "-+-".join("-" * w for w in widths))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------
# The picture (matplotlib only here)
# ------------------------------------------------------------------------------------------------
def _shape_columns(out_dir: Path, sysid: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The leader's rows' ``formation_scale`` and ``formation_column`` (None when the file has none)."""
    scale, column = [], []
    with open(out_dir / TRAJECTORY_FILE, encoding="utf-8", newline="") as f:
        for row in csv.DictReader(f):
            if row.get("sysid") != str(sysid):
                continue
            if row.get("formation_scale") in (None, "") or row.get("formation_column") in (None, ""):
                return None
            try:
                scale.append(float(row["formation_scale"]))
                column.append(float(row["formation_column"]))
            except ValueError:
                continue
    return (np.array(scale), np.array(column)) if scale else None


def _view_m(scenario: Scenario, runs: list[Run], *, margin_m: float = 600.0) -> tuple[float, float, float, float]:
    """What the panels show: every track, start and goal, with a margin, within the chart."""
    pts = [np.asarray(scenario.leader.xy_m, float)[None], np.asarray(scenario.mission.waypoints_xy_m, float)]
    for run in runs:
        if run.metrics is not None and run.out_dir is not None:
            pts += [track.xy_m for track in read_trajectory(run.out_dir / TRAJECTORY_FILE).values()]
    pts = np.concatenate(pts)
    cx_min, cx_max, cy_min, cy_max = scenario.chart.extent_xy_m
    return (max(cx_min, pts[:, 0].min() - margin_m), min(cx_max, pts[:, 0].max() + margin_m),
            max(cy_min, pts[:, 1].min() - margin_m), min(cy_max, pts[:, 1].max() + margin_m))


def picture(path: Path, runs: list[Run]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection

    from autopilot.ground.figures import draw_chart, draw_obstacles, draw_start_goal, new_figure

    scenario = next(r.scenario for r in runs if r.scenario is not None)
    x_min, x_max, y_min, y_max = _view_m(scenario, runs)
    wide = (x_max - x_min) > (y_max - y_min)
    panel_w, panel_h = (12.0, 12.0 * (y_max - y_min) / (x_max - x_min) + 0.8) if wide else \
        (7.0 * (x_max - x_min) / (y_max - y_min) + 1.0, 7.0)
    rows, cols = (len(runs), 1) if wide else (1, len(runs))
    fig = new_figure(width_in=panel_w * cols, height_in=panel_h * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    colors = matplotlib.colormaps["tab10"]
    for ax, run in zip(axes, runs):
        draw_chart(ax, scenario.chart, land_alpha=0.6)
        ax.set_xlim(x_min, x_max)
        ax.set_ylim(y_min, y_max)
        draw_obstacles(ax, [o.xy_m for o in scenario.obstacles], [o.collision_radius_m for o in scenario.obstacles],
                       label="obstacle (unknown)")
        draw_start_goal(ax, scenario.leader.xy_m, scenario.mission.waypoints_xy_m)
        if run.metrics is None or run.out_dir is None:
            ax.set_title(f"{run.label}: {run.note or 'no run'}", fontsize=10)
            continue
        tracks = read_trajectory(run.out_dir / TRAJECTORY_FILE)
        leader = scenario.leader.sysid
        for k, (sysid, track) in enumerate(sorted(tracks.items())):
            if sysid == leader:
                continue
            ax.plot(track.xy_m[:, 0], track.xy_m[:, 1], color=colors(k % 10), linewidth=1.0, label=f"follower {sysid}")
        track = tracks[leader]
        shape = _shape_columns(run.out_dir, leader)
        if shape is not None and len(shape[0]) == len(track.xy_m):
            scale, column = shape
            pts = track.xy_m.reshape(-1, 1, 2)
            segments = np.concatenate([pts[:-1], pts[1:]], axis=1)
            lc = LineCollection(segments, cmap="viridis", norm=matplotlib.colors.Normalize(0.2, 1.0),
                                linewidths=np.where(column[:-1] >= 1.0, 4.0, 2.0))
            lc.set_array(scale[:-1])
            lc.set_label(f"leader {leader}")
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, label="formation scale (thick: column)", shrink=0.8)
        else:
            ax.plot(track.xy_m[:, 0], track.xy_m[:, 1], color="black", linewidth=1.6, label=f"leader {leader}")
        for c in run.metrics["collisions"]:
            xy = track.xy_m if c["sysid"] == leader else tracks[c["sysid"]].xy_m
            t = tracks[c["sysid"]].t_s
            i = int(np.argmin(np.abs(t - c["t_s"])))
            ax.plot(xy[i, 0], xy[i, 1], "*", color="red", markersize=12, zorder=6)
        m = run.metrics
        land = m.get("min_land_clearance_m")
        n = len(m["collisions"])
        ax.set_title(f"{run.label}: {n or 'no'} collision{'' if n == 1 else 's'}"
                     + ("" if land is None else f", hulls {land:.0f} m from land at the least")
                     + f", converged {_num(_scaled(m['formation_converged_s'], 1 / 60.0), '.1f', ' min', none='never')}",
                     fontsize=10)
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


# ------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--name", default="strait",
                    help="the outputs' prefix: DOCS/<name>-compare.png and .md (default strait)")
    ap.add_argument("--work", type=Path, default=None, help="the runs' folder (default runs/confined-<timestamp>)")
    ap.add_argument("--reuse", action="store_true", help="read a run folder's metrics.json instead of flying it again")
    ap.add_argument("--docs", type=Path, default=DEFAULT_DOCS)
    ap.add_argument("--readme", type=Path, default=DEFAULT_README)
    ap.add_argument("--no-readme", action="store_true", help="leave the README alone")
    args = ap.parse_args(argv)
    work = args.work or REPO / "runs" / f"confined-{time.strftime('%Y%m%d-%H%M%S')}"
    work.mkdir(parents=True, exist_ok=True)
    scenario_path = args.scenario.resolve()
    adapts = ADAPT_PARAM in PARAM_SPECS
    if adapts:
        with_run = fly(scenario_path, work / "with" / "run", label="with adaptation", reuse=args.reuse,
                       log_path=work / "with.log")
        copy = write_without_adaptation(scenario_path, work / "without")
        without_run = fly(copy, work / "without" / "run", label=f"without ({ADAPT_PARAM} = 0)", reuse=args.reuse,
                          log_path=work / "without.log")
    else:
        print(f"this code has no {ADAPT_PARAM} parameter (issue 13's adaptation is not in it): the scenario as it "
              "is flies without adaptation; flying it once, as the 'without' run", file=sys.stderr)
        with_run = Run(label="with adaptation", scenario=None, out_dir=None, exit_code=None, metrics=None,
                       note=f"not flown: no {ADAPT_PARAM} in this code")
        without_run = fly(scenario_path, work / "without" / "run", label="without adaptation", reuse=args.reuse,
                          log_path=work / "without.log")
    runs = [with_run, without_run]
    name = load_scenario(scenario_path).name
    command = "python benchmarks/confined_water.py" + ("" if args.scenario.resolve() == DEFAULT_SCENARIO else
                                                       f" --scenario {args.scenario}")
    args.docs.mkdir(parents=True, exist_ok=True)
    pic = args.docs / f"{args.name}-compare.png"
    picture(pic, runs)
    (args.docs / f"{args.name}-compare.md").write_text(markdown(runs, name=name, picture=pic.name, command=command),
                                                      encoding="utf-8")
    print(f"\n{name}: with and without adaptation (runs in {work})\n")
    print(text_table(runs))
    written = [str(pic), str(args.docs / f"{args.name}-compare.md")]
    if not args.no_readme:
        relative = Path(os.path.relpath(pic.resolve(), args.readme.resolve().parent)).as_posix()
        readme = args.readme.read_text(encoding="utf-8")
        body = markdown(runs, name=name, picture=relative, command=command)
        args.readme.write_text(replace_between_markers(readme, body, begin_marker=BEGIN_MARKER, end_marker=END_MARKER),
                               encoding="utf-8")
        written.append(f"{args.readme}'s confined-water table")
    print("\nwrote " + ", ".join(written))
    return 0 if all(r.exit_code == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
