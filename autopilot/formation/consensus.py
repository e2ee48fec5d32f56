"""The consensus law that drives every follower to its slot (paper eq. 19-23; the slots
themselves: :mod:`autopilot.formation.slots`), the follower's fallbacks when its neighbours
are stale, the leader's estimated rate of turn and its pace.

Local frame: x east, y north, metres; velocities (east, north) in m/s; courses
in radians clockwise from north. The laws are pure functions (state and parameters in, command
out); nothing here keeps state between calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.events import FormationChoice, FormationSource
from autopilot.formation.slots import slot_offset_xy_m, slot_velocity_xy_mps
from autopilot.formation.vectors import as_points, as_xy, require_positive
from autopilot.geo import course_of, wrap_pi
from autopilot.units import KNOT_MPS


# ------------------------------------------------------------------------------------------------
# The communication graph (paper sec. III.B.2, eq. 19-21)
# ------------------------------------------------------------------------------------------------
def graph_matrices(
    listens_to: Mapping[int, Iterable[int]], sysids: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weight, in-degree and Laplacian matrices ``(A, D, L)`` of the directed graph
    (paper eq. 19, 20, 21), rows and columns in the order of ``sysids``.

    ``a_ij = 1`` when vessel ``sysids[i]`` listens to ``sysids[j]`` (information flows from j
    to i), else 0; ``D = diag(sum_j a_ij)`` the in-degrees; ``L = D - A``. A vessel absent from
    ``listens_to`` (the leader) has an all-zero row. Raises ``ValueError`` on a repeated sysid,
    an edge to or from a vessel not in ``sysids``, or a self-loop.
    """
    order = [int(s) for s in sysids]
    index = {s: k for k, s in enumerate(order)}
    if len(index) != len(order):
        raise ValueError(f"sysids must be distinct, got {order}")
    n = len(order)
    a = np.zeros((n, n))
    for i, targets in listens_to.items():
        if i not in index:
            raise ValueError(f"listens_to names vessel {i}, which is not among sysids {order}")
        for j in targets:
            if j not in index:
                raise ValueError(f"vessel {i} listens to {j}, which is not among sysids {order}")
            if j == i:
                raise ValueError(f"vessel {i} cannot listen to itself")
            a[index[i], index[j]] = 1.0
    d = np.diag(a.sum(axis=1))
    return a, d, d - a


# ------------------------------------------------------------------------------------------------
# Consensus formation control (paper sec. III.B.2, eq. 22-23)
# ------------------------------------------------------------------------------------------------
#: A follower's speed limit by default, m/s: the paper's followers may sprint to 25 kn (sec. V.A.3);
#: the consensus law's and the avoidance's limit alike (both are FORM_SPD_MAX).
FOLLOWER_MAX_SPEED_MPS = 25.0 * KNOT_MPS


@dataclass(frozen=True, kw_only=True)
class FormationGains:
    """Gains and limits of the consensus law.

    The defaults bring the paper's Table 1 fleet (15 kn vessels, followers allowed to sprint
    to 25 kn) into a 20 m tolerance of its V in 10.1 minutes as single integrators, and in
    about 10 minutes in closed loop with the simulator's hulls (``tests/test_formation_e2e.py``);
    the paper's Fig. 18 shows about 12 minutes, which k = 0.007 gives (11.45 min). k = 0.008
    is the tuned default because with the obstacles of sec. V.B.1 the follower that stalls in
    front of one (figure 25) must also be back in its slot before the leader reaches the goal
    (about 14 minutes, as the paper has it): see ``tests/test_formation.py`` and the README.
    """

    #: k of the law, 1/s: the relative-position error decays at this rate per unit in-degree
    consensus_gain_per_s: float = 0.008
    #: a follower's speed limit (the paper's "maximum speed limit" of sec. V.A.3), m/s
    max_speed_mps: float = FOLLOWER_MAX_SPEED_MPS
    #: below this commanded speed ``velocity_to_setpoints`` keeps the fallback course, m/s
    still_below_mps: float = 0.05

    def __post_init__(self) -> None:
        require_positive("consensus_gain_per_s", self.consensus_gain_per_s)
        require_positive("max_speed_mps", self.max_speed_mps)
        if not (math.isfinite(self.still_below_mps) and 0.0 <= self.still_below_mps < self.max_speed_mps):
            raise ValueError(
                f"still_below_mps must be in [0, max_speed_mps = {self.max_speed_mps:g}), got {self.still_below_mps!r}"
            )


    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "FormationGains":
        """The gains of the vessel parameters in force (``autopilot.vessel.params``:
        :data:`FORMATION_PARAM_NAMES`). Raises ValueError as the constructor does."""
        return cls(**{f: float(params[name]) for f, name in FORMATION_PARAM_NAMES.items()})


