"""Safe water for the formation's slots (issue 13): the nearest point at least a clearance from
land on the chart and from the edges of found obstacles.

A slot is a fixed offset about the leader, so at a headland, in a narrows or beside an obstacle
it may fall on land or too close to it. :func:`safe_slot_xy_m` moves it to the nearest safe
point, and leaves a slot that is already safe where it is.

**The chart part** (:class:`SafeWater`, one per chart and clearance ``D``, computed on first
use and then held by its owner: a follower, the ground truth). A cell is *safe* when its centre
is at least ``D`` from land as the route planner measures it, ``EDT - c/2`` (the chart's
centre-to-centre distance field less half a cell ``c``, i.e. to the land cell's face); the
exact clearance of a safe centre (:meth:`autopilot.navigation.chart.Chart.clearance_m`, to
the nearest land square) is then at least ``D - (sqrt(2) - 1) c / 2``. The nearest safe cell
of every cell is one Euclidean distance transform of the unsafe mask with ``return_indices``
(scipy.ndimage.distance_transform_edt). A point is moved only when its exact clearance is
below ``D``. A point on water first goes straight out from the land nearest it, to ``D`` from
that land's edge (the nearest point of the land cell nearest its cell, ``q``:
``p' = q + D (p - q) / |p - q|``), which along a coast is the nearest safe point and moves
smoothly with ``p``; when other land is nearer than ``D`` to that point (a bay, a narrows) or
``p`` is on land, it goes to the centre of the safe cell nearest its own cell, so it moves at
most about a cell farther than the true nearest safe point.

**Found obstacles** are discs (centre, radius): a point closer than ``radius + D`` to a centre
is pushed radially out to ``radius + D`` (a point on the centre goes east), then re-checked on
the chart; the two are alternated a few times (:data:`PROJECTION_ROUNDS`) and the chart, which
is what grounds a hull, has the last word.

Off the chart nothing is known and nothing is moved (the chart's convention: off the chart
is not land). A chart without land is all safe water: nothing to compute.

Local frame, x east, y north, metres.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from autopilot.navigation.chart import Chart

#: Disc push-outs and chart projections alternated at most this many times.
PROJECTION_ROUNDS = 4
_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class SafeWater:
    """The safe water of ``chart`` at ``clearance_m`` (metres from land, >= 0); the nearest-safe
    -cell table is computed on first use (:attr:`nearest_safe_cell`) and kept by this object."""

    chart: Chart
    clearance_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.clearance_m) and self.clearance_m >= 0.0):
            raise ValueError(f"clearance_m must be >= 0 and finite, got {self.clearance_m!r}")

    @functools.cached_property
    def safe_cells(self) -> np.ndarray:
        """``[iy, ix]`` True where the cell centre is at least ``clearance_m`` from land
        (``EDT - c/2 >= D``, see the module's docstring). Read-only."""
        chart = self.chart
        safe = chart.distance_to_land_m - 0.5 * chart.cell_m >= self.clearance_m
        safe.setflags(write=False)
        return safe

    @functools.cached_property
    def nearest_safe_cell(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(iy, ix)`` arrays ``[iy, ix]``: the safe cell nearest each cell (itself if safe);
        None when no cell of the chart is safe."""
        safe = self.safe_cells
        if not safe.any():
            return None
        from scipy import ndimage  # here, not at import (as the chart's distance field)

        _, (iy, ix) = ndimage.distance_transform_edt(~safe, return_distances=True, return_indices=True)
        iy.setflags(write=False)
        ix.setflags(write=False)
        return iy, ix

    @functools.cached_property
    def nearest_land_cell(self) -> tuple[np.ndarray, np.ndarray]:
        """``(iy, ix)`` arrays ``[iy, ix]``: the land cell nearest each cell (itself on land);
        the chart has land (:meth:`chart_safe_xy_m` asks only then)."""
        from scipy import ndimage

        _, (iy, ix) = ndimage.distance_transform_edt(~self.chart.land, return_distances=True, return_indices=True)
        iy.setflags(write=False)
        ix.setflags(write=False)
        return iy, ix

    def nearest_land_xy_m(self, xy_m: ArrayLike) -> np.ndarray | None:
        """The point of the land cell nearest the point's cell that is nearest the point (the
        nearest land, give or take a cell's step on a curved coast), local metres; None off the
        chart or on a chart without land."""
        chart = self.chart
        p = np.asarray(xy_m, dtype=float).reshape(2)
        if not chart.land.any() or not chart.contains((p[0], p[1])):
            return None
        iy, ix = chart.cell_of((p[0], p[1]))
        ly, lx = (int(a[iy, ix]) for a in self.nearest_land_cell)
        cx, cy = chart.centre_of(ly, lx)
        half = 0.5 * chart.cell_m
        return np.array([min(max(p[0], cx - half), cx + half), min(max(p[1], cy - half), cy + half)])

    def _straight_out_xy_m(self, p: np.ndarray, iy: int, ix: int) -> np.ndarray | None:
        """``p`` moved straight out from the land nearest it to ``clearance_m`` from its edge, if
        that point is safe (see the module's docstring); None if not, or ``p`` is on land."""
        chart = self.chart
        if chart.land[iy, ix]:
            return None
        q = self.nearest_land_xy_m(p)
        away = p - q
        norm = float(np.hypot(*away))
        if norm <= 0.0:
            return None
        # a hair beyond, so that rounding does not leave it a hair short
        out = q + (self.clearance_m + 1e-6 * chart.cell_m) / norm * away
        if not chart.contains((out[0], out[1])) or float(chart.clearance_m(out[None, :])[0]) < self.clearance_m:
            return None
        return out

    def chart_safe_xy_m(self, xy_m: ArrayLike) -> tuple[np.ndarray, bool]:
        """The chart part of :func:`safe_slot_xy_m`: ``(point, moved)``, local metres."""
        p = np.asarray(xy_m, dtype=float).reshape(2)
        chart = self.chart
        if not chart.land.any() or not chart.contains((p[0], p[1])):
            return p, False
        iy, ix = chart.cell_of((p[0], p[1]))
        # anywhere in a cell whose centre is this far from land centres is clear (a cell diagonal
        # for where in the cell the point is): no exact measure needed, the usual open-water case
        if chart.distance_to_land_m[iy, ix] - _SQRT2 * chart.cell_m >= self.clearance_m:
            return p, False
        if float(chart.clearance_m(p[None, :])[0]) >= self.clearance_m:
            return p, False
        out = self._straight_out_xy_m(p, iy, ix)
        if out is not None:
            return out, True
        nearest = self.nearest_safe_cell
        if nearest is None:  # nowhere is safe: the farthest from land there is
            jy, jx = np.unravel_index(int(np.argmax(chart.distance_to_land_m)), chart.shape)
        else:
            jy, jx = int(nearest[0][iy, ix]), int(nearest[1][iy, ix])
        return np.array(chart.centre_of(int(jy), int(jx))), True


def pushed_out_of_discs_xy_m(xy_m: ArrayLike, *, discs_xy_m: ArrayLike, discs_radius_m: Sequence[float] | ArrayLike,
                             clearance_m: float) -> tuple[np.ndarray, bool]:
    """The point pushed radially out of every disc it is within ``radius + clearance_m`` of, to
    that distance from the centre (a point on a centre goes east); discs in the order given.
    Returns ``(point, moved)``, local metres."""
    p = np.asarray(xy_m, dtype=float).reshape(2).copy()
    centres = np.asarray(discs_xy_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(discs_radius_m, dtype=float).reshape(-1)
    if len(centres) != len(radii):
        raise ValueError(f"{len(centres)} disc centres but {len(radii)} radii")
    moved = False
    for centre, radius in zip(centres, radii):
        keep_m = radius + clearance_m
        away = p - centre
        dist = float(np.hypot(*away))
        if dist < keep_m:
            unit = away / dist if dist > 0.0 else np.array([1.0, 0.0])
            p = centre + keep_m * unit
            moved = True
    return p, moved


def safe_slot_xy_m(safe: SafeWater, xy_m: ArrayLike, *, discs_xy_m: ArrayLike = (),
                   discs_radius_m: Sequence[float] | ArrayLike = ()) -> tuple[np.ndarray, bool]:
    """The nearest point to ``xy_m`` at least ``safe.clearance_m`` from land and from the edge
    of every disc (found obstacles: centres N x 2, radii N), local metres; ``moved`` False when
    the point was safe already (then it is returned unchanged). See the module's docstring for
    the method and its tolerance (about a cell)."""
    p = np.asarray(xy_m, dtype=float).reshape(2)
    moved = False
    has_discs = len(np.asarray(discs_radius_m, dtype=float).reshape(-1)) > 0
    for _ in range(PROJECTION_ROUNDS):
        changed = False
        if has_discs:
            p, pushed = pushed_out_of_discs_xy_m(p, discs_xy_m=discs_xy_m, discs_radius_m=discs_radius_m,
                                                 clearance_m=safe.clearance_m)
            changed |= pushed
        p, projected = safe.chart_safe_xy_m(p)
        changed |= projected
        moved |= changed
        if not changed or not has_discs:
            break
    return p, moved
