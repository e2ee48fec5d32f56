"""Pictures, drawn with matplotlib's Agg backend into PNG files.

All plotting of the project lives here, and only command-line code imports this module (it
pulls in matplotlib, which the autopilot itself never needs). Figures are built on
``matplotlib.figure.Figure`` with an Agg canvas, not on ``pyplot``: no global state, no GUI
backend, safe in any process.

Axes are the local frame: x east, y north, metres from the scenario's origin, equal aspect.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from autopilot.navigation.chart import Chart
from autopilot.navigation.planner import PlanFields, Route

#: land black, water white (the chart convention, as in the paper's figure 11)
CHART_CMAP = ListedColormap(["white", "black"])
ROUTE_STYLE = {
    "fms": {"color": "tab:red", "linestyle": "-", "linewidth": 2.0},
    "fmm": {"color": "tab:blue", "linestyle": "--", "linewidth": 1.6},
    "direct": {"color": "tab:green", "linestyle": ":", "linewidth": 1.6},
}


def new_figure(*, width_in: float, height_in: float, dpi: int = 120) -> Figure:
    """A figure with an Agg canvas attached (so ``savefig`` works without pyplot)."""
    fig = Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def draw_chart(ax: Axes, chart: Chart, *, land_alpha: float = 1.0) -> None:
    """The chart's land in black on white, in local metres, equal aspect."""
    ax.imshow(chart.land.astype(np.uint8), origin="lower", extent=chart.extent_xy_m,
              cmap=CHART_CMAP, vmin=0, vmax=1, alpha=land_alpha, interpolation="nearest")
    _frame_axes(ax, chart)


def draw_route(ax: Axes, route: Route, *, label: str | None = None, dense: bool = False) -> None:
    """A route's waypoint polyline (and its dense descent path, thin, if ``dense``)."""
    style = ROUTE_STYLE.get(route.method, {"color": "tab:purple", "linestyle": "-", "linewidth": 1.6})
    if dense:
        ax.plot(route.dense_xy_m[:, 0], route.dense_xy_m[:, 1], color=style["color"], linewidth=0.6, alpha=0.6)
    wp = route.waypoints_xy_m
    ax.plot(wp[:, 0], wp[:, 1], label=label, **style)
    ax.plot(wp[1:-1, 0], wp[1:-1, 1], "o", color=style["color"], markersize=2.5)


def draw_start_goal(ax: Axes, start_xy_m, waypoints_xy_m: Sequence) -> None:
    """Start as a black dot, mission waypoints as red rings, the final goal as a red dot (the
    paper's marking)."""
    wps = np.asarray(waypoints_xy_m, dtype=float).reshape(-1, 2)
    ax.plot(start_xy_m[0], start_xy_m[1], "o", color="black", markeredgecolor="white", markersize=8, zorder=5)
    if len(wps) > 1:
        ax.plot(wps[:-1, 0], wps[:-1, 1], "o", markerfacecolor="none", markeredgecolor="red",
                markersize=8, markeredgewidth=1.5, zorder=5)
    ax.plot(wps[-1, 0], wps[-1, 1], "o", color="red", markeredgecolor="white", markersize=8, zorder=5)


def draw_obstacles(ax: Axes, obstacles_xy_m: Sequence, radii_m: Sequence, *, label: str | None = None) -> None:
    """Point obstacles as crosses (the paper's marking) ringed by their collision radius."""
    pts = np.asarray(obstacles_xy_m, dtype=float).reshape(-1, 2)
    if not len(pts):
        return
    for (x, y), r in zip(pts, radii_m):
        ax.add_patch(Circle((x, y), r, fill=False, edgecolor="tab:orange", linewidth=0.8))
    ax.plot(pts[:, 0], pts[:, 1], "x", color="tab:orange", markersize=6, markeredgewidth=1.5, label=label)


