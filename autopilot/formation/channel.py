"""The free water either side of a route (issue 13): stations along the route, the clearance of
any point from land and found obstacles, and the free width to port and to starboard at each
station, measured along the route's normal. The leader's shape schedule
(:mod:`autopilot.formation.shape_schedule`) fits the formation into these widths.

- **Stations** (:func:`route_stations`): points every ``spacing_m`` of arc length ``sigma_m``
  along the route polyline, each with the course of its leg (radians clockwise from north).
- **Clearance** (:func:`clearance_m`): the distance from a point to the nearest land's edge,
  from the chart's distance field (:attr:`autopilot.navigation.chart.Chart.distance_to_land_m`,
  the distance between the centres of the point's cell and of the nearest land cell) less
  ``sqrt(2)`` cells: the point lies within half a diagonal of its cell's centre, and the land
  cell's square within half a diagonal of its own, so it never overstates (and understates by
  at most ``sqrt(2)`` cells, more than the grid's own error); 0 on land and off the chart (a hull off the chart is aground as far as the ground truth is
  concerned); found obstacles count as land discs, ``|p - c| - r``.
- **Free widths** (:func:`free_widths_m`): from each station along the normal, starboard unit
  ``(cos chi, -sin chi)`` and port the opposite, sampled every half cell ``h`` up to
  ``max_width_m``: the coast lies between the last sample on a water cell (outside every disc)
  and the first one not, and the width is their midpoint, ``(j_dry - 1/2) h``, within a
  quarter of a cell; ``max_width_m`` when the ray finds no land within it, 0 when the station
  itself is dry.

Local frame x east, y north, metres; pure functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.vectors import as_points
from autopilot.navigation.chart import Chart


@dataclass(frozen=True, kw_only=True, eq=False)
class RouteStations:
    """Stations along a route: arc length from its first point ``sigma_m`` (n,), position
    ``xy_m`` (n, 2) and the course of the leg there ``course_rad`` (n,), clockwise from north."""

    sigma_m: np.ndarray
    xy_m: np.ndarray
    course_rad: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.sigma_m[-1])


def route_stations(route_xy_m: ArrayLike, *, spacing_m: float) -> RouteStations:
    """Stations every ``spacing_m`` (at most; the route's length divided evenly) along the
    polyline ``route_xy_m`` (N x 2, N >= 1, local m); legs of zero length are skipped. A route
    of one point (or no length) is one station with course 0."""
    pts = as_points(route_xy_m, "route_xy_m")
    if len(pts) == 0:
        raise ValueError("a route needs at least one point")
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise ValueError(f"spacing_m must be positive, got {spacing_m!r}")
    legs = np.diff(pts, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    keep = lengths > 1e-9
    starts, legs, lengths = pts[:-1][keep], legs[keep], lengths[keep]
    if len(lengths) == 0:
        return RouteStations(sigma_m=np.zeros(1), xy_m=pts[:1].copy(), course_rad=np.zeros(1))
    cum = np.concatenate(([0.0], np.cumsum(lengths)))
    n = int(math.ceil(cum[-1] / spacing_m)) + 1
    sigma = np.linspace(0.0, cum[-1], n)
    k = np.clip(np.searchsorted(cum, sigma, side="right") - 1, 0, len(lengths) - 1)
    unit = legs / lengths[:, None]
    xy = starts[k] + (sigma - cum[k])[:, None] * unit[k]
    course = np.arctan2(unit[k, 0], unit[k, 1])
    return RouteStations(sigma_m=sigma, xy_m=xy, course_rad=course)


def clearance_m(chart: Chart, points_xy_m: ArrayLike, *, discs_xy_m: ArrayLike = (),
                discs_radius_m: ArrayLike = ()) -> np.ndarray:
    """Clearance of each point (any shape ... x 2, local m) from land and from the discs' edges,
    metres, shape ``...`` (see the module's docstring): 0 on land, off the chart or inside a disc."""
    pts = np.asarray(points_xy_m, dtype=float)
    shape = pts.shape[:-1]
    flat = pts.reshape(-1, 2)
    iy, ix, on = _cells(chart, flat)
    out = np.zeros(len(flat))
    out[on] = np.maximum(chart.distance_to_land_m[iy, ix] - math.sqrt(2.0) * chart.cell_m, 0.0)
    centres = np.asarray(discs_xy_m, dtype=float).reshape(-1, 2)
    radii = np.ravel(np.asarray(discs_radius_m, dtype=float))
    if len(centres) != len(radii):
        raise ValueError(f"{len(centres)} disc centres but {len(radii)} radii")
    for (cx, cy), r in zip(centres, radii):
        out = np.minimum(out, np.maximum(np.hypot(flat[:, 0] - cx, flat[:, 1] - cy) - r, 0.0))
    return out.reshape(shape)


def _cells(chart: Chart, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells (iy, ix) of the points (... x 2) on the chart, and the mask ``on`` of those
    points (the indices are of ``pts[on]``)."""
    ny, nx = chart.shape
    x0, y0 = chart.origin_xy_m
    ix = np.floor((pts[..., 0] - x0) / chart.cell_m)
    iy = np.floor((pts[..., 1] - y0) / chart.cell_m)
    on = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    return iy[on].astype(int), ix[on].astype(int), on


def _wet(chart: Chart, pts: np.ndarray, *, discs_xy_m: ArrayLike, discs_radius_m: ArrayLike) -> np.ndarray:
    """Whether each point (... x 2) is on a water cell of the chart and outside every disc."""
    iy, ix, on = _cells(chart, pts)
    wet = np.zeros(pts.shape[:-1], dtype=bool)
    wet[on] = ~chart.land[iy, ix]
    for (cx, cy), r in zip(np.asarray(discs_xy_m, dtype=float).reshape(-1, 2), np.ravel(discs_radius_m)):
        wet &= np.hypot(pts[..., 0] - cx, pts[..., 1] - cy) > r
    return wet


def free_widths_m(chart: Chart, stations: RouteStations, *, max_width_m: float,
                  discs_xy_m: ArrayLike = (), discs_radius_m: ArrayLike = ()) -> tuple[np.ndarray, np.ndarray]:
    """The free widths ``(port_m, starboard_m)`` (each (n,)) either side of the route at each
    station, along its normal, capped at ``max_width_m`` (see the module's docstring); 0 where
    the station itself is on land."""
    if not (math.isfinite(max_width_m) and max_width_m >= 0.0):
        raise ValueError(f"max_width_m must be finite and >= 0, got {max_width_m!r}")
    step_m = 0.5 * chart.cell_m
    offsets = np.arange(0.0, max_width_m + step_m, step_m)  # (J,)
    s, c = np.sin(stations.course_rad), np.cos(stations.course_rad)
    stbd = np.column_stack((c, -s))  # (n, 2)
    widths = []
    for side in (-1.0, 1.0):  # port, starboard
        pts = stations.xy_m[:, None, :] + side * offsets[None, :, None] * stbd[:, None, :]  # (n, J, 2)
        clear = clearance_m(chart, pts, discs_xy_m=discs_xy_m, discs_radius_m=discs_radius_m)  # (n, J)
        wet = _wet(chart, pts, discs_xy_m=discs_xy_m, discs_radius_m=discs_radius_m)  # (n, J)
        # the first dry sample (J when all wet): the coast lies between it and the one before
        first_dry = np.where(wet.all(axis=1), len(offsets), np.argmin(wet, axis=1))
        width = np.where(first_dry == 0, 0.0, (np.maximum(first_dry, 1) - 0.5) * step_m)
        widths.append(np.where(first_dry == len(offsets), max_width_m, np.minimum(width, max_width_m)))
    return widths[0], widths[1]


def interpolate_along(stations: RouteStations, values: Sequence[float] | np.ndarray, sigma_m: ArrayLike) -> np.ndarray:
    """``values`` given at the stations, at arc lengths ``sigma_m`` (any shape): the smaller of
    the two stations' values either side (conservative), clamped at the route's ends."""
    v = np.asarray(values, dtype=float)
    sig = np.clip(np.asarray(sigma_m, dtype=float), 0.0, stations.length_m)
    hi = np.clip(np.searchsorted(stations.sigma_m, sig, side="left"), 0, len(v) - 1)
    lo = np.clip(hi - 1, 0, len(v) - 1)
    return np.minimum(v[lo], v[hi])