#: FormationGains field -> the vessel parameter (autopilot.vessel.params) it is built from.
FORMATION_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "consensus_gain_per_s": "FORM_K",
    "max_speed_mps": "FORM_SPD_MAX",
})


def saturate_velocity_mps(v_xy_mps: ArrayLike, max_speed_mps: float) -> np.ndarray:
    """``v`` scaled down to ``max_speed_mps`` if faster, direction kept (m/s, local frame)."""
    v = np.asarray(v_xy_mps, dtype=float)
    speed = float(np.hypot(v[0], v[1]))
    return v * (max_speed_mps / speed) if speed > max_speed_mps else v.copy()


def consensus_velocity_mps(
    *,
    own_xy_m: ArrayLike,
    own_slot_xy_m: ArrayLike,
    neighbours_xy_m: ArrayLike,
    neighbours_slot_xy_m: ArrayLike,
    leader_velocity_xy_mps: ArrayLike,
    gain_per_s: float,
    max_speed_mps: float,
    own_slot_velocity_xy_mps: ArrayLike = (0.0, 0.0),
) -> np.ndarray:
    """Follower i's commanded velocity (east, north), m/s, from what it knows locally:

        v_i = v_L + eta_i' - k * sum_j a_ij ((x_i - eta_i) - (x_j - eta_j)),   saturated

    over the vessels j that i listens to (``a_ij = 1``; pass only the fresh ones). Positions
    ``x`` are local metres (x east, y north); ``eta`` are the slot offsets from the leader in
    the local frame, already rotated with the leader's course (``slot_offset_xy_m``); the
    leader's own eta is (0, 0). ``v_L`` is the leader's velocity fed forward (local frame,
    m/s), ``k = gain_per_s`` (1/s). Saturation scales the vector down to ``max_speed_mps``
    and keeps its direction.

    This is the paper's eq. 22-23: the term in the sum is the edge error
    ``e_ij = x_i - x_j - (eta_i - eta_j)`` of eq. 22, and the sum is row i of ``-L x`` with
    the offsets removed (eq. 23). With the formation's desired positions ``x_i* = x_L + eta_i``
    and ``xi_i = x_i - x_i*`` the closed loop of single integrators (unsaturated, straight
    leader) is ``xi' = -k L_f xi``, ``L_f`` the followers' block of L. When the graph has a
    spanning tree rooted at the leader every eigenvalue of ``L_f`` has a positive real part,
    so every error converges to zero (Ren & Beard, IEEE TAC 50(5), 2005). A turning leader
    swings the slots round: ``own_slot_velocity_xy_mps`` is ``eta_i'`` (``slot_velocity_xy_mps``),
    fed forward so that the same error dynamics hold with time-varying offsets (Ren 2007);
    left at zero, the errors lag by about ``|eta_i'| / k`` while the leader turns.
    """
    x_i = as_xy(own_xy_m, "own_xy_m")
    eta_i = as_xy(own_slot_xy_m, "own_slot_xy_m")
    x_j = as_points(neighbours_xy_m, "neighbours_xy_m")
    eta_j = as_points(neighbours_slot_xy_m, "neighbours_slot_xy_m")
    if len(x_j) == 0:
        raise ValueError("consensus needs at least one neighbour (see choose_formation_source)")
    if x_j.shape != eta_j.shape:
        raise ValueError(f"{len(x_j)} neighbour positions but {len(eta_j)} neighbour slots")
    require_positive("gain_per_s", gain_per_s)
    require_positive("max_speed_mps", max_speed_mps)
    v_leader = as_xy(leader_velocity_xy_mps, "leader_velocity_xy_mps")
    eta_rate = as_xy(own_slot_velocity_xy_mps, "own_slot_velocity_xy_mps")
    error_sum = ((x_i - eta_i) - (x_j - eta_j)).sum(axis=0)
    return saturate_velocity_mps(v_leader + eta_rate - gain_per_s * error_sum, max_speed_mps)


