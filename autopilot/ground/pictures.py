"""A run's two pictures (README "Running a fleet"), from trajectory.csv's tracks, the scenario and
metrics.json's events: ``trajectory.png`` (the tracks over the chart, and the formation's shape
along the leader's track) and ``formation-error.png`` (each follower's slot error over time).

**The formation's shape** (issue 13): trajectory.csv's ``formation_scale`` and
``formation_column`` (the shape the simulator overheard the leader command) colour the leader's
track by scale wherever the shape is not the open-water V, with the stretches in column (column
blend 1) drawn over it as a thick dashed line and the blend between V and column dotted; the
leader's FORM events (metrics.json's ``formation_changes``) are marked and labelled where the
leader was at the time. formation-error.png marks the same events with vertical lines. A run
whose shape never changes (open water) gives the pictures it gave before the shapes existed.

matplotlib (the Agg backend) is imported only inside the drawing functions: this is a picture
module, the metrics (:mod:`autopilot.ground.report`) never need it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from autopilot.scenario import Scenario

if TYPE_CHECKING:
    from autopilot.ground.report import Episode, Track

#: The colour map of the leader's track by formation scale, and its lower end
SCALE_CMAP = "viridis"
SCALE_MIN = 0.2


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def change_label(change: Mapping[str, Any]) -> str:
    """A FORM event's words on a picture: ``"scale 0.60"``, ``"column"`` or ``"V"``."""
    if change.get("shape") == "scaled" and change.get("scale") is not None:
        return f"scale {float(change['scale']):.2f}"
    return str(change.get("shape"))


def shape_varies(track: Track) -> bool:
    """Whether the track's recorded shape ever differs from the open-water V (scale 1, column 0)."""
    scale, column = track.formation_scale, track.formation_column
    if scale is None or column is None:
        return False
    return bool(np.any(np.nan_to_num(scale, nan=1.0) < 1.0) or np.any(np.nan_to_num(column, nan=0.0) > 0.0))


def draw_trajectory(
    path: Path, *, scenario: Scenario, tracks: Mapping[int, Track], virtual_obstacles_xy_m: Sequence[Sequence[float]] = (),
    formation_changes: Sequence[Mapping[str, Any]] = (),
) -> None:
    """The trajectories over the chart (land dark), the obstacles as crosses with their collision
    radii, the leader's goals, virtual obstacles as red crosses (the paper's figures 17, 21, 27);
    the formation's shape along the leader's track and its FORM events (see the module's
    docstring)."""
    plt = _pyplot()
    from matplotlib.patches import Circle

    chart = scenario.chart
    x0, x1, y0, y1 = chart.extent_xy_m
    pts = np.concatenate([np.asarray(scenario.mission.waypoints_xy_m, dtype=float).reshape(-1, 2)]
                         + [t.xy_m for t in tracks.values() if len(t.t_s)]
                         + [np.asarray([o.xy_m for o in scenario.obstacles], dtype=float).reshape(-1, 2)])
    margin = max(300.0, 0.08 * float(np.ptp(pts, axis=0).max()))
    xlim = (max(x0, pts[:, 0].min() - margin), min(x1, pts[:, 0].max() + margin))
    ylim = (max(y0, pts[:, 1].min() - margin), min(y1, pts[:, 1].max() + margin))
    # the figure takes the map's aspect (a strait 10 km long and 2 km wide is not a square), the
    # legend goes beside it, so that neither hides a track
    aspect = (ylim[1] - ylim[0]) / max(xlim[1] - xlim[0], 1.0)
    map_w_in = 8.0 if aspect <= 1.0 else max(8.0 / aspect, 4.0)
    map_h_in = min(max(map_w_in * aspect, 2.5), 9.0)
    fig, ax = plt.subplots(figsize=(map_w_in + 2.6, map_h_in + 1.6), dpi=110)
    try:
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
        for k, (sysid, track) in enumerate(sorted(tracks.items())):
            if not len(track.t_s):
                continue
            color = "black" if sysid == leader else colors((k % 9) + 1)
            label = f"leader {sysid}" if sysid == leader else f"follower {sysid}"
            ax.plot(track.xy_m[:, 0], track.xy_m[:, 1], color=color, linewidth=1.6 if sysid == leader else 1.1,
                    label=label)
            if sysid == leader and shape_varies(track):
                _draw_shape_along(fig, ax, track)
            if sysid == leader:
                _mark_changes(ax, track, formation_changes)
            ax.plot(*track.xy_m[0], marker="o", color=color, markersize=6)
            ax.plot(*track.xy_m[-1], marker="s", color=color, markersize=4)
        wps = np.asarray(scenario.mission.waypoints_xy_m)
        ax.plot(wps[:, 0], wps[:, 1], marker="*", color="gold", markeredgecolor="black", markersize=13,
                linestyle="none", label="goal")
        if len(virtual_obstacles_xy_m):
            v = np.asarray(virtual_obstacles_xy_m, dtype=float).reshape(-1, 2)
            ax.plot(v[:, 0], v[:, 1], marker="x", color="red", markersize=9, markeredgewidth=2, linestyle="none",
                    label="virtual obstacle")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(f"{scenario.name}: trajectories")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def draw_formation_error(
    path: Path, *, scenario: Scenario, tracks: Mapping[int, Track], episodes: Sequence[Episode] = (),
    converged_s: float | None = None, formation_changes: Sequence[Mapping[str, Any]] = (),
) -> None:
    """Each follower's slot error over time in minutes (to its slot of the moment: scaled, or in
    column), the tolerance, the avoidance episodes shaded (the paper's figures 18, 22, 28), the
    leader's FORM events as labelled vertical lines."""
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
        for k, change in enumerate(c for c in formation_changes if c.get("t_s") is not None):
            t_min = float(change["t_s"]) / 60.0
            ax.axvline(t_min, color="tab:purple", linestyle="-.", linewidth=0.8,
                       label="formation change (FORM)" if k == 0 else None)
            ax.text(t_min, 0.98, f" {change_label(change)}", transform=ax.get_xaxis_transform(), rotation=90,
                    va="top", ha="right", fontsize=7, color="tab:purple")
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




