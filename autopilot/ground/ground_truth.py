"""The simulator's ground truth, as the launcher reads it while the fleet runs: where a vessel
really is, from the last rows of ``trajectory.csv`` (written and flushed by the simulator every
``record_interval_s`` of simulation time; columns ``t_s,sysid,x_m,y_m,...``, local metres, x east,
y north).

``fleetpilot run`` declares a mission complete only when this agrees with what the leader says
over MAVLink (:func:`leader_at_goal`): MAVLink alone can be forged by anyone who can send a
datagram to the ground-station port.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

#: how much of the end of trajectory.csv is read for the latest rows, bytes (hundreds of rows)
TAIL_BYTES = 65_536


@dataclass(frozen=True, kw_only=True)
class TruePosition:
    """A vessel's position in the simulator's latest recorded row: simulation time s, local m."""

    t_s: float
    xy_m: tuple[float, float]


def latest_position(trajectory_path: Path, *, sysid: int) -> TruePosition | None:
    """The last recorded position of ``sysid`` (None: no row yet, or no file)."""
    try:
        with open(trajectory_path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - TAIL_BYTES))
            tail = f.read().decode("utf-8", errors="replace")
    except OSError:
        return None
    for line in reversed(tail.splitlines()):
        fields = line.split(",")
        if len(fields) < 4 or fields[1] != str(sysid):
            continue
        try:
            t_s, x, y = float(fields[0]), float(fields[2]), float(fields[3])
        except ValueError:
            continue  # a torn first line of the tail, or a row being written
        if math.isfinite(x) and math.isfinite(y):
            return TruePosition(t_s=t_s, xy_m=(x, y))
    return None


def leader_at_goal(trajectory_path: Path, *, sysid: int, goal_xy_m: tuple[float, float],
                   radius_m: float) -> tuple[bool, float | None]:
    """(whether ``sysid``'s latest true position is within ``radius_m`` of ``goal_xy_m``, its
    distance in metres; None without a row)."""
    pos = latest_position(trajectory_path, sysid=sysid)
    if pos is None:
        return False, None
    distance_m = math.dist(pos.xy_m, goal_xy_m)
    return distance_m <= radius_m, distance_m
