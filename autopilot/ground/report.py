"""A run's outputs (what ``fleetpilot run`` writes, README "Running a fleet"): ``metrics.json`` and the two
pictures, from what the simulator wrote (``trajectory.csv``, ``sim-events.jsonl``,
``sim-summary.json``) and the events the ground station saw (``gcs-events.jsonl``).

**Formation events are STATUSTEXTs of the vessels** (issue 5), written by one formatter
(:func:`autopilot.formation.events.statustext`) and parsed back by one function,
:func:`parse_event_text`. The texts (local frame of the scenario: x east, y north, metres):

    AVOID enter [anything]              the follower begins an avoidance episode
    AVOID leave [anything]              ... and ends it
    VOBST x=<x_m> y=<y_m> [anything]    it added a virtual obstacle at (x_m, y_m)
    REPLAN x=<x_m> y=<y_m> [anything]   the leader re-plans round an obstacle it found about (x_m, y_m)
    Leader lost: <action> [anything]    the lost-leader failsafe ("continuing on its route", "holding", "RTL")
    Leader regained [anything]          ... and the leader is heard again

Each may carry ``t=<seconds>`` (the vessel's simulation time of the event) among its words;
without it the event's time is the vessel's latest ``time_boot_ms`` when the STATUSTEXT arrived.
The vessels write exactly these (:mod:`autopilot.formation.events`:
``AVOID enter t=<s> obstacle <m> m``, ``AVOID leave t=<s> after <s> s``,
``VOBST x=<m> y=<m> t=<s> <side>``, ``REPLAN x=<m> y=<m> r=<m> t=<s>``). Older texts
("avoidance entered: ...", "avoidance left ...", "virtual obstacle <side> (<x>,<y>)") are still
read, for logs of earlier runs. Re-plans are not in ``metrics.json``; :func:`replans` lists them.
Episode causes, ``avoidance_fleet_mate``, ``formation_rms_error_m``: :mod:`autopilot.ground.formation_metrics`.

**formation_converged_s**: the first time after which every follower stays within
``formation.tolerance_m`` of its slot until the end, not counting the samples inside that
follower's own avoidance episodes; ``null`` if the last sample of some follower is out of
tolerance outside an episode. With no follower, the first sample's time.

Pictures use matplotlib with the Agg backend, imported only inside the drawing functions.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.formation.events import EventKind, parse_shape_text
from autopilot.ground.formation_metrics import (episode_cause, formation_rms_error_m, min_obstacle_clearance_m,
                                                min_vessel_separation_m)
from autopilot.ground.radio_metrics import radio_metrics
from autopilot.scenario import Scenario

TRAJECTORY_FILE = "trajectory.csv"
SIM_EVENTS_FILE = "sim-events.jsonl"
SIM_SUMMARY_FILE = "sim-summary.json"
GCS_EVENTS_FILE = "gcs-events.jsonl"
METRICS_FILE = "metrics.json"
TRAJECTORY_PICTURE = "trajectory.png"
FORMATION_ERROR_PICTURE = "formation-error.png"

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_T_WORD = re.compile(rf"(?:^|\s)t=({_NUMBER})(?:\s|$)")
_AVOID = re.compile(r"^AVOID (enter|leave)\b")
_CLEARANCE = re.compile(rf"\sobstacle ({_NUMBER}) m(?:\s|$)")
_VOBST = re.compile(rf"^VOBST x=({_NUMBER}) y=({_NUMBER})(?:\s|$)")
_REPLAN = re.compile(rf"^REPLAN x=({_NUMBER}) y=({_NUMBER})(?:\s|$)")
_LEADER = re.compile(r"^Leader (?:lost: (continuing on its route|holding|RTL)|(regained))\b")
_HUMAN_ENTER = re.compile(r"^avoidance entered\b")
_HUMAN_LEAVE = re.compile(r"^avoidance left\b")
_HUMAN_VOBST = re.compile(rf"^virtual obstacle\b.*\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)")


@dataclass(frozen=True, kw_only=True)
class FormationEvent:
    """A parsed formation STATUSTEXT: ``kind`` is :attr:`EventKind.AVOIDANCE_ENTERED`, :attr:`EventKind.AVOIDANCE_LEFT`,
    :attr:`EventKind.VIRTUAL_OBSTACLE` or :attr:`EventKind.REPLAN`; ``xy_m`` the virtual obstacle or the obstacle
    re-planned round (local metres); ``t_s`` the time the text carries, if any; :attr:`EventKind.LEADER_LOST`
    carries the failsafe's ``action`` (its words), :attr:`EventKind.LEADER_REGAINED` none."""

    kind: EventKind
    xy_m: tuple[float, float] | None = None
    t_s: float | None = None
    action: str | None = None
    #: AVOIDANCE_ENTERED: the nearest obstacle's clearance the follower reported, m
    clearance_m: float | None = None
    shape: str | None = None  # FORMATION_SHAPE: "V", "scaled" or "column" (events.parse_shape_text) ...
    scale: float | None = None  # ... and its scale (None for the column: its text does not say)


