"""The run's figures from the simulator's ground truth (trajectory.csv's tracks, the scenario's
obstacles and chart) for ``metrics.json``: the least separation and clearance, what caused each
avoidance episode, and the RMS slot error once in formation (issue 12).

**Least separation** (:func:`min_vessel_separation_m`): centre to centre between two vessels at
a common sample time. **Least clearance** (:func:`min_obstacle_clearance_m`): from a sampled
position to an obstacle's edge or to land.

**The cause of an episode** (:func:`episode_cause`): at the episode's start, the follower's
position in trajectory.csv (interpolated between its samples) and every thing within the range
sensor's reach (``sensing.range_m`` plus :data:`RANGE_SLACK_M`, for the sampling) by the distance
a range sensor measures, to the nearest edge:

- a **fleet-mate**: another vessel's position at the same time (interpolated), distance centre
  to centre less :data:`HULL_RADIUS_M`;
- an **obstacle**: ``|p - centre| - collision_radius_m`` of the scenario's obstacles;
- **land**: the chart's clearance (:meth:`autopilot.navigation.chart.Chart.clearance_m`).

The cause is the one of these whose distance is nearest to the clearance the follower reported
when it entered (``AVOID enter ... obstacle <m> m``: what its own sensor showed it), else (no
clearance reported) the nearest: ``"fleet_mate"``, ``"obstacle"`` or ``"land"``; ``"none"`` if
nothing is in range. A fleet-mate is the cause only when no obstacle or land matches within
:data:`CAUSE_TIE_M` of it (a tie is not evidence of a fleet-mate taken for an obstacle). Matching the reported clearance matters in a V: the fleet-mates 200 m
apart are 192.5 m from a follower's hull to theirs, inside the 200 m range, and an obstacle that
comes into range at 199 m is then not the nearest thing but is what the follower saw. An episode
caused by a fleet-mate is a follower that took a fleet-mate's hull for an unknown obstacle:
``avoidance_fleet_mate`` in metrics.json counts them (it should be 0: the lookout masks
fleet-mates).

**formation_rms_error_m** (:func:`formation_rms_error_m`): from the formation's convergence t0
(metrics.json's ``formation_converged_s``: the first time after which every follower stays
within ``formation.tolerance_m`` of its slot, outside its own avoidance episodes, until the end)

    rms = sqrt( mean over followers' samples with t >= t0, outside their episodes, of e^2 )

with e the slot error of trajectory.csv (the simulator's ground truth): how tightly the formed
formation holds its slots. None if it never converged (or there is no follower, or no sample
to average). The returns to the slots after an avoidance episode are not formation keeping:
they are before t0 when they leave the tolerance.

**Least land clearance** (:func:`min_land_clearance_m`, metrics.json's ``min_land_clearance_m``
when sim-summary.json lacks it): from a sampled hull's edge to land, ``Chart.clearance_m(p) -
HULL_RADIUS_M``, clamped at 0 (aground); inf on a chart without land (null in metrics.json).

**formation_in_tolerance_fraction** (:func:`formation_in_tolerance`, issue 13): from the first
convergence t1, the first sample time at which every follower is within ``formation.tolerance_m``
of its slot of the moment (trajectory.csv's slot error: to the scaled or column slot) or excused
by its own avoidance episode, each follower's

    fraction_i = #(samples t >= t1 outside its episodes, within tolerance) / #(samples t >= t1 outside its episodes)

and the metric is the least over the followers (``formation_in_tolerance_by_sysid`` has each);
None if never converged, or no follower. Unlike ``formation_converged_s`` (which asks the
formation to stay until the end), this measures how much of the mission after it first formed
the formation was kept, re-forming included. A follower all of whose samples after t1 are
inside episodes has no fraction (None) and is left out of the least.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from autopilot.scenario import Scenario

if TYPE_CHECKING:
    from autopilot.ground.report import Episode, Track

#: A vessel's hull radius for the sensor's distance to a fleet-mate's edge, m (the simulator's
#: hull collision circle, half of its 15 m length).
HULL_RADIUS_M = 7.5
#: Added to the sensing range when looking for an episode's cause, m: trajectory.csv is sampled
#: every second, the sensor's sectors are 5 degrees wide.
RANGE_SLACK_M = 20.0
#: An obstacle (or land) that matches the follower's reported clearance within this of the best
#: matching fleet-mate is the cause, m: two things that far apart cannot be told from one another
#: by the 1-s samples of trajectory.csv and a clearance reported in whole metres, and a fleet-mate
#: is counted only when it alone explains the episode (seen: an obstacle edge and a fleet-mate's
#: hull both 199.2 m from a follower when its obstacle 1 came into range, at the time and place
#: it comes into range in every run).
CAUSE_TIE_M = 2.0
#: The causes an episode may have.
CAUSES = ("fleet_mate", "obstacle", "land", "none")


def _xy_at(track: Track, time_s: float) -> np.ndarray:
    """The track's position at ``time_s``, interpolated (held before its first and after its last sample)."""
    return np.array([np.interp(time_s, track.t_s, track.xy_m[:, 0]), np.interp(time_s, track.t_s, track.xy_m[:, 1])])


