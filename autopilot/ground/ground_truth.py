"""The simulator's ground truth, as the launcher reads it while the fleet runs: where a vessel
really is, from the last rows of ``trajectory.csv`` (written and flushed by the simulator every
``record_interval_s`` of simulation time; columns ``t_s,sysid,x_m,y_m,...``, local metres, x east,
y north).

``fleetpilot run`` declares a mission complete only when this agrees with what the leader says
over MAVLink (:func:`leader_at_goal`: its true track within the acceptance radius of the last
waypoint in the last :data:`GOAL_WINDOW_S` of simulation time): MAVLink alone can be forged by
anyone who can send a datagram to the ground-station port.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

#: how much of the end of trajectory.csv is read for the latest rows, bytes (hundreds of rows)
TAIL_BYTES = 65_536
#: the leader counts as at the goal if its true track came within the acceptance radius this
#: recently (simulation s before its latest row): a leader that reaches the radius and coasts
#: on past the waypoint before it holds (a radius smaller than its stopping distance) arrived
GOAL_WINDOW_S = 30.0


@dataclass(frozen=True, kw_only=True)
class TruePosition:
    """A vessel's position in the simulator's latest recorded row: simulation time s, local m."""

    t_s: float
    xy_m: tuple[float, float]


def recent_positions(trajectory_path: Path, *, sysid: int, window_s: float) -> list[TruePosition]:
    """``sysid``'s recorded positions of the last ``window_s`` of simulation time before its
    latest row, latest first ([]: no row yet, or no file)."""
    try:
        with open(trajectory_path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - TAIL_BYTES))
            tail = f.read().decode("utf-8", errors="replace")
    except OSError:
        return []
    found: list[TruePosition] = []
    for line in reversed(tail.splitlines()):
        fields = line.split(",")
        if len(fields) < 4 or fields[1] != str(sysid):
            continue
        try:
            t_s, x, y = float(fields[0]), float(fields[2]), float(fields[3])
        except ValueError:
            continue  # a torn first line of the tail, or a row being written
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        if found and t_s < found[0].t_s - window_s:
            break
        found.append(TruePosition(t_s=t_s, xy_m=(x, y)))
    return found


def latest_position(trajectory_path: Path, *, sysid: int) -> TruePosition | None:
    """The last recorded position of ``sysid`` (None: no row yet, or no file)."""
    rows = recent_positions(trajectory_path, sysid=sysid, window_s=0.0)
    return rows[0] if rows else None


def leader_at_goal(trajectory_path: Path, *, sysid: int, goal_xy_m: tuple[float, float], radius_m: float,
                   window_s: float = GOAL_WINDOW_S) -> tuple[bool, float | None]:
    """(whether ``sysid`` came within ``radius_m`` of ``goal_xy_m`` in the last ``window_s`` of
    its recorded track, its latest distance from it in metres; None without a row)."""
    rows = recent_positions(trajectory_path, sysid=sysid, window_s=window_s)
    if not rows:
        return False, None
    distances_m = [math.dist(p.xy_m, goal_xy_m) for p in rows]
    return min(distances_m) <= radius_m, distances_m[0]