def parse_event_text(text: str) -> FormationEvent | None:
    """The formation event a STATUSTEXT announces (the module's docstring; the leader's shape, ``FORM scale=0.60``,
    ``FORM column``, ``FORM V``: :func:`autopilot.formation.events.parse_shape_text`), or None for any other text."""
    text = text.strip()
    t_match = _T_WORD.search(text)
    t_s = float(t_match.group(1)) if t_match else None
    if m := _AVOID.match(text):
        if m.group(1) == "leave":
            return FormationEvent(kind=EventKind.AVOIDANCE_LEFT, t_s=t_s)
        c = _CLEARANCE.search(text)
        return FormationEvent(kind=EventKind.AVOIDANCE_ENTERED, t_s=t_s, clearance_m=float(c.group(1)) if c else None)
    if m := _VOBST.match(text):
        return FormationEvent(kind=EventKind.VIRTUAL_OBSTACLE, xy_m=(float(m.group(1)), float(m.group(2))), t_s=t_s)
    if m := _REPLAN.match(text):
        return FormationEvent(kind=EventKind.REPLAN, xy_m=(float(m.group(1)), float(m.group(2))), t_s=t_s)
    if m := _LEADER.match(text):
        if m.group(2):
            return FormationEvent(kind=EventKind.LEADER_REGAINED, t_s=t_s)
        return FormationEvent(kind=EventKind.LEADER_LOST, action=m.group(1), t_s=t_s)
    if (shape := parse_shape_text(text)) is not None:
        return FormationEvent(kind=EventKind.FORMATION_SHAPE, shape=shape[0], scale=shape[1], t_s=t_s)
    if _HUMAN_ENTER.match(text):
        return FormationEvent(kind=EventKind.AVOIDANCE_ENTERED, t_s=t_s)
    if _HUMAN_LEAVE.match(text):
        return FormationEvent(kind=EventKind.AVOIDANCE_LEFT, t_s=t_s)
    if m := _HUMAN_VOBST.match(text):
        return FormationEvent(kind=EventKind.VIRTUAL_OBSTACLE, xy_m=(float(m.group(1)), float(m.group(2))), t_s=t_s)
    return None


def avoiding_now(events: Iterable[Any]) -> bool:
    """True if the last avoidance event among ``events`` (objects with ``.text``, one vessel's)
    is an "enter"."""
    state = False
    for e in events:
        parsed = parse_event_text(e.text)
        if parsed is not None and parsed.kind in (EventKind.AVOIDANCE_ENTERED, EventKind.AVOIDANCE_LEFT):
            state = parsed.kind == EventKind.AVOIDANCE_ENTERED
    return state


@dataclass(frozen=True, kw_only=True)
class Episode:
    """One avoidance episode of a follower, simulation seconds; ``clearance_m`` the one it reported at its start."""

    sysid: int
    start_s: float
    end_s: float
    clearance_m: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "start_s": self.start_s, "end_s": self.end_s}