def slot_tracking_velocity_mps(
    *,
    own_xy_m: ArrayLike,
    own_slot_xy_m: ArrayLike,
    leader_xy_m: ArrayLike,
    leader_velocity_xy_mps: ArrayLike,
    gain_per_s: float,
    max_speed_mps: float,
    own_slot_velocity_xy_mps: ArrayLike = (0.0, 0.0),
) -> np.ndarray:
    """The fallback law when every neighbour is stale: the consensus law with the leader as
    the only neighbour, ``v_i = v_L + eta_i' - k ((x_i - eta_i) - x_L)``, saturated (m/s,
    local frame).
    ``leader_xy_m`` / ``leader_velocity_xy_mps`` are the leader's last known state or its state
    propagated along its route (``propagate_along_route``)."""
    return consensus_velocity_mps(
        own_xy_m=own_xy_m,
        own_slot_xy_m=own_slot_xy_m,
        neighbours_xy_m=[leader_xy_m],
        neighbours_slot_xy_m=[(0.0, 0.0)],
        leader_velocity_xy_mps=leader_velocity_xy_mps,
        gain_per_s=gain_per_s,
        max_speed_mps=max_speed_mps,
        own_slot_velocity_xy_mps=own_slot_velocity_xy_mps,
    )


def velocity_to_setpoints(
    v_cmd_xy_mps: ArrayLike, *, fallback_course_rad: float, still_below_mps: float = 0.05
) -> tuple[float, float]:
    """Heading and speed setpoints ``(course_rad, speed_mps)`` for the vessel's own course and
    speed controllers from a commanded velocity (east, north), m/s. The course is clockwise
    from north in [-pi, pi). Below ``still_below_mps`` the direction is meaningless, so the
    course is ``fallback_course_rad`` (e.g. the present heading) and the speed the one asked."""
    v = as_xy(v_cmd_xy_mps, "v_cmd_xy_mps")
    speed = float(np.hypot(v[0], v[1]))
    if speed < still_below_mps:
        return wrap_pi(fallback_course_rad), speed
    return course_of(v[0], v[1]), speed


def choose_formation_source(
    *,
    listens_to: Iterable[int],
    fresh_sysids: Iterable[int],
    leader_sysid: int,
    leader_last_known: bool,
    route_known: bool,
) -> FormationChoice:
    """Pick the law a follower uses now, in order of preference (issue 5 item 4):

    CONSENSUS over the fresh vessels among those it ``listens_to``; else LEADER_ONLY if the
    leader is in ``fresh_sysids`` although not a neighbour; else ROUTE_DEAD_RECKONING if it
    has the leader's last known state and route; else NONE. The leader's velocity, which every
    law feeds forward, comes from the leader's peer entry when fresh, else from the route.
    """
    fresh = set(fresh_sysids)
    neighbours = tuple(sorted(set(listens_to)))
    live = tuple(j for j in neighbours if j in fresh)
    stale = tuple(j for j in neighbours if j not in fresh)
    if live:
        return FormationChoice(source=FormationSource.CONSENSUS, neighbours=live, stale=stale)
    if leader_sysid in fresh:
        return FormationChoice(source=FormationSource.LEADER_ONLY, neighbours=(), stale=stale)
    if leader_last_known and route_known:
        return FormationChoice(source=FormationSource.ROUTE_DEAD_RECKONING, neighbours=(), stale=stale)
    return FormationChoice(source=FormationSource.NONE, neighbours=(), stale=stale)


