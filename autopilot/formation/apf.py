"""Local collision avoidance: the improved artificial potential field of paper sec. IV.

Attraction toward the goal (eq. 24-25), repulsion from every obstacle within the influence
distance (eq. 26-28) and, when the ship is caught in the local minimum of figure 8, a virtual
obstacle set perpendicular to its course (eq. 29-31) that pushes it round. The avoidance
episode that uses this field is :mod:`autopilot.formation.avoidance` (figure 10's state
machine); the obstacle points come from :mod:`autopilot.formation.obstacles`.

Frames and units: local frame, x east, y north, metres; velocities (east, north) in m/s;
bearings and courses clockwise from north.

**Forces are velocity demands.** This is a kinematic APF: a force is expressed in m/s and the
ship is commanded to move along it. So ``k`` of eq. 25 is in 1/s and ``beta`` of eq. 27 in
m^4/s (``beta * m^-3`` is m/s). The commanded velocity is the resultant's direction at speed
``clip(|F|, min_speed_mps, max_speed_mps)``, scaled down with the cosine of the angle between the
resultant and the ship's present course (a ship told to turn round slows while it turns): never
above what the vessel can do, never below ``min_speed_mps`` while in avoidance, so the ship
keeps steerage (``force_to_velocity_mps``).

**A moving goal.** A follower's goal is its slot, which moves with the leader. ``step_avoidance``
takes the slot's velocity (``goal_velocity_xy_mps``, the leader's) and adds it to the attraction
of eq. 25, which is then the attraction to the slot's lead point ``X_g + v_g / k``, and the
commanded speed is at least the goal's speed ``|v_g|`` (before the turning cosine), so where
attraction and repulsion nearly cancel the follower goes round at its slot's pace instead of
crawling behind it; with a zero goal velocity everything is the paper's.

**Distances are measured from the obstacle's edge.** An obstacle is a point, optionally with a
radius; rho of eq. 26-27 is the clearance ``|X - O| - radius``. Sensor returns (OBSTACLE_DISTANCE)
are points on the edge already, so their radius is 0. ``collision_margin_m`` inflates every real
obstacle: the repulsion's pole sits ``margin`` outside the edge (rho = clearance - margin) while
its influence still ends ``influence_m`` from the true edge (rho0 = influence - margin), so the
field is zero exactly where the sensor stops seeing; with a margin of 0 it is eq. 27 verbatim.

How the follower wires it (per control step):

    pts = sectors_to_points(distances_m, increment_deg=..., angle_offset_deg=...,
                            max_range_m=..., own_xy_m=pos)            # OBSTACLE_DISTANCE
    pts = pts[nearest_per_cluster(pts, own_xy_m=pos, link_m=30.0)]    # one point per object
    state, cmd, events = step_avoidance(state, t_s=now, pos_xy_m=pos, vel_xy_mps=vel,
                                        goal_xy_m=slot, goal_velocity_xy_mps=v_leader,
                                        obstacles_xy_m=pts, params=apf)
    v = cmd.velocity_xy_mps if cmd else consensus_velocity_mps(...)
    v = saturate_velocity_mps(v + peer_repulsion(pos, peers_xy, params=peer_params), vmax)
    for e in events: send STATUSTEXT e.text, record e
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.consensus import FOLLOWER_MAX_SPEED_MPS
from autopilot.formation.vectors import as_points, as_radii, as_xy, require, require_positive, unit_or


# ------------------------------------------------------------------------------------------------
# Parameters
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ApfParams:
    """Parameters of the improved APF and of the avoidance state machine."""

    #: k of eq. 24-25, 1/s: attraction speed per metre from the goal
    attraction_gain_per_s: float = 0.02
    #: beta of eq. 26-27, m^4/s: with the default margin the repulsion is 0.4 m/s 150 m from an
    #: edge, 1.3 m/s at 120 m, 7 m/s at 80 m (about balancing a follower that keeps pace at
    #: 15 kn), 50 m/s at 50 m
    repulsion_gain_m4_per_s: float = 4.0e6
    #: rho0 of eq. 26-27, the influence distance from an obstacle's edge; the sensing range, m
    influence_m: float = 200.0
    #: the repulsion's pole sits this far outside a real obstacle's edge, m
    collision_margin_m: float = 10.0
    #: rho is clamped to at least this (inside the margin the force stays at its rho_min value), m
    min_rho_m: float = 1.0
    #: beta' of eq. 29-30, m^4/s (about 5 m/s at the placing offset)
    virtual_gain_m4_per_s: float = 5.0e5
    #: rho0' of eq. 29-30, the virtual obstacle's influence distance, m
    virtual_influence_m: float = 120.0
    #: a virtual obstacle is placed this far abeam of the ship, m
    virtual_offset_m: float = 40.0
    #: at most this many virtual obstacles per episode (0 turns the improvement off: plain APF)
    max_virtual_obstacles: int = 6
    #: local minimum when the resultant's components along and across the attraction are both
    #: at most this fraction of |attraction| (figure 8: the forces balance, or the repulsion
    #: overpowers the attraction head-on with nothing pushing the ship sideways)
    stall_force_ratio: float = 0.2
    #: local minimum when the ship has not got ``stall_progress_m`` away from where it was for
    #: this long (it hovers or oscillates); also the least time between two virtual obstacles, s
    stall_window_s: float = 30.0
    stall_progress_m: float = 15.0
    #: no local-minimum detection this close to the goal (the goal itself is the minimum), m;
    #: with a goal velocity fed forward the goal is its lead point (see ``apf_forces``)
    stall_ignore_within_m: float = 50.0
    #: lateral offsets of the obstacles' centroid below this count as collinear, m
    collinear_tolerance_m: float = 1.0
    #: how much the commanded speed follows the cosine of the turn asked for: the speed is
    #: scaled by ``1 - s + s cos(angle)`` (1: the full cosine, a ship told to turn abeam stops
    #: to its minimum speed; 0.5: it turns abeam at half speed and only slows to the minimum
    #: when told to turn round); see ``force_to_velocity_mps``
    turn_slowdown: float = 0.5
    #: two obstacles whose edges are closer than this are taken as one, their enclosing disc,
    #: while the ship is outside it (the narrow-gap trap: see ``merged_obstacles``); 0: never, m
    merge_gap_m: float = 120.0
    #: leave avoidance after nothing has been within ``influence_m`` for this long, s
    exit_hold_s: float = 3.0
    #: the command's speed limits in avoidance, m/s (the follower's, as the consensus law's)
    max_speed_mps: float = FOLLOWER_MAX_SPEED_MPS
    min_speed_mps: float = 2.0

    def __post_init__(self) -> None:
        for name in ("attraction_gain_per_s", "repulsion_gain_m4_per_s", "influence_m", "min_rho_m",
                     "virtual_gain_m4_per_s", "virtual_influence_m", "virtual_offset_m", "stall_force_ratio",
                     "stall_window_s", "stall_progress_m", "collinear_tolerance_m", "exit_hold_s",
                     "max_speed_mps", "min_speed_mps"):
            require_positive(name, getattr(self, name))
        for name in ("collision_margin_m", "stall_ignore_within_m", "merge_gap_m"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0.0, f"{name} must be >= 0 and finite, got {value!r}")
        require(self.collision_margin_m + self.min_rho_m < self.influence_m,
                 f"collision_margin_m + min_rho_m ({self.collision_margin_m:g} + {self.min_rho_m:g}) must be "
                 f"less than influence_m ({self.influence_m:g})")
        require(self.virtual_offset_m < self.virtual_influence_m,
                 f"virtual_offset_m ({self.virtual_offset_m:g}) must be less than virtual_influence_m "
                 f"({self.virtual_influence_m:g}), or a virtual obstacle would not push at all")
        require(self.min_rho_m < self.virtual_offset_m,
                 f"min_rho_m ({self.min_rho_m:g}) must be less than virtual_offset_m ({self.virtual_offset_m:g})")
        require(self.stall_force_ratio < 1.0, f"stall_force_ratio must be below 1, got {self.stall_force_ratio!r}")
        require(math.isfinite(self.turn_slowdown) and 0.0 <= self.turn_slowdown <= 1.0,
                 f"turn_slowdown must be in [0, 1], got {self.turn_slowdown!r}")
        require(self.min_speed_mps < self.max_speed_mps,
                 f"min_speed_mps ({self.min_speed_mps:g}) must be below max_speed_mps ({self.max_speed_mps:g})")
        require(isinstance(self.max_virtual_obstacles, int) and not isinstance(self.max_virtual_obstacles, bool)
                 and self.max_virtual_obstacles >= 0,
                 f"max_virtual_obstacles must be an integer >= 0, got {self.max_virtual_obstacles!r}")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "ApfParams":
        """The APF of the vessel parameters in force (``autopilot.vessel.params``: the ``APF_*`` rows
        of :data:`APF_PARAM_NAMES`, and ``FORM_SPD_MAX`` as the speed limit); the fields not
        in the table keep their defaults. Raises ValueError as the constructor does."""
        values: dict[str, float | int] = {f: float(params[name]) for f, name in APF_PARAM_NAMES.items()}
        values["max_virtual_obstacles"] = int(values["max_virtual_obstacles"])
        return cls(**values)


#: ApfParams field -> the vessel parameter (autopilot.vessel.params) it is built from.
APF_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "attraction_gain_per_s": "APF_K_ATT",
    "repulsion_gain_m4_per_s": "APF_BETA",
    "influence_m": "APF_RHO0",
    "collision_margin_m": "APF_MARGIN",
    "virtual_gain_m4_per_s": "APF_VBETA",
    "virtual_influence_m": "APF_VRHO0",
    "virtual_offset_m": "APF_VOFFSET",
    "max_virtual_obstacles": "APF_VMAX",
    "stall_window_s": "APF_STALL_S",
    "stall_progress_m": "APF_STALL_M",
    "exit_hold_s": "APF_EXIT_S",
    "min_speed_mps": "APF_SPD_MIN",
    "max_speed_mps": "FORM_SPD_MAX",
})


@dataclass(frozen=True, kw_only=True)
class PeerRepulsionParams:
    """Repulsion between vessels (issue 5 item 6; the paper does not treat it): eq. 27 with its
    own gain, acting on peers closer than ``influence_m`` (centre to centre), with its pole at
    ``safety_distance_m`` as ``collision_margin_m`` sets it for obstacles: rho is the distance
    minus ``safety_distance_m`` and rho0 = ``influence_m - safety_distance_m``, so the
    repulsion starts at the influence distance and grows without bound as two vessels near the
    safety distance (a safety distance of 0 is eq. 27 centre to centre)."""

    #: beta for peers, m^4/s (with the defaults: 0.4 m/s at 120 m, 2.4 m/s at 90 m, 14 m/s at 75 m)
    gain_m4_per_s: float = 1.25e6
    #: peers closer than this repel, m (the V's neighbours are 200 m apart: none while in formation)
    influence_m: float = 150.0
    #: the repulsion's pole, the separation it defends, m (four 15 m hull lengths)
    safety_distance_m: float = 60.0
    min_rho_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gain_m4_per_s", "influence_m", "min_rho_m"):
            require_positive(name, getattr(self, name))
        require(math.isfinite(self.safety_distance_m) and self.safety_distance_m >= 0.0,
                 f"safety_distance_m must be >= 0 and finite, got {self.safety_distance_m!r}")
        require(self.safety_distance_m + self.min_rho_m < self.influence_m,
                 f"safety_distance_m + min_rho_m ({self.safety_distance_m:g} + {self.min_rho_m:g}) must be less "
                 f"than influence_m ({self.influence_m:g})")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "PeerRepulsionParams":
        """From the vessel parameters in force (:data:`PEER_PARAM_NAMES`)."""
        return cls(**{f: float(params[name]) for f, name in PEER_PARAM_NAMES.items()})


#: PeerRepulsionParams field -> the vessel parameter (autopilot.vessel.params) it is built from.
PEER_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "gain_m4_per_s": "PEER_BETA",
    "influence_m": "PEER_REP_DIST",
    "safety_distance_m": "PEER_SAFE_DIST",
})


# ------------------------------------------------------------------------------------------------
# The forces
# ------------------------------------------------------------------------------------------------
def _repulsions(
    pos: np.ndarray, points: np.ndarray, clearance: np.ndarray, *, gain: float, influence_m: float,
    margin_m: float, min_rho_m: float,
) -> np.ndarray:
    """Eq. 27 for each point (N x 2): ``gain (1/rho - 1/rho0) / rho^2`` along the unit vector
    from the point to the ship, with rho = clearance - margin and rho0 = influence - margin;
    zero where the clearance exceeds ``influence_m``."""
    out = np.zeros((len(points), 2))
    inside = clearance <= influence_m
    if not inside.any():
        return out
    rho0 = influence_m - margin_m
    rho = np.maximum(clearance[inside] - margin_m, min_rho_m)
    magnitude = gain * (1.0 / rho - 1.0 / rho0) / rho**2
    away = pos - points[inside]
    norm = np.hypot(away[:, 0], away[:, 1])
    unit = np.where(norm[:, None] > 0.0, away / np.where(norm > 0.0, norm, 1.0)[:, None], [1.0, 0.0])
    out[inside] = magnitude[:, None] * unit
    return out


def attraction_force(pos_xy_m: ArrayLike, goal_xy_m: ArrayLike, params: ApfParams) -> np.ndarray:
    """Eq. 25: ``F_a = -k (X - X_g)``, m/s, toward the goal."""
    return -params.attraction_gain_per_s * (as_xy(pos_xy_m, "pos_xy_m") - as_xy(goal_xy_m, "goal_xy_m"))


def repulsion_force(
    pos_xy_m: ArrayLike, obstacle_xy_m: ArrayLike, params: ApfParams, *, radius_m: float = 0.0
) -> np.ndarray:
    """Eq. 27 for one obstacle, m/s: ``beta (1/rho - 1/rho0) (1/rho^2) d rho/dX`` for
    ``rho <= rho0``, else 0; ``d rho / dX`` is the unit vector from the obstacle to the ship.
    rho is measured from the obstacle's edge (``radius_m``), shifted by the collision margin
    (see the module's notes); a ship exactly on the obstacle's centre is pushed east."""
    pos = as_xy(pos_xy_m, "pos_xy_m")
    obstacle = as_xy(obstacle_xy_m, "obstacle_xy_m").reshape(1, 2)
    clearance = np.hypot(*(pos - obstacle[0])) - as_radii(radius_m, 1)
    return _repulsions(pos, obstacle, clearance, gain=params.repulsion_gain_m4_per_s,
                       influence_m=params.influence_m, margin_m=params.collision_margin_m,
                       min_rho_m=params.min_rho_m)[0]


def virtual_repulsion_force(pos_xy_m: ArrayLike, virtual_xy_m: ArrayLike, params: ApfParams) -> np.ndarray:
    """Eq. 30 for one virtual obstacle (a point, no margin), m/s: ``beta' (1/rho' - 1/rho0')
    (1/rho'^2) d rho'/dX`` for ``rho' <= rho0'``, else 0."""
    pos = as_xy(pos_xy_m, "pos_xy_m")
    vo = as_xy(virtual_xy_m, "virtual_xy_m").reshape(1, 2)
    return _repulsions(pos, vo, np.hypot(*(pos - vo[0]))[None], gain=params.virtual_gain_m4_per_s,
                       influence_m=params.virtual_influence_m, margin_m=0.0, min_rho_m=params.min_rho_m)[0]


@dataclass(frozen=True, kw_only=True, eq=False)
class ApfForces:
    """The parts of eq. 31, each (east, north) in m/s. ``attraction`` includes the goal's
    velocity when one is fed forward."""

    attraction: np.ndarray
    repulsion: np.ndarray  # the sum over real obstacles
    virtual: np.ndarray  # the sum over virtual obstacles
    #: clearance from every real obstacle's edge, m (N,)
    clearance_m: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.attraction + self.repulsion + self.virtual


def apf_forces(
    pos_xy_m: ArrayLike,
    goal_xy_m: ArrayLike,
    obstacles_xy_m: ArrayLike,
    params: ApfParams,
    *,
    radii_m: ArrayLike | None = None,
    virtual_obstacles_xy_m: ArrayLike = (),
    goal_velocity_xy_mps: ArrayLike = (0.0, 0.0),
) -> ApfForces:
    """Eq. 31's terms. ``goal_velocity_xy_mps`` (an extension; zero is the paper) is added to
    the attraction, which is then the attraction to the goal's lead point ``X_g + v_g / k``:
    a follower whose goal is its moving slot keeps pace while it avoids."""
    pos = as_xy(pos_xy_m, "pos_xy_m")
    obstacles = as_points(obstacles_xy_m, "obstacles_xy_m")
    virtual = as_points(virtual_obstacles_xy_m, "virtual_obstacles_xy_m")
    clearance = np.hypot(*(pos - obstacles).T).reshape(-1) - as_radii(radii_m, len(obstacles))
    rep = _repulsions(pos, obstacles, clearance, gain=params.repulsion_gain_m4_per_s,
                      influence_m=params.influence_m, margin_m=params.collision_margin_m,
                      min_rho_m=params.min_rho_m)
    vrep = _repulsions(pos, virtual, np.hypot(*(pos - virtual).T).reshape(-1),
                       gain=params.virtual_gain_m4_per_s, influence_m=params.virtual_influence_m,
                       margin_m=0.0, min_rho_m=params.min_rho_m)
    return ApfForces(
        attraction=attraction_force(pos, goal_xy_m, params) + as_xy(goal_velocity_xy_mps, "goal_velocity_xy_mps"),
        repulsion=rep.sum(axis=0), virtual=vrep.sum(axis=0), clearance_m=clearance,
    )


def resultant_force(
    pos_xy_m: ArrayLike,
    goal_xy_m: ArrayLike,
    obstacles_xy_m: ArrayLike,
    params: ApfParams,
    *,
    radii_m: ArrayLike | None = None,
    virtual_obstacles_xy_m: ArrayLike = (),
    goal_velocity_xy_mps: ArrayLike = (0.0, 0.0),
) -> np.ndarray:
    """Eq. 28 (no virtual obstacles) / eq. 31: ``F = F_a + sum F_r + sum F'_r``, m/s."""
    return apf_forces(pos_xy_m, goal_xy_m, obstacles_xy_m, params, radii_m=radii_m,
                      virtual_obstacles_xy_m=virtual_obstacles_xy_m,
                      goal_velocity_xy_mps=goal_velocity_xy_mps).total


def peer_repulsion(own_xy_m: ArrayLike, peers_xy_m: ArrayLike, *, params: PeerRepulsionParams) -> np.ndarray:
    """The summed repulsion (m/s) of every peer closer than ``influence_m``: eq. 27 with the
    peer's position as the obstacle, rho centre to centre less ``safety_distance_m``, rho0 =
    ``influence_m - safety_distance_m``.
    Add it to whatever the vessel commands (consensus or avoidance), then saturate."""
    pos = as_xy(own_xy_m, "own_xy_m")
    peers = as_points(peers_xy_m, "peers_xy_m")
    dist = np.hypot(*(pos - peers).T).reshape(-1)
    return _repulsions(pos, peers, dist, gain=params.gain_m4_per_s, influence_m=params.influence_m,
                       margin_m=params.safety_distance_m, min_rho_m=params.min_rho_m).sum(axis=0)


def force_to_velocity_mps(
    force_xy_mps: ArrayLike,
    *,
    max_speed_mps: float,
    min_speed_mps: float,
    fallback_unit_xy: ArrayLike,
    course_unit_xy: ArrayLike | None = None,
    pace_mps: float = 0.0,
    turn_slowdown: float = 1.0,
) -> np.ndarray:
    """The commanded velocity in avoidance: the force's direction at speed
    ``clip(max(|F|, pace_mps), min_speed_mps, max_speed_mps)``; a zero force takes
    ``fallback_unit_xy``'s direction (keep going as before). ``pace_mps`` is a moving goal's
    speed (0 for the paper's fixed goal): where attraction and repulsion nearly cancel, the
    ship still goes round at its goal's pace rather than crawling, so a follower does not fall
    far behind its slot. With ``course_unit_xy`` (the ship's present course) the speed is
    then scaled by ``max(1 - s + s cos(angle between the two), 0)``, ``s = turn_slowdown``
    (1: the full cosine): a ship told to turn round slows to ``min_speed_mps`` while it turns
    instead of carrying its way toward what repels it."""
    f = as_xy(force_xy_mps, "force_xy_mps")
    magnitude = float(np.hypot(f[0], f[1]))
    if magnitude > 0.0:
        unit = f / magnitude
    else:
        unit = unit_or(np.asarray(fallback_unit_xy, dtype=float), np.array([0.0, 1.0]))
    speed = min(max(magnitude, pace_mps), max_speed_mps)
    if course_unit_xy is not None:
        cos = float(unit @ np.asarray(course_unit_xy, dtype=float))
        speed *= max(1.0 - turn_slowdown + turn_slowdown * cos, 0.0)
    return unit * max(speed, min_speed_mps)


# ------------------------------------------------------------------------------------------------
# The narrow gap: two obstacles taken as one
# ------------------------------------------------------------------------------------------------
def enclosing_disc(centre_a_xy_m: np.ndarray, radius_a_m: float, centre_b_xy_m: np.ndarray,
                   radius_b_m: float) -> tuple[np.ndarray, float]:
    """The smallest disc holding two discs, local metres: radius ``R = (d + r_a + r_b) / 2``
    (``d`` between the centres), centre on the line of centres ``R - r_a`` from a's; the larger
    disc itself when it holds the other."""
    a, b = np.asarray(centre_a_xy_m, dtype=float), np.asarray(centre_b_xy_m, dtype=float)
    d = float(np.hypot(*(b - a)))
    if d + radius_b_m <= radius_a_m:
        return a, float(radius_a_m)
    if d + radius_a_m <= radius_b_m:
        return b, float(radius_b_m)
    big = 0.5 * (d + radius_a_m + radius_b_m)
    return a + (big - radius_a_m) / d * (b - a), big


def merged_obstacles(
    pos_xy_m: ArrayLike, obstacles_xy_m: ArrayLike, radii_m: ArrayLike | None, *, gap_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles with every two whose edges are less than ``gap_m`` apart taken as one:
    their :func:`enclosing_disc`, merged again with any other in turn, unless the ship at
    ``pos_xy_m`` is inside that disc (it is in the gap already: the ordinary field takes it
    through). Returns ``(centres N' x 2, radii N')``; unchanged for ``gap_m = 0``.

    Why: in a gap narrower than about two repulsion poles plus what the field needs to let a ship
    through, the two repulsions and the attraction have a local minimum between the obstacles,
    and the virtual obstacles of eq. 29-31, placed abeam, push the ship into one of the two
    (``benchmarks/narrow_gap.py``: 4 of 300 random obstacle sets stopped there). As one convex
    obstacle the pair is figure 8's case, which the virtual obstacle solves."""
    pos = as_xy(pos_xy_m, "pos_xy_m")
    centres = [np.asarray(c, dtype=float) for c in as_points(obstacles_xy_m, "obstacles_xy_m")]
    radii = [float(r) for r in as_radii(radii_m, len(centres))]
    if gap_m <= 0.0 or len(centres) < 2:
        return np.asarray(centres, dtype=float).reshape(-1, 2), np.asarray(radii, dtype=float)
    merged = True
    while merged:
        merged = False
        for i in range(len(centres)):
            for j in range(i):
                if float(np.hypot(*(centres[i] - centres[j]))) - radii[i] - radii[j] >= gap_m:
                    continue
                centre, radius = enclosing_disc(centres[j], radii[j], centres[i], radii[i])
                if float(np.hypot(*(pos - centre))) <= radius:
                    continue
                centres[j], radii[j] = centre, radius
                del centres[i], radii[i]
                merged = True
                break
            if merged:
                break
    return np.asarray(centres, dtype=float).reshape(-1, 2), np.asarray(radii, dtype=float)


# ------------------------------------------------------------------------------------------------
# The local minimum and the virtual obstacle (sec. IV.B, figures 8-9)
# ------------------------------------------------------------------------------------------------
def is_local_minimum(forces: ApfForces, params: ApfParams) -> bool:
    """Figure 8's local minimum: obstacles push (some repulsion), and the resultant neither
    moves the ship toward the goal nor sideways: its components along and across the
    attraction are both at most ``stall_force_ratio * |F_a|``. This holds at the balance point
    (``|F| ~ 0``) and on the line just before and past it, so a ship whose steps or turning lag
    carry it across the narrow band where ``|F| ~ 0`` is still caught."""
    a = forces.attraction
    magnitude = float(np.hypot(a[0], a[1]))
    if magnitude <= 0.0 or not np.any(forces.repulsion != 0.0):
        return False
    unit = a / magnitude
    total = forces.total
    along = float(total @ unit)
    across = abs(float(total[0] * unit[1] - total[1] * unit[0]))
    limit = params.stall_force_ratio * magnitude
    return along <= limit and across <= limit


def place_virtual_obstacle(
    *,
    pos_xy_m: ArrayLike,
    goal_xy_m: ArrayLike,
    obstacles_xy_m: ArrayLike,
    params: ApfParams,
    radii_m: ArrayLike | None = None,
    vel_xy_mps: ArrayLike = (0.0, 0.0),
    goal_velocity_xy_mps: ArrayLike = (0.0, 0.0),
    side: str | None = None,
) -> tuple[np.ndarray, str]:
    """Where to put a virtual obstacle (eq. 29-31, figure 9): ``virtual_offset_m`` abeam of the
    ship, perpendicular to its intended course: the attraction's direction, toward the goal or
    its lead point when the goal moves (the velocity if that is zero, else north). Side: that of the obstacles' lateral centroid (each obstacle in range weighted
    by its repulsion), so that the virtual repulsion pushes the ship to the open side; when the
    centroid lies within ``collinear_tolerance_m`` of the course line (ship, obstacle and goal
    in line), to port, so the ship turns to starboard as COLREG rules 8 and 14 prefer and as
    the paper's Fig. 25 does. A given ``side`` ("port" or "starboard") overrides the choice:
    ``step_avoidance`` keeps the first virtual obstacle's side for the rest of the episode,
    so that successive ones push the ship further round the same way (round a group of
    obstacles whose gap is too narrow) instead of back and forth. Returns
    ``(xy_m, "port" | "starboard")``."""
    pos = as_xy(pos_xy_m, "pos_xy_m")
    attraction = attraction_force(pos, goal_xy_m, params) + as_xy(goal_velocity_xy_mps, "goal_velocity_xy_mps")
    forward = unit_or(attraction, unit_or(as_xy(vel_xy_mps, "vel_xy_mps"), np.array([0.0, 1.0])))
    port = np.array([-forward[1], forward[0]])
    obstacles = as_points(obstacles_xy_m, "obstacles_xy_m")
    lateral = 0.0
    if len(obstacles):
        clearance = np.hypot(*(pos - obstacles).T).reshape(-1) - as_radii(radii_m, len(obstacles))
        weight = np.hypot(*_repulsions(
            pos, obstacles, clearance, gain=1.0, influence_m=params.influence_m,
            margin_m=params.collision_margin_m, min_rho_m=params.min_rho_m).T).reshape(-1)
        if weight.sum() <= 0.0:
            weight = np.ones(len(obstacles))
        lateral = float(((obstacles - pos) @ port * weight).sum() / weight.sum())
    if side is None:
        sign = -1.0 if lateral < -params.collinear_tolerance_m else 1.0
    else:
        require(side in ("port", "starboard"), f"side must be 'port' or 'starboard', got {side!r}")
        sign = 1.0 if side == "port" else -1.0
    return pos + sign * params.virtual_offset_m * port, ("port" if sign > 0 else "starboard")