def plan_picture(
    path: Path,
    *,
    chart: Chart,
    start_xy_m,
    waypoints_xy_m: Sequence,
    fmm_fields: PlanFields,
    fms_fields: PlanFields,
    routes: Mapping[str, Route],
    title: str,
    obstacles_xy_m: Sequence = (),
    obstacle_radii_m: Sequence = (),
) -> Path:
    """The paper's figures 11-15 in one PNG: (a) the chart with start and goal (fig. 11); (b) the
    FMM arrival-time field with contours and the FMM route (figs. 12-13); (c) the FMS speed map
    W (fig. 14); (d) the FMS arrival-time field over W with the FMS route, the FMM route dashed
    for comparison (fig. 15). ``routes`` maps a method to its route; the fields are those of
    the final goal. Point obstacles, which the planner does not know (only the vessels'
    sensors find them), are drawn on the chart as crosses. Returns ``path``."""
    fig = new_figure(width_in=13.0, height_in=11.5)
    axes = fig.subplots(2, 2)
    (ax_chart, ax_fmm), (ax_w, ax_fms) = axes

    draw_chart(ax_chart, chart)
    for method, route in routes.items():
        draw_route(ax_chart, route, label=_route_label(method, route))
    draw_obstacles(ax_chart, obstacles_xy_m, obstacle_radii_m, label="obstacles (sensed, not planned for)")
    draw_start_goal(ax_chart, start_xy_m, waypoints_xy_m)
    ax_chart.set_title("(a) chart: land black (fig. 11), routes")
    ax_chart.legend(loc="upper left", fontsize=8, framealpha=0.9)

    _arrival_panel(fig, ax_fmm, chart, fmm_fields)
    if "fmm" in routes:
        draw_route(ax_fmm, routes["fmm"], dense=True)
    draw_start_goal(ax_fmm, start_xy_m, waypoints_xy_m)
    last_leg = " (last leg)" if len(np.asarray(waypoints_xy_m).reshape(-1, 2)) > 1 else ""
    ax_fmm.set_title(f"(b) FMM: arrival time from the goal{last_leg}, W = 1 on water (figs. 12-13)")

    im = ax_w.imshow(np.ma.masked_where(chart.land, fms_fields.speed_map), origin="lower",
                     extent=chart.extent_xy_m, cmap=_cmap("viridis"), vmin=0.0, vmax=1.0,
                     interpolation="nearest")
    fig.colorbar(im, ax=ax_w, shrink=0.85, label="speed map W = min(d / d_sat, 1)")
    if "fms" in routes:
        draw_route(ax_w, routes["fms"])
    draw_start_goal(ax_w, start_xy_m, waypoints_xy_m)
    ax_w.set_title(f"(c) FMS speed map W, d_sat = {fms_fields.safety_distance_m:g} m (fig. 14)")
    _frame_axes(ax_w, chart)

    _arrival_panel(fig, ax_fms, chart, fms_fields)
    for method in ("fmm", "fms"):
        if method in routes:
            draw_route(ax_fms, routes[method], label=_route_label(method, routes[method]), dense=method == "fms")
    draw_start_goal(ax_fms, start_xy_m, waypoints_xy_m)
    ax_fms.set_title(f"(d) FMS: arrival time over W{last_leg} and the FMS route (fig. 15)")
    ax_fms.legend(loc="upper left", fontsize=8, framealpha=0.9)

    fig.suptitle(title, fontsize=13)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _route_label(method: str, route: Route) -> str:
    clearance = "no land" if not np.isfinite(route.min_clearance_m) else f"min clearance {route.min_clearance_m:.0f} m"
    return f"{method.upper()}: {route.length_m / 1000.0:.2f} km, {clearance}, {len(route.waypoints_xy_m)} waypoints"


def _arrival_panel(fig: Figure, ax: Axes, chart: Chart, fields: PlanFields) -> None:
    """The arrival-time field T (land and unreached water black) with labelled contours."""
    arrival = np.ma.masked_invalid(fields.arrival_time_s)
    im = ax.imshow(arrival, origin="lower", extent=chart.extent_xy_m, cmap=_cmap("magma_r"),
                   interpolation="nearest")
    fig.colorbar(im, ax=ax, shrink=0.85, label="arrival time T (s at a top speed of 1 m/s)")
    if arrival.count() > 1 and float(arrival.max()) > float(arrival.min()):
        ys, xs = chart.cell_centres_m()
        cs = ax.contour(xs.ravel(), ys.ravel(), arrival, levels=12, colors="white", linewidths=0.6, alpha=0.8)
        ax.clabel(cs, fontsize=6, fmt="%.0f")
    _frame_axes(ax, chart)


def _cmap(name: str):
    """A copy of a named colormap that draws masked cells (land, unreached water) black."""
    return matplotlib.colormaps[name].with_extremes(bad="black")


def _frame_axes(ax: Axes, chart: Chart) -> None:
    x_min, x_max, y_min, y_max = chart.extent_xy_m
    ax.set_xlim(x_min, x_max)
    ax.set_ylim(y_min, y_max)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.tick_params(labelsize=8)
