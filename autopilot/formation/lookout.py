"""The lookout: what a vessel's range sensor and chart show around it, as obstacles for the
formation laws, with the other vessels taken out (issue 5 items 5 and 7).

The range sensor (OBSTACLE_DISTANCE, decoded by :func:`autopilot.mavlink.hil.decode_obstacle_distance`
into metres) also sees the other vessels' hulls. Those are peers, not obstacles: every return
within the mask of a peer's position (dead-reckoned from its report's stamp to the scan's
time) is dropped before anything else looks at the returns, for the leader and the followers
alike (peers keep apart by :func:`autopilot.formation.apf.peer_repulsion` instead).

**Fleet-mates are never obstacles** (issue 12): over a radio a report is late, and the peer
has moved since, so the mask grows with the report's age a (:func:`peer_mask_m`):

    mask(a) = min(PEER_MASK_M + PEER_MASK_GROWTH_MPS * a, PEER_MASK_MAX_M)   for a <= PEER_MASK_HORIZON_S

and no mask beyond the horizon. The numbers: ``PEER_MASK_M`` (parameter, 30 m) is the hull's
collision radius (7.5 m) plus the sensor's quantisation (two 5-degree sectors at 200 m are 17 m
apart) and position noise; the growth, 6 m/s, bounds the dead-reckoning error of a vessel that
changes its velocity while its report is on the air: a full-rudder turn at 15 kn (45 m radius,
v^2/R = 1.3 m/s^2) is off its straight dead-reckoned line by a t^2/2 = 23 m after 6 s, well
under 6 m/s * 6 s = 36 m, and a follower sprinting to its slot at 25 kn that bends its course by
28 degrees drifts sideways at 6 m/s (4 m/s, the 15-kn turn alone, was measured to leave fleet-mate
episodes while the followers converged through 6-s outages); the bound, 75 m, is reached after
7.5 s and stays well under the formation's 200 m spacing and the 200 m sensing range, so a mask
never hides the sector where another vessel or an island is; the horizon, 30 s: a radio's
Gilbert-Elliott outages of mean 6 s last 26-34 s now and then (the worst peer ages measured in
paper-obstacles with 6-s outages every 30 s), beyond which the peer's report no longer places it.

A fleet-mate whose report is stale (older than ``PEER_TIMEOUT_S``, or never heard) is also
*expected in its slot* about the leader (:func:`expected_in_slots_xy_m`: the leader's own
position and course for the leader; the leader's estimate, dead-reckoned along its route, for a
follower), and its hull is masked within ``PEER_MASK_MAX_M`` of there: in formation a follower
is within the 20 m tolerance of its slot, and the leader's estimate along its route drifts
slowly, so a fleet-mate unheard through a long outage (the Gilbert-Elliott bursts of a radio
last 30 s now and then, past the horizon) is still not an obstacle.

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
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.formation.slots import slot_offset_xy_m
from autopilot.formation.obstacles import chart_points_within, cluster_labels, nearest_per_cluster, sectors_to_points
from autopilot.navigation.chart import Chart
from autopilot.state import SectorScan

#: A scan older than this (simulation seconds) than the navigation state shows nothing.
SCAN_TIMEOUT_S = 0.5
#: Growth of a peer's mask with its report's age, m/s (see the module's docstring).
PEER_MASK_GROWTH_MPS = 6.0
#: The largest peer mask, m.
PEER_MASK_MAX_M = 75.0
#: A peer report older than this masks nothing, s.
PEER_MASK_HORIZON_S = 30.0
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


def peer_mask_m(age_s: float, *, base_m: float) -> float:
    """The mask round a peer whose report is ``age_s`` old (its stamp to now), m:
    ``min(base_m + PEER_MASK_GROWTH_MPS * age_s, max(PEER_MASK_MAX_M, base_m))`` up to
    :data:`PEER_MASK_HORIZON_S`, 0 beyond (a negative age, a stamp slightly ahead, counts as 0)."""
    if not age_s <= PEER_MASK_HORIZON_S:
        return 0.0
    return min(base_m + PEER_MASK_GROWTH_MPS * max(age_s, 0.0), max(PEER_MASK_MAX_M, base_m))


def expected_in_slots_xy_m(*, leader_xy_m: Sequence[float], leader_course_rad: float,
                           slots_fwd_stbd_m: Mapping[int, tuple[float, float]], sysids: Iterable[int],
                           leader_sysid: int) -> list[np.ndarray]:
    """Where the vessels ``sysids`` are expected if in formation, local m: the leader at
    ``leader_xy_m``, each follower j at ``leader_xy_m + R(course) slot_j``
    (:func:`autopilot.formation.slots.slot_offset_xy_m`)."""
    leader = np.asarray(leader_xy_m, dtype=float)
    return [leader if s == leader_sysid else leader + slot_offset_xy_m(slots_fwd_stbd_m[s], leader_course_rad)
            for s in sysids if s == leader_sysid or s in slots_fwd_stbd_m]


def without_peers(points_xy_m: np.ndarray, peers_xy_m: Sequence[Sequence[float]], *,
                  mask_m: float | Sequence[float]) -> np.ndarray:
    """The points (N x 2) farther than the mask from every peer position (M x 2), metres;
    ``mask_m`` one radius for all, or one per peer."""
    if len(points_xy_m) == 0 or len(peers_xy_m) == 0:
        return points_xy_m
    peers = np.asarray(peers_xy_m, dtype=float).reshape(-1, 2)
    masks = np.broadcast_to(np.asarray(mask_m, dtype=float), (len(peers),))
    gap = np.hypot(points_xy_m[:, None, 0] - peers[None, :, 0], points_xy_m[:, None, 1] - peers[None, :, 1])
    return points_xy_m[(gap > masks[None, :]).all(axis=1)]


@dataclass(kw_only=True)
class Lookout:
    """One vessel's view; holds the chart (its distance field is computed once)."""

    chart: Chart
    range_m: float
    peer_mask_m: float

    def view(self, scan: SectorScan | None, *, time_s: float, own_xy_m: tuple[float, float], heading_rad: float,
             peers_xy_m: Sequence[Sequence[float]], peers_age_s: Sequence[float] | None = None,
             expected_xy_m: Sequence[Sequence[float]] = ()) -> Obstacles:
        """What is around the vessel at ``time_s`` (see the module's pipeline): ``peers_xy_m``
        the peers dead-reckoned to ``time_s``, ``peers_age_s`` their reports' ages (None: all
        just stamped), which size their masks (:func:`peer_mask_m`); ``expected_xy_m`` where the
        stale fleet-mates are expected (their slots), masked within ``PEER_MASK_MAX_M``."""
        fresh = scan is not None and abs(time_s - scan.time_s) <= SCAN_TIMEOUT_S
        returns = np.zeros((0, 2))
        if fresh:
            returns = sectors_to_points(scan.distances_m, increment_deg=scan.increment_deg,
                                        angle_offset_deg=scan.angle_offset_deg, max_range_m=scan.max_range_m,
                                        own_xy_m=own_xy_m, frame_north_aligned=scan.north_aligned,
                                        heading_rad=heading_rad)
            ages = [0.0] * len(peers_xy_m) if peers_age_s is None else peers_age_s
            masks = [peer_mask_m(a, base_m=self.peer_mask_m) for a in ages]
            masks += [max(PEER_MASK_MAX_M, self.peer_mask_m)] * len(expected_xy_m)
            returns = without_peers(returns, [*peers_xy_m, *expected_xy_m], mask_m=masks)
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
#: A sensor return this close to land (its cell's centre within this many cells of a land
#: cell's centre) is the coast the chart shows: the ray stops at the first land sample, which is
#: on a land cell or within a quarter cell before it.
CHARTED_RETURN_CELLS = 2.0


def charted(chart: Chart, points_xy_m: np.ndarray) -> np.ndarray:
    """True for each point (N x 2) off the chart or within :data:`CHARTED_RETURN_CELLS` of land."""
    pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
    ny, nx = chart.shape
    x0, y0 = chart.origin_xy_m
    ix = np.floor((pts[:, 0] - x0) / chart.cell_m).astype(np.intp)
    iy = np.floor((pts[:, 1] - y0) / chart.cell_m).astype(np.intp)
    on = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    near = np.ones(len(pts), dtype=bool)
    near[on] = chart.distance_to_land_m[iy[on], ix[on]] <= CHARTED_RETURN_CELLS * chart.cell_m
    return near


def without_charted_land(chart: Chart, obstacles: Obstacles) -> Obstacles:
    """The obstacles (and returns) the chart does not explain (:func:`charted`)."""
    keep = ~charted(chart, obstacles.xy_m)
    returns = obstacles.returns_xy_m
    return Obstacles(xy_m=obstacles.xy_m[keep], radii_m=obstacles.radii_m[keep],
                     returns_xy_m=returns[~charted(chart, returns)], scan_fresh=obstacles.scan_fresh)