def propagate_along_route(
    *,
    last_xy_m: ArrayLike,
    elapsed_s: float,
    speed_mps: float,
    route_xy_m: ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """The leader's estimated ``(position_xy_m, velocity_xy_mps)`` ``elapsed_s`` after it was
    last known at ``last_xy_m``, sailing the polyline ``route_xy_m`` (N x 2 local metres,
    N >= 1) at ``speed_mps``: its last position is projected onto the route, moved on by
    ``speed * elapsed`` along it, and the velocity is along the leg reached. At the route's
    end it stops there (velocity zero)."""
    p = as_xy(last_xy_m, "last_xy_m")
    route = as_points(route_xy_m, "route_xy_m")
    if len(route) == 0:
        raise ValueError("route_xy_m needs at least one point")
    if not (math.isfinite(elapsed_s) and elapsed_s >= 0.0 and math.isfinite(speed_mps) and speed_mps >= 0.0):
        raise ValueError(f"elapsed_s and speed_mps must be finite and >= 0, got {elapsed_s!r}, {speed_mps!r}")
    if len(route) == 1:
        return route[0].copy(), np.zeros(2)
    starts, ends = route[:-1], route[1:]
    legs = ends - starts
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(lengths)))
    # projection of p on every leg; the nearest foot gives the arc length travelled so far
    safe = np.where(lengths > 0.0, lengths, 1.0)
    frac = np.clip(((p - starts) * legs).sum(axis=1) / safe**2, 0.0, 1.0)
    feet = starts + frac[:, None] * legs
    leg = int(np.argmin(np.hypot(*(feet - p).T)))
    s = cum[leg] + frac[leg] * lengths[leg] + speed_mps * elapsed_s
    if s >= cum[-1]:
        return route[-1].copy(), np.zeros(2)
    k = int(np.searchsorted(cum, s, side="right") - 1)
    k = min(max(k, 0), len(lengths) - 1)
    unit = legs[k] / lengths[k]
    return starts[k] + (s - cum[k]) * unit, speed_mps * unit


# ------------------------------------------------------------------------------------------------
# The leader as the followers see it: its course over ground, its rate of turn, its pace
# ------------------------------------------------------------------------------------------------
#: Below this speed over ground the course is the heading (the slots' rule: autopilot.mavlink.hil's
#: NavState.course_rad, and the simulator's ground-truth slot_error_m), m/s.
COURSE_MIN_SPEED_MPS = 0.05


def course_over_ground_rad(velocity_xy_mps: ArrayLike, heading_rad: float,
                           *, still_below_mps: float = COURSE_MIN_SPEED_MPS) -> float:
    """Course over ground (radians clockwise from north, in [-pi, pi)) of a velocity (east,
    north) in m/s; ``heading_rad`` below ``still_below_mps``. The leader's course by this rule
    is what the slots rotate with."""
    vx, vy = float(velocity_xy_mps[0]), float(velocity_xy_mps[1])
    if math.hypot(vx, vy) < still_below_mps:
        return wrap_pi(heading_rad)
    return course_of(vx, vy)


@dataclass(frozen=True, kw_only=True)
class TurnRateEstimate:
    """The leader's rate of turn estimated from its successive courses over ground: the course
    differences over the time between two reports, low-pass filtered (first order, time
    constant ``time_constant_s``):

        r_k = r_(k-1) + dt / (tau + dt) * (wrap(chi_k - chi_(k-1)) / dt - r_(k-1))

    rad/s, clockwise positive. Below ``min_speed_mps`` the course means nothing and the
    estimate decays toward 0. Feed ``rate_radps`` to :func:`slot_velocity_xy_mps`."""

    rate_radps: float = 0.0
    course_rad: float | None = None
    time_s: float | None = None

    def update(self, *, course_rad: float, speed_mps: float, time_s: float, time_constant_s: float,
               min_speed_mps: float = 0.5) -> "TurnRateEstimate":
        """The estimate after a report of the leader's course at ``time_s`` (seconds); a report
        no newer than the last changes nothing."""
        if self.time_s is None or self.course_rad is None:
            return TurnRateEstimate(rate_radps=0.0, course_rad=course_rad, time_s=time_s)
        dt = time_s - self.time_s
        if not dt > 0.0:
            return self
        measured = wrap_pi(course_rad - self.course_rad) / dt if speed_mps >= min_speed_mps else 0.0
        alpha = dt / (time_constant_s + dt)
        return TurnRateEstimate(rate_radps=self.rate_radps + alpha * (measured - self.rate_radps),
                                course_rad=course_rad, time_s=time_s)


def leader_pace_factor(*, slot_errors_m: Iterable[float], pace_per_m: float, min_factor: float,
                       tolerance_m: float = 0.0) -> float:
    """The fraction of its cruise speed the leader sails at while its followers form up (issue 5
    item 8): ``clip(1 - pace_per_m * max(e_max - tolerance_m, 0), min_factor, 1)`` with
    ``e_max`` the largest slot error (metres) among the followers it hears. ``pace_per_m = 0``
    (or no follower heard) is 1: full cruise speed."""
    worst = max((float(e) for e in slot_errors_m), default=0.0)
    if pace_per_m <= 0.0 or not math.isfinite(worst):
        return 1.0
    return float(min(1.0, max(min_factor, 1.0 - pace_per_m * max(worst - tolerance_m, 0.0))))