def _draw_shape_along(fig, ax, track: Track) -> None:
    """The leader's track coloured by formation scale, the column thick and dashed over it, the
    blend between V and column dotted."""
    from matplotlib.collections import LineCollection

    xy = track.xy_m
    if len(xy) < 2:
        return
    segments = np.stack((xy[:-1], xy[1:]), axis=1)
    scale = np.nan_to_num(track.formation_scale[:-1], nan=1.0)
    column = np.nan_to_num(track.formation_column[:-1], nan=0.0)
    lines = LineCollection(segments, cmap=SCALE_CMAP, linewidths=4.0, alpha=0.85, zorder=3)
    lines.set_array(scale)
    lines.set_clim(SCALE_MIN, 1.0)
    ax.add_collection(lines)
    fig.colorbar(lines, ax=ax, orientation="horizontal", location="bottom", fraction=0.05, pad=0.2, aspect=40,
                 label="formation scale (leader's track)")
    for mask, style, label in ((column >= 1.0, "--", "in column"), ((column > 0.0) & (column < 1.0), ":",
                                                                       "V to column")):
        if mask.any():
            ax.add_collection(LineCollection(segments[mask], colors="black", linewidths=2.2, linestyles=style,
                                             zorder=4, label=label))


def _mark_changes(ax, track: Track, formation_changes: Sequence[Mapping[str, Any]]) -> None:
    """Each FORM event where the leader was at its time (interpolated on its track), labelled."""
    first = True
    shapes = [c.get("shape") for c in formation_changes]
    for k, change in enumerate(formation_changes):
        t = change.get("t_s")
        if t is None or not len(track.t_s):
            continue
        x = float(np.interp(t, track.t_s, track.xy_m[:, 0]))
        y = float(np.interp(t, track.t_s, track.xy_m[:, 1]))
        ax.plot(x, y, marker="D", color="tab:purple", markersize=6, linestyle="none", zorder=5,
                label="formation change (FORM)" if first else None)
        # a run of scaled steps (0.9, 0.8 ... 0.5) is labelled at its ends only: the tenths between
        # are markers, their words would overlap along the track
        inner = (shapes[k] == "scaled" and 0 < k < len(shapes) - 1
                 and shapes[k - 1] == "scaled" and shapes[k + 1] == "scaled")
        if not inner:
            ax.annotate(change_label(change), (x, y), xytext=(6, 6), textcoords="offset points", fontsize=7,
                        color="tab:purple", zorder=5)
        first = False
