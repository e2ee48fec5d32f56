"""The lookout: what a vessel's range sensor and chart show around it, as obstacles for the
formation laws, with the other vessels taken out (issue 5 items 5 and 7).

The range sensor (OBSTACLE_DISTANCE, decoded by :func:`autopilot.mavlink.hil.decode_obstacle_distance`
into metres) also sees the other vessels' hulls. Those are peers, not obstacles: every return
within ``peer_mask_m`` of a fresh peer's position (dead-reckoned to the scan's time) is dropped
before anything else looks at the returns, for the leader and the followers alike (peers keep
apart by :func:`autopilot.formation.apf.peer_repulsion` instead).

Pipeline (:meth:`Lookout.view`):

1. the scan must be fresh: at most :data:`SCAN_TIMEOUT_S` older than the navigation state
   (ArduPilot expects OBSTACLE_DISTANCE within 500 ms); a stale scan shows nothing and
   ``Obstacles.scan_fresh`` says so;
2. :func:`autopilot.formation.apf.sectors_to_points` -> returns (local metres), peers removed;
3. :func:`autopilot.formation.apf.nearest_per_cluster`: one point per object (radius 0: the
   returns lie on the object's edge);
4. land of the chart within range (:func:`autopilot.formation.apf.chart_points_within`, one point
   per island with a half-cell-diagonal radius), looked for only when the chart's distance
   field says land may be within range (one lookup in open water).

Frames: local, x east, y north, metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.formation.obstacles import chart_points_within, cluster_labels, nearest_per_cluster, sectors_to_points
from autopilot.navigation.chart import Chart
from autopilot.state import SectorScan

#: A scan older than this (simulation seconds) than the navigation state shows nothing.
SCAN_TIMEOUT_S = 0.5
#: Returns closer than this to each other belong to one object, m (two 5-degree sectors at 200 m
#: are 17 m apart; distinct obstacles in the scenarios are hundreds of metres apart).
CLUSTER_LINK_M = 30.0


@dataclass(frozen=True, kw_only=True, eq=False)
class Obstacles:
    """Obstacles around the vessel: ``xy_m`` (N x 2, local metres) with ``radii_m`` (N): the
    sensed objects' nearest returns (radius 0) and the chart's land; ``returns_xy_m`` every
    sensor return kept (peers removed) for the leader's obstacle estimates."""

    xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    returns_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    scan_fresh: bool = True

    def __len__(self) -> int:
        return len(self.xy_m)


def without_peers(points_xy_m: np.ndarray, peers_xy_m: Sequence[Sequence[float]], *, mask_m: float) -> np.ndarray:
    """The points (N x 2) farther than ``mask_m`` from every peer position (M x 2), metres."""
    if len(points_xy_m) == 0 or len(peers_xy_m) == 0 or mask_m <= 0.0:
        return points_xy_m
    peers = np.asarray(peers_xy_m, dtype=float).reshape(-1, 2)
    gap = np.hypot(points_xy_m[:, None, 0] - peers[None, :, 0], points_xy_m[:, None, 1] - peers[None, :, 1])
    return points_xy_m[(gap > mask_m).all(axis=1)]


@dataclass(kw_only=True)
class Lookout:
    """One vessel's view; holds the chart (its distance field is computed once)."""

    chart: Chart
    range_m: float
    peer_mask_m: float

    def view(self, scan: SectorScan | None, *, time_s: float, own_xy_m: tuple[float, float], heading_rad: float,
             peers_xy_m: Sequence[Sequence[float]]) -> Obstacles:
        """What is around the vessel at ``time_s`` (see the module's pipeline)."""
        fresh = scan is not None and abs(time_s - scan.time_s) <= SCAN_TIMEOUT_S
        returns = np.zeros((0, 2))
        if fresh:
            returns = sectors_to_points(scan.distances_m, increment_deg=scan.increment_deg,
                                        angle_offset_deg=scan.angle_offset_deg, max_range_m=scan.max_range_m,
                                        own_xy_m=own_xy_m, frame_north_aligned=scan.north_aligned,
                                        heading_rad=heading_rad)
            returns = without_peers(returns, peers_xy_m, mask_m=self.peer_mask_m)
        points = returns[nearest_per_cluster(returns, own_xy_m=own_xy_m, link_m=CLUSTER_LINK_M)] if len(returns) \
            else returns
        radii = np.zeros(len(points))
        if self._land_may_be_within(own_xy_m):
            land, land_radii = chart_points_within(self.chart, own_xy_m, self.range_m)
            points, radii = np.vstack((points, land)), np.concatenate((radii, land_radii))
        return Obstacles(xy_m=points, radii_m=radii, returns_xy_m=returns, scan_fresh=fresh)

    def _land_may_be_within(self, xy_m: tuple[float, float]) -> bool:
        chart = self.chart
        if not chart.contains(xy_m):
            return False
        iy, ix = chart.cell_of(xy_m)
        # the distance field is between cell centres: allow a cell diagonal for where in the cell we are
        return bool(chart.distance_to_land_m[iy, ix] <= self.range_m + 2.0 * chart.cell_m)


@dataclass(frozen=True, kw_only=True)
class SensedObject:
    """One object the sensor found: ``nearest_xy_m`` its return nearest the vessel, and a disc
    that covers what was seen of it: ``centre_xy_m`` and ``radius_m`` (half the returns'
    extent, pushed back from the nearest return away from the vessel). Local metres."""

    nearest_xy_m: tuple[float, float]
    centre_xy_m: tuple[float, float]
    radius_m: float


#: The smallest radius given to a sensed object (a single return), m.
MIN_OBJECT_RADIUS_M = 5.0


def sensed_objects(returns_xy_m: np.ndarray, *, own_xy_m: tuple[float, float]) -> list[SensedObject]:
    """The objects among the returns (clustered with :data:`CLUSTER_LINK_M`), nearest first.

    The returns lie on the near side of an object; its extent e is the largest distance
    between two of them, and the disc of radius e / 2 is set behind the nearest return (from
    the vessel), so it covers the seen arc. A round obstacle of radius R seen from afar has e
    a little under 2R, so the disc is about the obstacle."""
    if len(returns_xy_m) == 0:
        return []
    own = np.asarray(own_xy_m, dtype=float)
    labels = cluster_labels(returns_xy_m, link_m=CLUSTER_LINK_M)
    out = []
    for label in np.unique(labels):
        pts = returns_xy_m[labels == label]
        dist = np.hypot(*(pts - own).T)
        nearest = pts[int(np.argmin(dist))]
        extent = float(np.max(np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])))
        radius = max(0.5 * extent, MIN_OBJECT_RADIUS_M)
        away = nearest - own
        norm = float(np.hypot(*away))
        unit = away / norm if norm > 0.0 else np.array([0.0, 1.0])
        centre = nearest + radius * unit
        out.append(SensedObject(nearest_xy_m=(float(nearest[0]), float(nearest[1])),
                                centre_xy_m=(float(centre[0]), float(centre[1])), radius_m=radius))
    return sorted(out, key=lambda o: math.dist(o.nearest_xy_m, own_xy_m))