def _obstacle_edges_m(scenario: Scenario, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For positions (N x 2): the distance to the nearest obstacle's edge (inf without any) and
    the chart's clearance (land), m."""
    obstacle = np.full(len(xy_m), math.inf)
    for o in scenario.obstacles:
        obstacle = np.minimum(obstacle, np.hypot(*(xy_m - np.asarray(o.xy_m)).T) - o.collision_radius_m)
    return obstacle, np.asarray(scenario.chart.clearance_m(xy_m), dtype=float)


def min_vessel_separation_m(tracks: Mapping[int, Track]) -> float:
    """Least centre-to-centre distance between two vessels at a common sample time, m (inf: fewer than two)."""
    best = math.inf
    ids = sorted(tracks)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = tracks[a], tracks[b]
            common, ia, ib = np.intersect1d(ta.t_s, tb.t_s, return_indices=True)
            if len(common):
                best = min(best, float(np.hypot(*(ta.xy_m[ia] - tb.xy_m[ib]).T).min()))
    return best


def min_obstacle_clearance_m(scenario: Scenario, tracks: Mapping[int, Track]) -> float:
    """Least distance from a sampled vessel position to an obstacle's edge or to land, m."""
    best = math.inf
    for track in tracks.values():
        if len(track.t_s):
            obstacle, land = _obstacle_edges_m(scenario, track.xy_m)
            best = min(best, float(obstacle.min()), float(land.min()))
    return best


def min_land_clearance_m(scenario: Scenario, tracks: Mapping[int, Track]) -> float:
    """Least distance from a sampled hull's edge to land, m, clamped at 0 (inf: no land on the chart)."""
    best = math.inf
    if not scenario.chart.land.any():
        return best
    for track in tracks.values():
        if len(track.t_s):
            best = min(best, float(np.asarray(scenario.chart.clearance_m(track.xy_m)).min()) - HULL_RADIUS_M)
    return max(best, 0.0)


def episode_cause(*, scenario: Scenario, tracks: Mapping[int, Track], sysid: int, start_s: float,
                  clearance_m: float | None = None) -> str:
    """What the follower ``sysid`` avoided when its episode began at ``start_s``, having reported
    ``clearance_m`` (see the module's docstring)."""
    own = tracks.get(sysid)
    if own is None or not len(own.t_s):
        return "none"
    xy = _xy_at(own, start_s)
    obstacle, land = _obstacle_edges_m(scenario, xy.reshape(1, 2))
    candidates = [("obstacle", float(obstacle[0])), ("land", float(land[0]))]
    candidates += [("fleet_mate", float(np.hypot(*(_xy_at(t, start_s) - xy))) - HULL_RADIUS_M)
                   for s, t in sorted(tracks.items()) if s != sysid and len(t.t_s)]
    in_range = [(c, d) for c, d in candidates if d <= scenario.sensing.range_m + RANGE_SLACK_M]
    if not in_range:
        return "none"
    target = 0.0 if clearance_m is None else clearance_m
    cause, best_m = min(in_range, key=lambda cd: abs(cd[1] - target))
    if cause == "fleet_mate":  # only when a fleet-mate alone explains what the follower saw
        others = [abs(d - target) for c, d in in_range if c != "fleet_mate"]
        if others and min(others) <= abs(best_m - target) + CAUSE_TIE_M:
            return min((cd for cd in in_range if cd[0] != "fleet_mate"), key=lambda cd: abs(cd[1] - target))[0]
    return cause


def _excused(t_s: np.ndarray, sysid: int, episodes: Sequence[Episode]) -> np.ndarray:
    out = np.zeros(len(t_s), dtype=bool)
    for ep in episodes:
        if ep.sysid == sysid:
            out |= (t_s >= ep.start_s) & (t_s <= ep.end_s)
    return out


def formation_rms_error_m(tracks: Mapping[int, Track], *, followers: Sequence[int], converged_s: float | None,
                          episodes: Sequence[Episode]) -> float | None:
    """The followers' RMS slot error from ``converged_s`` (metrics.json's
    ``formation_converged_s``) on, outside their own episodes, m (see the module's docstring);
    None if never converged (or no sample to average)."""
    if converged_s is None or not followers:
        return None
    squares = []
    for sysid in followers:
        track = tracks[sysid]
        keep = (track.t_s >= converged_s) & ~_excused(track.t_s, sysid, episodes) & np.isfinite(track.slot_error_m)
        squares.append(track.slot_error_m[keep] ** 2)
    samples = np.concatenate(squares)
    return float(math.sqrt(samples.mean())) if len(samples) else None


@dataclass(frozen=True, kw_only=True)
class InTolerance:
    """:func:`formation_in_tolerance`'s answer: the least fraction over the followers (None if
    never converged), each follower's (None: no sample to count), and the first convergence t1 (s)."""

    fraction: float | None = None
    by_sysid: Mapping[int, float | None] = field(default_factory=dict)
    since_s: float | None = None


def formation_in_tolerance(tracks: Mapping[int, Track], *, followers: Sequence[int], tolerance_m: float,
                           episodes: Sequence[Episode]) -> InTolerance:
    """The fraction of the time after the first convergence that each follower kept its slot
    within ``tolerance_m``, outside its own episodes (see the module's docstring). A sample with
    no slot error (NaN) is out of tolerance; t1 is looked for at the sample times all followers share."""
    if not followers or any(s not in tracks or not len(tracks[s].t_s) for s in followers):
        return InTolerance()
    within, counted = {}, {}
    for sysid in followers:
        track = tracks[sysid]
        within[sysid] = track.slot_error_m <= tolerance_m  # NaN compares False: out
        counted[sysid] = ~_excused(track.t_s, sysid, episodes)
    common = tracks[followers[0]].t_s
    for sysid in followers[1:]:
        common = np.intersect1d(common, tracks[sysid].t_s)
    ok = np.ones(len(common), dtype=bool)
    for sysid in followers:
        at = np.searchsorted(tracks[sysid].t_s, common)
        ok &= within[sysid][at] | ~counted[sysid][at]
    if not ok.any():
        return InTolerance()
    since_s = float(common[np.argmax(ok)])
    by_sysid: dict[int, float | None] = {}
    for sysid in followers:
        keep = (tracks[sysid].t_s >= since_s) & counted[sysid]
        by_sysid[sysid] = float(within[sysid][keep].mean()) if keep.any() else None
    fractions = [f for f in by_sysid.values() if f is not None]
    return InTolerance(fraction=min(fractions) if fractions else None, by_sysid=by_sysid, since_s=since_s)