# ------------------------------------------------------------------------------------------------
# Closed-loop helper for tests and measurements: single-integrator followers, straight leader
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class ConsensusRun:
    """A simulated run: ``t_s`` (n,) and, per follower sysid, its slot error ``|x_i - x_i*|``
    in metres (n,) and its track (n, 2)."""

    t_s: np.ndarray
    errors_m: Mapping[int, np.ndarray]
    tracks_xy_m: Mapping[int, np.ndarray]
    leader_track_xy_m: np.ndarray

    def max_error_m(self) -> np.ndarray:
        """The largest follower error at each time, metres."""
        return np.max(np.vstack(list(self.errors_m.values())), axis=0)

    def time_within_s(self, tolerance_m: float) -> float | None:
        """The first time after which every follower stays within ``tolerance_m`` of its slot
        to the end of the run (``metrics.json``'s ``formation_converged_s``); None if never."""
        outside = np.nonzero(self.max_error_m() > tolerance_m)[0]
        if len(outside) == 0:
            return float(self.t_s[0])
        last = int(outside[-1])
        return None if last + 1 >= len(self.t_s) else float(self.t_s[last + 1])


def simulate_consensus(
    *,
    leader_xy_m: ArrayLike,
    leader_velocity_xy_mps: ArrayLike,
    followers_xy_m: Mapping[int, ArrayLike],
    slots_fwd_stbd_m: Mapping[int, tuple[float, float]],
    listens_to: Mapping[int, Iterable[int]],
    leader_sysid: int = 1,
    gains: FormationGains = FormationGains(),
    duration_s: float,
    step_s: float = 1.0,
    leader_turn_rate_radps: float = 0.0,
    feed_forward_slot_rate: bool = True,
) -> ConsensusRun:
    """Integrate (forward Euler) followers as single integrators ``x_i' = v_i`` under
    ``consensus_velocity_mps``, every vessel hearing its neighbours' exact states. The leader
    starts with ``leader_velocity_xy_mps`` and keeps its speed, its course turning at
    ``leader_turn_rate_radps`` (0: a straight line); the slots rotate with its course, and their
    rate is fed forward when ``feed_forward_slot_rate``."""
    v0 = as_xy(leader_velocity_xy_mps, "leader_velocity_xy_mps")
    speed_mps, course_rad = float(np.hypot(v0[0], v0[1])), course_of(v0[0], v0[1])
    x = {s: as_xy(p, f"followers_xy_m[{s}]").copy() for s, p in followers_xy_m.items()}
    x_leader = as_xy(leader_xy_m, "leader_xy_m").copy()
    n = int(round(duration_s / step_s)) + 1
    t = np.arange(n) * step_s
    errors = {s: np.empty(n) for s in x}
    tracks = {s: np.empty((n, 2)) for s in x}
    leader_track = np.empty((n, 2))
    zero = np.zeros(2)
    for k in range(n):
        eta = {s: slot_offset_xy_m(slots_fwd_stbd_m[s], course_rad) for s in x} | {leader_sysid: zero}
        leader_track[k] = x_leader
        for s in x:
            tracks[s][k] = x[s]
            errors[s][k] = float(np.hypot(*(x[s] - x_leader - eta[s])))
        if k == n - 1:
            break
        v_leader = speed_mps * np.array([math.sin(course_rad), math.cos(course_rad)])
        v = {}
        for s in x:
            nbrs = tuple(listens_to[s])
            rate = (slot_velocity_xy_mps(slots_fwd_stbd_m[s], course_rad, leader_turn_rate_radps)
                    if feed_forward_slot_rate else zero)
            v[s] = consensus_velocity_mps(
                own_xy_m=x[s], own_slot_xy_m=eta[s],
                neighbours_xy_m=[x_leader if j == leader_sysid else x[j] for j in nbrs],
                neighbours_slot_xy_m=[eta[j] for j in nbrs],
                leader_velocity_xy_mps=v_leader, own_slot_velocity_xy_mps=rate,
                gain_per_s=gains.consensus_gain_per_s, max_speed_mps=gains.max_speed_mps,
            )
        for s in x:
            x[s] = x[s] + step_s * v[s]
        x_leader = x_leader + step_s * v_leader
        course_rad = wrap_pi(course_rad + step_s * leader_turn_rate_radps)
    return ConsensusRun(t_s=t, errors_m=errors, tracks_xy_m=tracks, leader_track_xy_m=leader_track)