def avoidance_episodes(events: Iterable[Mapping[str, Any]], *, end_s: float) -> list[Episode]:
    """Pair each follower's "enter" with its next "leave" (``events``: dicts with ``sysid``,
    ``t_s``, ``text``, in arrival order); an episode still open at the end closes at ``end_s``.
    A second "enter" while open, or a "leave" while closed, is ignored."""
    open_since: dict[int, tuple[float, float | None]] = {}
    episodes = []
    for e in events:
        parsed = parse_event_text(str(e.get("text", "")))
        if parsed is None or parsed.kind == EventKind.VIRTUAL_OBSTACLE:
            continue
        t = _event_time(e, parsed)
        if t is None:
            continue
        sysid = int(e["sysid"])
        if parsed.kind == EventKind.AVOIDANCE_ENTERED and sysid not in open_since:
            open_since[sysid] = (t, parsed.clearance_m)
        elif parsed.kind == EventKind.AVOIDANCE_LEFT and sysid in open_since:
            start, clearance = open_since.pop(sysid)
            episodes.append(Episode(sysid=sysid, start_s=start, end_s=t, clearance_m=clearance))
    episodes += [Episode(sysid=s, start_s=t, end_s=max(t, end_s), clearance_m=c) for s, (t, c) in open_since.items()]
    return sorted(episodes, key=lambda ep: (ep.start_s, ep.sysid))


