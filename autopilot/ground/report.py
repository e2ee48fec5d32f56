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
    FORM scale=<s> | column | V         the leader commands a scaled V, the column, the whole V

Each may carry ``t=<seconds>`` (the vessel's simulation time of the event) among its words;
without it the event's time is the vessel's latest ``time_boot_ms`` when the STATUSTEXT arrived.
The vessels write exactly these (:mod:`autopilot.formation.events`:
``AVOID enter t=<s> obstacle <m> m``, ``AVOID leave t=<s> after <s> s``,
``VOBST x=<m> y=<m> t=<s> <side>``, ``REPLAN x=<m> y=<m> r=<m> t=<s>``). Older texts
("avoidance entered: ...", "avoidance left ...", "virtual obstacle <side> (<x>,<y>)") are still
read, for logs of earlier runs. Re-plans are not in ``metrics.json``; :func:`replans` lists them;
the leader's FORM events are its ``formation_changes`` (:func:`formation_changes`).
Episode causes, ``avoidance_fleet_mate``, ``formation_rms_error_m``, ``min_land_clearance_m``,
``formation_in_tolerance_fraction``: :mod:`autopilot.ground.formation_metrics`.

**formation_converged_s**: the first time after which every follower stays within
``formation.tolerance_m`` of its slot until the end, not counting the samples inside that
follower's own avoidance episodes; ``null`` if the last sample of some follower is out of
tolerance outside an episode. With no follower, the first sample's time.

The pictures: :mod:`autopilot.ground.pictures`.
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
from autopilot.ground.formation_metrics import (episode_cause, formation_in_tolerance, formation_rms_error_m,
                                                min_land_clearance_m, min_obstacle_clearance_m,
                                                min_vessel_separation_m)
from autopilot.ground.pictures import draw_formation_error, draw_trajectory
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


def formation_changes(events: Iterable[Mapping[str, Any]], *, leader: int) -> list[dict[str, Any]]:
    """``[{t_s, shape, scale}]`` of the leader's FORM events, in order (metrics.json's
    ``formation_changes``; ``shape`` "V", "scaled" or "column", ``scale`` None in column)."""
    out = []
    for e in events:
        parsed = parse_event_text(str(e.get("text", "")))
        if parsed is not None and parsed.kind == EventKind.FORMATION_SHAPE and int(e["sysid"]) == leader:
            out.append({"t_s": _event_time(e, parsed), "shape": parsed.shape, "scale": parsed.scale})
    return out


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
    where the file has none (the leader); ``formation_scale`` and ``formation_column`` the shape
    the simulator held at each row (NaN in a file written before them; None: not recorded)."""

    sysid: int
    t_s: np.ndarray
    xy_m: np.ndarray  # (N, 2) x east, y north
    course_deg: np.ndarray
    speed_mps: np.ndarray
    slot_error_m: np.ndarray
    modes: tuple[str, ...]
    formation_scale: np.ndarray | None = None
    formation_column: np.ndarray | None = None


def read_trajectory(path: Path) -> dict[int, Track]:
    """trajectory.csv (``t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode,formation_scale,
    formation_column``; the last two may be absent, in a file of an earlier run) by sysid."""
    columns: dict[int, list[list[Any]]] = {}
    with open(path, encoding="utf-8", newline="") as f:
        for row in csv.DictReader(f):
            try:
                sysid = int(row["sysid"])
                values = [float(row["t_s"]), float(row["x_m"]), float(row["y_m"]), _float(row["course_deg"]),
                          _float(row["speed_mps"]), _float(row["slot_error_m"]), _float(row.get("formation_scale")),
                          _float(row.get("formation_column")), row.get("mode") or ""]
            except (KeyError, TypeError, ValueError):
                continue  # a line cut short when the simulator was stopped
            columns.setdefault(sysid, []).append(values)
    tracks = {}
    for sysid, rows in sorted(columns.items()):
        rows.sort(key=lambda r: r[0])
        a = np.array([r[:8] for r in rows], dtype=float).reshape(-1, 8)
        tracks[sysid] = Track(sysid=sysid, t_s=a[:, 0], xy_m=a[:, 1:3], course_deg=a[:, 3], speed_mps=a[:, 4],
                              slot_error_m=a[:, 5], modes=tuple(r[8] for r in rows), formation_scale=a[:, 6],
                              formation_column=a[:, 7])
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
    in_tolerance = formation_in_tolerance(tracks, followers=followers, tolerance_m=scenario.formation.tolerance_m,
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
        "min_land_clearance_m": _finite(summary.get("min_land_clearance_m", min_land_clearance_m(scenario, tracks))),
        "formation_converged_s": converged_s,
        "formation_error_final_m": final_errors,
        "avoidance": [{**ep.as_dict(), "cause": c} for ep, c in zip(episodes, causes)],
        "avoidance_fleet_mate": causes.count("fleet_mate"),
        "formation_rms_error_m": formation_rms_error_m(tracks, followers=followers, converged_s=converged_s,
                                                       episodes=episodes),
        "formation_in_tolerance_fraction": in_tolerance.fraction,
        "formation_in_tolerance_by_sysid": {str(s): f for s, f in in_tolerance.by_sysid.items()},
        "formation_changes": formation_changes(gcs_events, leader=scenario.leader.sysid),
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
                        virtual_obstacles_xy_m=[v["xy_m"] for v in metrics["virtual_obstacles"]],
                        formation_changes=metrics["formation_changes"])
        draw_formation_error(out_dir / FORMATION_ERROR_PICTURE, scenario=scenario, tracks=tracks,
                             episodes=episodes, converged_s=metrics["formation_converged_s"],
                             formation_changes=metrics["formation_changes"])
    return metrics
