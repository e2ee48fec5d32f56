"""Local collision avoidance: the improved artificial potential field of paper sec. IV.

Attraction toward the goal (eq. 24-25), repulsion from every obstacle within the influence
distance (eq. 26-28) and, when the ship is caught in the local minimum of figure 8, a virtual
obstacle set perpendicular to its course (eq. 29-31) that pushes it round. The avoidance
episode is a small state machine held as immutable data (``AvoidanceState``), stepped by the
pure function ``step_avoidance`` that also returns the events for STATUSTEXT and the log
(:mod:`autopilot.formation.events`).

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

How the vessel process wires it (per control step, follower):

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike
from scipy import sparse, spatial
from scipy.sparse import csgraph

from autopilot.formation.consensus import FOLLOWER_MAX_SPEED_MPS
from autopilot.formation.events import AvoidanceEntered, AvoidanceEvent, AvoidanceLeft, VirtualObstacleAdded
from autopilot.navigation.chart import Chart


# ------------------------------------------------------------------------------------------------
# Parameters
# ------------------------------------------------------------------------------------------------
def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def _finite_positive(obj: object, names: Sequence[str]) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
                 and value > 0.0, f"{name} must be a positive finite number, got {value!r}")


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
    #: leave avoidance after nothing has been within ``influence_m`` for this long, s
    exit_hold_s: float = 3.0
    #: the command's speed limits in avoidance, m/s (the follower's, as the consensus law's)
    max_speed_mps: float = FOLLOWER_MAX_SPEED_MPS
    min_speed_mps: float = 2.0

    def __post_init__(self) -> None:
        _finite_positive(self, (
            "attraction_gain_per_s", "repulsion_gain_m4_per_s", "influence_m", "min_rho_m",
            "virtual_gain_m4_per_s", "virtual_influence_m", "virtual_offset_m", "stall_force_ratio",
            "stall_window_s", "stall_progress_m", "collinear_tolerance_m", "exit_hold_s",
            "max_speed_mps", "min_speed_mps",
        ))
        for name in ("collision_margin_m", "stall_ignore_within_m"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value >= 0.0, f"{name} must be >= 0 and finite, got {value!r}")
        _require(self.collision_margin_m + self.min_rho_m < self.influence_m,
                 f"collision_margin_m + min_rho_m ({self.collision_margin_m:g} + {self.min_rho_m:g}) must be "
                 f"less than influence_m ({self.influence_m:g})")
        _require(self.virtual_offset_m < self.virtual_influence_m,
                 f"virtual_offset_m ({self.virtual_offset_m:g}) must be less than virtual_influence_m "
                 f"({self.virtual_influence_m:g}), or a virtual obstacle would not push at all")
        _require(self.min_rho_m < self.virtual_offset_m,
                 f"min_rho_m ({self.min_rho_m:g}) must be less than virtual_offset_m ({self.virtual_offset_m:g})")
        _require(self.stall_force_ratio < 1.0, f"stall_force_ratio must be below 1, got {self.stall_force_ratio!r}")
        _require(math.isfinite(self.turn_slowdown) and 0.0 <= self.turn_slowdown <= 1.0,
                 f"turn_slowdown must be in [0, 1], got {self.turn_slowdown!r}")
        _require(self.min_speed_mps < self.max_speed_mps,
                 f"min_speed_mps ({self.min_speed_mps:g}) must be below max_speed_mps ({self.max_speed_mps:g})")
        _require(isinstance(self.max_virtual_obstacles, int) and not isinstance(self.max_virtual_obstacles, bool)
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
        _finite_positive(self, ("gain_m4_per_s", "influence_m", "min_rho_m"))
        _require(math.isfinite(self.safety_distance_m) and self.safety_distance_m >= 0.0,
                 f"safety_distance_m must be >= 0 and finite, got {self.safety_distance_m!r}")
        _require(self.safety_distance_m + self.min_rho_m < self.influence_m,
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
def _xy(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not (math.isfinite(arr[0]) and math.isfinite(arr[1])):
        raise ValueError(f"{name} must be a finite (east, north) pair, got {value!r}")
    return arr


def _points(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    arr = arr.reshape(-1, 2) if arr.size else np.zeros((0, 2))
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must hold finite (east, north) points")
    return arr


def _radii(value: ArrayLike | None, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    r = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if n else np.zeros(0)
    if not (np.isfinite(r).all() and (r >= 0.0).all()):
        raise ValueError("obstacle radii must be finite and >= 0")
    return r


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
    return -params.attraction_gain_per_s * (_xy(pos_xy_m, "pos_xy_m") - _xy(goal_xy_m, "goal_xy_m"))


def repulsion_force(
    pos_xy_m: ArrayLike, obstacle_xy_m: ArrayLike, params: ApfParams, *, radius_m: float = 0.0
) -> np.ndarray:
    """Eq. 27 for one obstacle, m/s: ``beta (1/rho - 1/rho0) (1/rho^2) d rho/dX`` for
    ``rho <= rho0``, else 0; ``d rho / dX`` is the unit vector from the obstacle to the ship.
    rho is measured from the obstacle's edge (``radius_m``), shifted by the collision margin
    (see the module's notes); a ship exactly on the obstacle's centre is pushed east."""
    pos = _xy(pos_xy_m, "pos_xy_m")
    obstacle = _xy(obstacle_xy_m, "obstacle_xy_m").reshape(1, 2)
    clearance = np.hypot(*(pos - obstacle[0])) - _radii(radius_m, 1)
    return _repulsions(pos, obstacle, clearance, gain=params.repulsion_gain_m4_per_s,
                       influence_m=params.influence_m, margin_m=params.collision_margin_m,
                       min_rho_m=params.min_rho_m)[0]


def virtual_repulsion_force(pos_xy_m: ArrayLike, virtual_xy_m: ArrayLike, params: ApfParams) -> np.ndarray:
    """Eq. 30 for one virtual obstacle (a point, no margin), m/s: ``beta' (1/rho' - 1/rho0')
    (1/rho'^2) d rho'/dX`` for ``rho' <= rho0'``, else 0."""
    pos = _xy(pos_xy_m, "pos_xy_m")
    vo = _xy(virtual_xy_m, "virtual_xy_m").reshape(1, 2)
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
    pos = _xy(pos_xy_m, "pos_xy_m")
    obstacles = _points(obstacles_xy_m, "obstacles_xy_m")
    virtual = _points(virtual_obstacles_xy_m, "virtual_obstacles_xy_m")
    clearance = np.hypot(*(pos - obstacles).T).reshape(-1) - _radii(radii_m, len(obstacles))
    rep = _repulsions(pos, obstacles, clearance, gain=params.repulsion_gain_m4_per_s,
                      influence_m=params.influence_m, margin_m=params.collision_margin_m,
                      min_rho_m=params.min_rho_m)
    vrep = _repulsions(pos, virtual, np.hypot(*(pos - virtual).T).reshape(-1),
                       gain=params.virtual_gain_m4_per_s, influence_m=params.virtual_influence_m,
                       margin_m=0.0, min_rho_m=params.min_rho_m)
    return ApfForces(
        attraction=attraction_force(pos, goal_xy_m, params) + _xy(goal_velocity_xy_mps, "goal_velocity_xy_mps"),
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
    pos = _xy(own_xy_m, "own_xy_m")
    peers = _points(peers_xy_m, "peers_xy_m")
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
    f = _xy(force_xy_mps, "force_xy_mps")
    magnitude = float(np.hypot(f[0], f[1]))
    if magnitude > 0.0:
        unit = f / magnitude
    else:
        unit = _unit_or(np.asarray(fallback_unit_xy, dtype=float), np.array([0.0, 1.0]))
    speed = min(max(magnitude, pace_mps), max_speed_mps)
    if course_unit_xy is not None:
        cos = float(unit @ np.asarray(course_unit_xy, dtype=float))
        speed *= max(1.0 - turn_slowdown + turn_slowdown * cos, 0.0)
    return unit * max(speed, min_speed_mps)


def _unit_or(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 1e-12 else fallback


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
    pos = _xy(pos_xy_m, "pos_xy_m")
    attraction = attraction_force(pos, goal_xy_m, params) + _xy(goal_velocity_xy_mps, "goal_velocity_xy_mps")
    forward = _unit_or(attraction, _unit_or(_xy(vel_xy_mps, "vel_xy_mps"), np.array([0.0, 1.0])))
    port = np.array([-forward[1], forward[0]])
    obstacles = _points(obstacles_xy_m, "obstacles_xy_m")
    lateral = 0.0
    if len(obstacles):
        clearance = np.hypot(*(pos - obstacles).T).reshape(-1) - _radii(radii_m, len(obstacles))
        weight = np.hypot(*_repulsions(
            pos, obstacles, clearance, gain=1.0, influence_m=params.influence_m,
            margin_m=params.collision_margin_m, min_rho_m=params.min_rho_m).T).reshape(-1)
        if weight.sum() <= 0.0:
            weight = np.ones(len(obstacles))
        lateral = float(((obstacles - pos) @ port * weight).sum() / weight.sum())
    if side is None:
        sign = -1.0 if lateral < -params.collinear_tolerance_m else 1.0
    else:
        _require(side in ("port", "starboard"), f"side must be 'port' or 'starboard', got {side!r}")
        sign = 1.0 if side == "port" else -1.0
    return pos + sign * params.virtual_offset_m * port, ("port" if sign > 0 else "starboard")


# ------------------------------------------------------------------------------------------------
# The avoidance state machine (figure 10)
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class AvoidanceState:
    """One vessel's avoidance episode; ``AvoidanceState()`` is "not avoiding"."""

    active: bool = False
    entered_t_s: float = 0.0
    #: the last time anything was within the influence distance, s
    last_in_range_t_s: float = 0.0
    #: virtual obstacles of this episode, local metres; they stay until the episode ends
    virtual_obstacles_xy_m: tuple[tuple[float, float], ...] = ()
    last_virtual_t_s: float = -math.inf
    #: the side ("port" / "starboard") of the episode's first virtual obstacle, kept for the rest
    virtual_side: str | None = None
    #: progress tracking: where the ship was when it last got ``stall_progress_m`` away from
    #: the previous such place, and when
    anchor_xy_m: tuple[float, float] = (0.0, 0.0)
    anchor_t_s: float = 0.0


@dataclass(frozen=True, kw_only=True, eq=False)
class AvoidanceCommand:
    """What to steer in avoidance: ``velocity_xy_mps`` (east, north), m/s; the forces for the log."""

    velocity_xy_mps: np.ndarray
    forces: ApfForces = field(repr=False)


def step_avoidance(
    state: AvoidanceState,
    *,
    t_s: float,
    pos_xy_m: ArrayLike,
    vel_xy_mps: ArrayLike,
    goal_xy_m: ArrayLike,
    obstacles_xy_m: ArrayLike,
    params: ApfParams,
    obstacle_radii_m: ArrayLike | None = None,
    goal_velocity_xy_mps: ArrayLike = (0.0, 0.0),
) -> tuple[AvoidanceState, AvoidanceCommand | None, tuple[AvoidanceEvent, ...]]:
    """One step of figure 10's flow. Returns ``(new_state, command, events)``; ``command`` is
    None when not in avoidance (the caller keeps its consensus command).

    - Enter when any obstacle's clearance is within ``influence_m`` (step 2).
    - In avoidance: command along ``F = F_a + sum F_r + sum F'_r`` (eq. 31) at a speed
      ``clip(max(|F|, |v_g|), min, max)`` (see ``force_to_velocity_mps``). When the ship is in figure 8's
      local minimum (``is_local_minimum``: reason "balance"), or has not got
      ``stall_progress_m`` from where it was for ``stall_window_s`` (reason "no progress"),
      and is not within ``stall_ignore_within_m`` of the goal (its lead point), add a virtual
      obstacle (``place_virtual_obstacle``, on the first one's side), at most
      ``max_virtual_obstacles`` per episode and one per ``stall_window_s`` (step 3). Virtual
      obstacles stay until the episode ends, so the ship cannot fall back into the minimum.
    - Leave when nothing has been in range for ``exit_hold_s`` (step 4): a time hysteresis,
      because the influence distance is the sensing range and nothing beyond it can be seen.
      During the hold the command is the attraction (plus any virtual obstacle).
    """
    pos = _xy(pos_xy_m, "pos_xy_m")
    goal = _xy(goal_xy_m, "goal_xy_m")
    obstacles = _points(obstacles_xy_m, "obstacles_xy_m")
    radii = _radii(obstacle_radii_m, len(obstacles))
    clearance = np.hypot(*(pos - obstacles).T).reshape(-1) - radii
    in_range = bool(np.any(clearance <= params.influence_m))
    here = (float(pos[0]), float(pos[1]))
    events: list[AvoidanceEvent] = []

    if not state.active:
        if not in_range:
            return state, None, ()
        state = AvoidanceState(active=True, entered_t_s=t_s, last_in_range_t_s=t_s,
                               anchor_xy_m=here, anchor_t_s=t_s)
        events.append(AvoidanceEntered(t_s=t_s, clearance_m=float(clearance.min())))
    elif in_range:
        state = replace(state, last_in_range_t_s=t_s)
    elif t_s - state.last_in_range_t_s >= params.exit_hold_s:
        return AvoidanceState(), None, (AvoidanceLeft(
            t_s=t_s, duration_s=t_s - state.entered_t_s,
            virtual_obstacles=len(state.virtual_obstacles_xy_m)),)

    if math.dist(here, state.anchor_xy_m) >= params.stall_progress_m:
        state = replace(state, anchor_xy_m=here, anchor_t_s=t_s)

    def forces_now(s: AvoidanceState) -> ApfForces:
        return apf_forces(pos, goal, obstacles, params, radii_m=radii,
                          virtual_obstacles_xy_m=s.virtual_obstacles_xy_m,
                          goal_velocity_xy_mps=goal_velocity_xy_mps)

    forces = forces_now(state)
    lead_distance_m = float(np.hypot(*forces.attraction)) / params.attraction_gain_per_s
    may_add = (in_range and len(state.virtual_obstacles_xy_m) < params.max_virtual_obstacles
               and t_s - state.last_virtual_t_s >= params.stall_window_s
               and lead_distance_m > params.stall_ignore_within_m)
    if may_add:
        reason = ("balance" if is_local_minimum(forces, params)
                  else "no progress" if t_s - state.anchor_t_s >= params.stall_window_s else None)
        if reason is not None:
            xy, side = place_virtual_obstacle(pos_xy_m=pos, goal_xy_m=goal, obstacles_xy_m=obstacles,
                                              radii_m=radii, params=params, vel_xy_mps=vel_xy_mps,
                                              goal_velocity_xy_mps=goal_velocity_xy_mps,
                                              side=state.virtual_side)
            vo = (float(xy[0]), float(xy[1]))
            state = replace(state, virtual_obstacles_xy_m=state.virtual_obstacles_xy_m + (vo,),
                            last_virtual_t_s=t_s, anchor_xy_m=here, anchor_t_s=t_s, virtual_side=side)
            events.append(VirtualObstacleAdded(t_s=t_s, xy_m=vo, side=side, reason=reason))
            forces = forces_now(state)

    vel = _xy(vel_xy_mps, "vel_xy_mps")
    moving = float(np.hypot(vel[0], vel[1])) >= 0.5 * params.min_speed_mps
    velocity = force_to_velocity_mps(
        forces.total, max_speed_mps=params.max_speed_mps, min_speed_mps=params.min_speed_mps,
        fallback_unit_xy=_unit_or(vel, goal - pos), course_unit_xy=_unit_or(vel, vel) if moving else None,
        pace_mps=float(np.hypot(*_xy(goal_velocity_xy_mps, "goal_velocity_xy_mps"))),
        turn_slowdown=params.turn_slowdown,
    )
    return state, AvoidanceCommand(velocity_xy_mps=velocity, forces=forces), tuple(events)


# ------------------------------------------------------------------------------------------------
# What the sensor and the chart show, as obstacle points
# ------------------------------------------------------------------------------------------------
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
    _require(math.isfinite(increment_deg) and increment_deg > 0.0, f"increment_deg must be > 0, got {increment_deg!r}")
    _require(math.isfinite(max_range_m) and max_range_m > 0.0, f"max_range_m must be > 0, got {max_range_m!r}")
    own = _xy(own_xy_m, "own_xy_m")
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
    pts = _points(points_xy_m, "points_xy_m")
    _require(math.isfinite(link_m) and link_m > 0.0, f"link_m must be > 0, got {link_m!r}")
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
    pts = _points(points_xy_m, "points_xy_m")
    own = _xy(own_xy_m, "own_xy_m")
    if len(pts) == 0:
        _require(math.isfinite(link_m) and link_m > 0.0, f"link_m must be > 0, got {link_m!r}")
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
    own = _xy(own_xy_m, "own_xy_m")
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
