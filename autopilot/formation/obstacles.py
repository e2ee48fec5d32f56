"""What the range sensor and the chart show, as obstacle points for the APF: OBSTACLE_DISTANCE
sectors to points (:func:`sectors_to_points`), points grouped into objects by single linkage
(:func:`cluster_labels`) with one point per object, its nearest (:func:`nearest_per_cluster`),
and the chart's land within range (:func:`chart_points_within`).

Local frame, x east, y north, metres; bearings clockwise from north.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy import sparse, spatial
from scipy.sparse import csgraph

from autopilot.formation.vectors import as_points, as_xy, require
from autopilot.navigation.chart import Chart


def sectors_to_points(
    distances_m: ArrayLike,
    *,
    increment_deg: float,
    angle_offset_deg: float,
    max_range_m: float,
    own_xy_m: ArrayLike,
    frame_north_aligned: bool = True,
    heading_rad: float = 0.0,
    min_range_m: float = 0.0,
) -> np.ndarray:
    """OBSTACLE_DISTANCE-style sectors (metres; the caller converts from cm) to obstacle points
    (N x 2, local metres), in sector order. Sector i's centre bearing is
    ``angle_offset_deg + i * increment_deg`` clockwise from north (``frame_north_aligned``,
    MAV_FRAME_GLOBAL) or from the bow (MAV_FRAME_BODY_FRD: ``heading_rad`` is added). Entries
    ``>= max_range_m`` mean nothing there; NaN, inf and entries below ``min_range_m`` are
    unknown; both are skipped."""
    d = np.asarray(distances_m, dtype=float).reshape(-1)
    require(math.isfinite(increment_deg) and increment_deg > 0.0, f"increment_deg must be > 0, got {increment_deg!r}")
    require(math.isfinite(max_range_m) and max_range_m > 0.0, f"max_range_m must be > 0, got {max_range_m!r}")
    own = as_xy(own_xy_m, "own_xy_m")
    with np.errstate(invalid="ignore"):
        seen = np.nonzero((d < max_range_m) & (d >= min_range_m))[0]  # NaN and inf compare False
    if len(seen) == 0:  # the usual case in open water: nothing in range
        return np.zeros((0, 2))
    bearing = np.radians(angle_offset_deg + increment_deg * seen)
    if not frame_north_aligned:
        bearing = bearing + heading_rad
    return own + d[seen, None] * np.column_stack((np.sin(bearing), np.cos(bearing)))


#: Up to this many points (a few objects in a scan) are clustered with a pairwise table (n^3/log n
#: booleans: cheaper than building a KD-tree for them); more go through scipy.spatial.
_SMALL_CLUSTER_N = 32


def cluster_labels(points_xy_m: ArrayLike, *, link_m: float) -> np.ndarray:
    """The object each point belongs to (N ints, 0..K-1): points closer than ``link_m`` to each
    other, directly or through others (single linkage), are one object."""
    pts = as_points(points_xy_m, "points_xy_m")
    require(math.isfinite(link_m) and link_m > 0.0, f"link_m must be > 0, got {link_m!r}")
    if len(pts) <= 1:
        return np.zeros(len(pts), dtype=int)
    if len(pts) <= _SMALL_CLUSTER_N:  # a sensor's sectors: the pairwise table beats a KD-tree
        # reachability by repeated squaring of the link matrix (paths double each time)
        reach = (np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1]) < link_m)
        for _ in range(max(1, int(math.ceil(math.log2(len(pts)))))):
            grown = (reach[:, :, None] & reach[None, :, :]).any(axis=1)
            if np.array_equal(grown, reach):
                break
            reach = grown
        first = reach.argmax(axis=1)  # each point's lowest-numbered fellow names its object
        return np.unique(first, return_inverse=True)[1].reshape(-1)
    pairs = spatial.cKDTree(pts).query_pairs(link_m, output_type="ndarray")
    adjacency = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    return csgraph.connected_components(adjacency, directed=False)[1]


def nearest_per_cluster(points_xy_m: ArrayLike, *, own_xy_m: ArrayLike, link_m: float) -> np.ndarray:
    """Indices of one point per object, nearest first: points closer than ``link_m`` to each
    other (single linkage) are one object, represented by its point nearest the ship. Without
    it an object seen in eight sectors would repel eight times as hard as one seen in one;
    with it rho is the distance to the object's nearest point, as the APF means."""
    pts = as_points(points_xy_m, "points_xy_m")
    own = as_xy(own_xy_m, "own_xy_m")
    if len(pts) == 0:
        require(math.isfinite(link_m) and link_m > 0.0, f"link_m must be > 0, got {link_m!r}")
        return np.zeros(0, dtype=int)
    label = cluster_labels(pts, link_m=link_m)
    dist = np.hypot(*(pts - own).T)
    nearest = {}
    for k in np.argsort(dist, kind="stable"):
        nearest.setdefault(int(label[k]), int(k))
    return np.array(sorted(nearest.values(), key=lambda k: dist[k]), dtype=int)


def chart_points_within(chart: Chart, own_xy_m: ArrayLike, range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Land the chart shows within ``range_m`` of the ship as obstacles: the centre of the
    nearest land cell of each island or coast (``nearest_per_cluster`` with cells touching),
    with a radius of half the cell's diagonal (so the clearance is never overestimated).
    Returns ``(points N x 2, radii N)``, local metres."""
    own = as_xy(own_xy_m, "own_xy_m")
    c = chart.cell_m
    reach = range_m + c
    iy0, ix0 = chart.cell_of((own[0] - reach, own[1] - reach))
    iy1, ix1 = chart.cell_of((own[0] + reach, own[1] + reach))
    ny, nx = chart.shape
    iy0, ix0, iy1, ix1 = max(iy0, 0), max(ix0, 0), min(iy1 + 1, ny), min(ix1 + 1, nx)
    if iy0 >= iy1 or ix0 >= ix1:
        return np.zeros((0, 2)), np.zeros(0)
    iy, ix = np.nonzero(chart.land[iy0:iy1, ix0:ix1])
    x0, y0 = chart.origin_xy_m
    pts = np.column_stack((x0 + (ix0 + ix + 0.5) * c, y0 + (iy0 + iy + 0.5) * c))
    radius = c * math.sqrt(0.5)
    pts = pts[np.hypot(*(pts - own).T) - radius <= range_m] if len(pts) else pts
    keep = nearest_per_cluster(pts, own_xy_m=own, link_m=1.5 * c)
    return pts[keep], np.full(len(keep), radius)
