"""The planner's dense path reduced to waypoints (Douglas-Peucker on clearance rather than on
deviation): a shortcut between two dense points is kept if it crosses no land cell and its
clearance stays at least the least clearance of the dense stretch it replaces, less
``REDUCTION_TOLERANCE_CELLS``. Grid units as in :mod:`autopilot.navigation.planner`: cell
``[iy, ix]`` centred at ``(u, v) = (ix, iy)``; clearances in metres.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from autopilot.navigation.chart import Chart

#: A waypoint shortcut may lose at most this much clearance against the dense path, cells.
REDUCTION_TOLERANCE_CELLS = 0.1
#: Spacing of the clearance samples along a segment, cells.
CLEARANCE_SAMPLE_CELLS = 0.25

_SQRT2 = math.sqrt(2.0)


def _bilinear_field(field: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a cell-centre field ``[iy, ix]`` at grid points (N x 2), the
    border values held beyond the outermost cell centres."""
    return ndimage.map_coordinates(field, (uv[:, 1], uv[:, 0]), order=1, mode="nearest", prefilter=False)


def segment_on_water(land: np.ndarray, a_uv: np.ndarray, b_uv: np.ndarray) -> bool:
    """True if the segment a-b (grid units) passes through water cells only and touches no land
    cell, not even at a corner. Exact: every cell the segment enters is looked at."""
    ny, nx = land.shape
    a = np.asarray(a_uv, dtype=float) + 0.5  # cell edges at integers, cell index = floor
    d = np.asarray(b_uv, dtype=float) + 0.5 - a
    crossings = [np.array([0.0, 1.0])]
    for axis in (0, 1):
        if d[axis] != 0.0:
            lo, hi = sorted((a[axis], a[axis] + d[axis]))
            lines = np.arange(math.floor(lo) + 1, math.ceil(hi))
            crossings.append((lines - a[axis]) / d[axis])
    t = np.sort(np.concatenate(crossings))
    t = t[np.concatenate(([True], np.diff(t) > 1e-12))]
    mids = a + (0.5 * (t[:-1] + t[1:]))[:, None] * d
    ix, iy = np.floor(mids[:, 0]).astype(np.intp), np.floor(mids[:, 1]).astype(np.intp)
    if ix.min() < 0 or iy.min() < 0 or ix.max() >= nx or iy.max() >= ny or land[iy, ix].any():
        return False
    # a pass exactly through a lattice point touches the four cells around it
    pts = a + t[:, None] * d
    at_corner = (np.abs(pts - np.round(pts)) < 1e-9).all(axis=1)
    for cx, cy in np.round(pts[at_corner]).astype(np.intp):
        block = land[max(cy - 1, 0):cy + 1, max(cx - 1, 0):cx + 1]
        if block.any():
            return False
    return True


def _clear_by_bound(dist_m: np.ndarray, samples_uv: np.ndarray, cell_m: float) -> bool:
    """True if samples at most ``CLEARANCE_SAMPLE_CELLS`` apart prove their segment clear of land:
    a sample's clearance is at least the EDT of its cell less sqrt(2) cells, and clearance is
    1-Lipschitz, so a lower bound above half the spacing everywhere leaves no gap."""
    ny, nx = dist_m.shape
    ix = np.clip(np.floor(samples_uv[:, 0] + 0.5).astype(np.intp), 0, nx - 1)
    iy = np.clip(np.floor(samples_uv[:, 1] + 0.5).astype(np.intp), 0, ny - 1)
    return float(dist_m[iy, ix].min()) - _SQRT2 * cell_m > 0.5 * CLEARANCE_SAMPLE_CELLS * cell_m


def _chord_samples(a: np.ndarray, chord: np.ndarray, length: float, spacing: float) -> np.ndarray:
    """Points from ``a`` to ``a + chord`` (grid units), both ends included, at most ``spacing`` apart."""
    n = max(2, math.ceil(length / spacing) + 1)
    return a + (np.arange(n) / (n - 1))[:, None] * chord


def reduce_route(chart: Chart, dense_uv: np.ndarray) -> np.ndarray:
    """The dense path's waypoints (grid units): Douglas-Peucker where a shortcut i -> j is kept if
    it crosses no land and its clearance, sampled every ``CLEARANCE_SAMPLE_CELLS`` cells, stays
    >= the least clearance of dense points i..j minus ``REDUCTION_TOLERANCE_CELLS``; otherwise the
    stretch is split at its point farthest from the shortcut. Clearance here is the bilinear
    interpolant of the EDT less half a cell (close to ``Chart.clearance_m``, and cheap); a
    shortcut is first screened on samples two cells apart, which rejects most at little cost."""
    n = len(dense_uv)
    if n <= 2:
        return dense_uv
    if not chart.land.any():
        return dense_uv[[0, -1]]
    dist_m = chart.distance_to_land_m
    tol_m = REDUCTION_TOLERANCE_CELLS * chart.cell_m
    clear_m = _bilinear_field(dist_m, dense_uv)  # + c/2 on both sides of every comparison
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i <= 1:
            continue
        a, b = dense_uv[i], dense_uv[j]
        chord = b - a
        length = math.hypot(chord[0], chord[1])
        threshold = clear_m[i:j + 1].min() - tol_m
        accepted = False
        if _bilinear_field(dist_m, _chord_samples(a, chord, length, 2.0)).min() >= threshold:
            fine = _chord_samples(a, chord, length, CLEARANCE_SAMPLE_CELLS)
            accepted = _bilinear_field(dist_m, fine).min() >= threshold and (
                _clear_by_bound(dist_m, fine, chart.cell_m) or segment_on_water(chart.land, a, b))
        if accepted:
            continue
        inner = dense_uv[i + 1:j] - a
        if length > 0.0:
            dev = np.abs(inner[:, 0] * chord[1] - inner[:, 1] * chord[0]) / length
        else:
            dev = np.hypot(inner[:, 0], inner[:, 1])
        k = i + 1 + int(np.argmax(dev)) if dev.max() > 0.0 else (i + j) // 2
        keep[k] = True
        stack.append((i, k))
        stack.append((k, j))
    return dense_uv[keep]