def virtual_obstacles(events: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``[{sysid, t_s, xy_m}]`` of every VOBST event, in order."""
    return _placed(events, EventKind.VIRTUAL_OBSTACLE)


def replans(events: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``[{sysid, t_s, xy_m}]`` of every REPLAN event (the leader's), in order."""
    return _placed(events, EventKind.REPLAN)


def _placed(events: Iterable[Mapping[str, Any]], kind: str) -> list[dict[str, Any]]:
    out = []
    for e in events:
        parsed = parse_event_text(str(e.get("text", "")))
        if parsed is not None and parsed.kind == kind:
            out.append({"sysid": int(e["sysid"]), "t_s": _event_time(e, parsed), "xy_m": list(parsed.xy_m)})
    return out


def _event_time(e: Mapping[str, Any], parsed: FormationEvent) -> float | None:
    if parsed.t_s is not None:
        return parsed.t_s
    t = e.get("t_s")
    return None if t is None else float(t)


# ------------------------------------------------------------------------------------------------
# The trajectory
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class Track:
    """One vessel's rows of trajectory.csv, as arrays (time-ordered); ``slot_error_m`` is NaN
    where the file has none (the leader)."""

    sysid: int
    t_s: np.ndarray
    xy_m: np.ndarray  # (N, 2) x east, y north
    course_deg: np.ndarray
    speed_mps: np.ndarray
    slot_error_m: np.ndarray
    modes: tuple[str, ...]


def read_trajectory(path: Path) -> dict[int, Track]:
    """trajectory.csv (``t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode``) by sysid."""
    columns: dict[int, list[list[Any]]] = {}
    with open(path, encoding="utf-8", newline="") as f:
        for row in csv.DictReader(f):
            try:
                sysid = int(row["sysid"])
                values = [float(row["t_s"]), float(row["x_m"]), float(row["y_m"]), _float(row["course_deg"]),
                          _float(row["speed_mps"]), _float(row["slot_error_m"]), row.get("mode") or ""]
            except (KeyError, TypeError, ValueError):
                continue  # a line cut short when the simulator was stopped
            columns.setdefault(sysid, []).append(values)
    tracks = {}
    for sysid, rows in sorted(columns.items()):
        rows.sort(key=lambda r: r[0])
        a = np.array([r[:6] for r in rows], dtype=float).reshape(-1, 6)
        tracks[sysid] = Track(sysid=sysid, t_s=a[:, 0], xy_m=a[:, 1:3], course_deg=a[:, 3], speed_mps=a[:, 4],
                              slot_error_m=a[:, 5], modes=tuple(r[6] for r in rows))
    return tracks


def _float(text: str | None) -> float:
    return float(text) if text not in (None, "") else math.nan


def formation_converged_s(
    tracks: Mapping[int, Track], *, followers: Sequence[int], tolerance_m: float, episodes: Sequence[Episode]
) -> float | None:
    """The first time after which every follower stays within ``tolerance_m`` of its slot,
    outside its own avoidance episodes, until the end (see the module's docstring); None if
    never. A sample with no slot error (NaN) counts as out of tolerance."""
    if not followers:
        times = [t.t_s[0] for t in tracks.values() if len(t.t_s)]
        return float(min(times)) if times else None
    converged = -math.inf
    for sysid in followers:
        track = tracks.get(sysid)
        if track is None or not len(track.t_s):
            return None
        excused = np.zeros(len(track.t_s), dtype=bool)
        for ep in episodes:
            if ep.sysid == sysid:
                excused |= (track.t_s >= ep.start_s) & (track.t_s <= ep.end_s)
        within = track.slot_error_m <= tolerance_m  # NaN compares False: out
        bad = np.nonzero(~within & ~excused)[0]
        if not len(bad):
            since = track.t_s[0]
        elif bad[-1] == len(track.t_s) - 1:
            return None
        else:
            since = track.t_s[bad[-1] + 1]
        converged = max(converged, float(since))
    return converged


# ------------------------------------------------------------------------------------------------
# metrics.json
# ------------------------------------------------------------------------------------------------
def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """A JSON-lines file's objects (a missing file is empty; a line cut short is skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(item, dict):
            out.append(item)
    return out


def leader_path_metrics(scenario: Scenario) -> dict[str, Any]:
    """``leader_path``: the route the leader plans for the scenario's mission (the same planner,
    chart and waypoints as the leader's AUTO), with this process's planning time."""
    from autopilot.navigation.planner import NoRouteError, PlanInputError, plan_mission_route

    mission = scenario.mission
    try:
        route = plan_mission_route(scenario.chart, start_xy_m=scenario.leader.xy_m,
                                   waypoints_xy_m=mission.waypoints_xy_m, method=mission.planner,
                                   safety_distance_m=mission.safety_distance_m)
    except (NoRouteError, PlanInputError):
        return {"planner": mission.planner, "length_m": None, "min_clearance_m": None, "plan_time_s": None}
    return {"planner": mission.planner, "length_m": _finite(route.length_m),
            "min_clearance_m": _finite(route.min_clearance_m), "plan_time_s": route.plan_time_s}


def build_metrics(
    *,
    scenario: Scenario,
    out_dir: Path,
    completed: bool,
    wall_time_s: float,
    leader_path: Mapping[str, Any] | None = None,
    restarts: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The contract's metrics of a finished run, from the files in ``out_dir``; with
    ``restarts`` (the launcher's supervised restarts, ``{sysid, t_s}``) also the key ``restarts``."""
    tracks = read_trajectory(out_dir / TRAJECTORY_FILE) if (out_dir / TRAJECTORY_FILE).exists() else {}
    summary = _read_json(out_dir / SIM_SUMMARY_FILE)
    sim_events = read_jsonl(out_dir / SIM_EVENTS_FILE)
    gcs_events = read_jsonl(out_dir / GCS_EVENTS_FILE)

    last_t = max((float(t.t_s[-1]) for t in tracks.values() if len(t.t_s)), default=0.0)
    sim_time_s = float(summary.get("sim_time_s", last_t))
    followers = [v.sysid for v in scenario.followers]
    episodes = avoidance_episodes(gcs_events, end_s=sim_time_s)
    final_errors = {}
    for s in followers:
        track = tracks.get(s)
        errors = track.slot_error_m[np.isfinite(track.slot_error_m)] if track is not None else np.array([])
        final_errors[str(s)] = float(errors[-1]) if len(errors) else None
    converged_s = formation_converged_s(tracks, followers=followers, tolerance_m=scenario.formation.tolerance_m,
                                        episodes=episodes)
    causes = [episode_cause(scenario=scenario, tracks=tracks, sysid=ep.sysid, start_s=ep.start_s,
                            clearance_m=ep.clearance_m) for ep in episodes]
    collisions = [{"sysid": int(e["sysid"]), "with": str(e["with"]), "t_s": float(e["t_s"])}
                  for e in sim_events if e.get("kind") == "collision"]
    metrics = {
        "scenario": scenario.name,
        "completed": bool(completed),
        "sim_time_s": sim_time_s,
        "wall_time_s": float(wall_time_s),
        "realtime_factor": sim_time_s / wall_time_s if wall_time_s > 0 else None,
        "collisions": collisions,
        "min_obstacle_clearance_m": _finite(summary.get("min_obstacle_clearance_m",
                                                        min_obstacle_clearance_m(scenario, tracks))),
        "min_vessel_separation_m": _finite(summary.get("min_vessel_separation_m", min_vessel_separation_m(tracks))),
        "formation_converged_s": converged_s,
        "formation_error_final_m": final_errors,
        "avoidance": [{**ep.as_dict(), "cause": c} for ep, c in zip(episodes, causes)],
        "avoidance_fleet_mate": causes.count("fleet_mate"),
        "formation_rms_error_m": formation_rms_error_m(tracks, followers=followers, converged_s=converged_s,
                                                       episodes=episodes),
        "virtual_obstacles": virtual_obstacles(gcs_events),
        "leader_path": dict(leader_path) if leader_path is not None else leader_path_metrics(scenario),
        "radio": radio_metrics(summary.get("radio"), scenario=scenario),
    }
    if restarts is not None:
        metrics["restarts"] = [{"sysid": int(r["sysid"]), "t_s": r["t_s"]} for r in restarts]
    return metrics


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _finite(value: Any) -> float | None:
    """JSON has no infinity: an unbounded clearance (no obstacle, one vessel) is null."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


# ------------------------------------------------------------------------------------------------
# Pictures
# ------------------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_trajectory(
    path: Path, *, scenario: Scenario, tracks: Mapping[int, Track], virtual_obstacles_xy_m: Sequence[Sequence[float]] = (),
) -> None:
    """The trajectories over the chart (land dark), the obstacles as crosses with their collision
    radii, the leader's goals, virtual obstacles as red crosses (the paper's figures 17, 21, 27)."""
    plt = _pyplot()
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    try:
        chart = scenario.chart
        x0, x1, y0, y1 = chart.extent_xy_m
        if chart.land.any():
            ax.imshow(np.where(chart.land, 1.0, np.nan), origin="lower", extent=(x0, x1, y0, y1), cmap="Greys",
                      vmin=0.0, vmax=1.6, interpolation="nearest", zorder=0)
        for k, o in enumerate(scenario.obstacles):
            first = k == 0
            ax.add_patch(Circle(o.xy_m, o.collision_radius_m, facecolor="tab:red", alpha=0.18, edgecolor="tab:red",
                                label="obstacle, collision radius" if first else None))
            ax.add_patch(Circle(o.xy_m, o.collision_radius_m + scenario.sensing.range_m, fill=False,
                                edgecolor="tab:red", linestyle=":", linewidth=0.8, alpha=0.6,
                                label="sensing range" if first else None))
            ax.plot(*o.xy_m, marker="x", color="tab:red", markersize=8, linestyle="none")
        leader = scenario.leader.sysid
        colors = plt.get_cmap("tab10")
        all_xy = [np.asarray(scenario.mission.waypoints_xy_m)]
        for k, (sysid, track) in enumerate(sorted(tracks.items())):
            if not len(track.t_s):
                continue
            color = "black" if sysid == leader else colors((k % 9) + 1)
            label = f"leader {sysid}" if sysid == leader else f"follower {sysid}"
            ax.plot(track.xy_m[:, 0], track.xy_m[:, 1], color=color, linewidth=1.6 if sysid == leader else 1.1,
                    label=label)
            ax.plot(*track.xy_m[0], marker="o", color=color, markersize=6)
            ax.plot(*track.xy_m[-1], marker="s", color=color, markersize=4)
            all_xy.append(track.xy_m)
        wps = np.asarray(scenario.mission.waypoints_xy_m)
        ax.plot(wps[:, 0], wps[:, 1], marker="*", color="gold", markeredgecolor="black", markersize=13,
                linestyle="none", label="goal")
        if len(virtual_obstacles_xy_m):
            v = np.asarray(virtual_obstacles_xy_m, dtype=float).reshape(-1, 2)
            ax.plot(v[:, 0], v[:, 1], marker="x", color="red", markersize=9, markeredgewidth=2, linestyle="none",
                    label="virtual obstacle")
        pts = np.concatenate(all_xy + [np.asarray([o.xy_m for o in scenario.obstacles]).reshape(-1, 2)])
        margin = max(300.0, 0.08 * float(np.ptp(pts, axis=0).max()))
        ax.set_xlim(max(x0, pts[:, 0].min() - margin), min(x1, pts[:, 0].max() + margin))
        ax.set_ylim(max(y0, pts[:, 1].min() - margin), min(y1, pts[:, 1].max() + margin))
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(f"{scenario.name}: trajectories")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def draw_formation_error(
    path: Path, *, scenario: Scenario, tracks: Mapping[int, Track], episodes: Sequence[Episode] = (),
    converged_s: float | None = None,
) -> None:
    """Each follower's slot error over time in minutes, the tolerance, the avoidance episodes
    shaded (the paper's figures 18, 22, 28)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    try:
        colors = plt.get_cmap("tab10")
        followers = [v.sysid for v in scenario.followers]
        for k, sysid in enumerate(sorted(tracks)):
            if sysid not in followers:
                continue
            track = tracks[sysid]
            color = colors((k % 9) + 1)
            ax.plot(track.t_s / 60.0, np.maximum(track.slot_error_m, 1e-3), color=color, linewidth=1.1, label=f"follower {sysid}")
            for ep in episodes:
                if ep.sysid == sysid:
                    ax.axvspan(ep.start_s / 60.0, ep.end_s / 60.0, color=color, alpha=0.15, linewidth=0)
        ax.axhline(scenario.formation.tolerance_m, color="grey", linestyle="--", linewidth=0.9,
                   label=f"tolerance {scenario.formation.tolerance_m:g} m")
        if converged_s is not None:
            ax.axvline(converged_s / 60.0, color="black", linestyle=":", linewidth=0.9,
                       label=f"converged {converged_s / 60.0:.1f} min")
        ax.set_xlabel("time (min)")
        ax.set_ylabel("slot error (m)")
        ax.set_yscale("log")  # errors span kilometres at the start to metres in formation
        ax.set_ylim(bottom=scenario.formation.tolerance_m / 20.0)
        ax.set_title(f"{scenario.name}: position error of each follower (shaded: avoidance)")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if followers:
            ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def write_report(
    *, scenario: Scenario, out_dir: Path, completed: bool, wall_time_s: float, plots: bool = True,
    restarts: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Write metrics.json (and, with ``plots``, the two pictures) into ``out_dir``; returns the
    metrics."""
    metrics = build_metrics(scenario=scenario, out_dir=out_dir, completed=completed, wall_time_s=wall_time_s,
                            restarts=restarts)
    write_metrics(out_dir / METRICS_FILE, metrics)
    if plots and (out_dir / TRAJECTORY_FILE).exists():
        tracks = read_trajectory(out_dir / TRAJECTORY_FILE)
        episodes = [Episode(sysid=ep["sysid"], start_s=ep["start_s"], end_s=ep["end_s"]) for ep in metrics["avoidance"]]
        draw_trajectory(out_dir / TRAJECTORY_PICTURE, scenario=scenario, tracks=tracks,
                        virtual_obstacles_xy_m=[v["xy_m"] for v in metrics["virtual_obstacles"]])
        draw_formation_error(out_dir / FORMATION_ERROR_PICTURE, scenario=scenario, tracks=tracks,
                             episodes=episodes, converged_s=metrics["formation_converged_s"])
    return metrics
