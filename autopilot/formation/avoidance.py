"""The avoidance episode of the improved APF (paper sec. IV, figure 10): a small state machine
held as immutable data (:class:`AvoidanceState`), stepped by the pure function
:func:`step_avoidance`, which returns the command to steer (the field of
:mod:`autopilot.formation.apf`) and the episode's events (:mod:`autopilot.formation.events`)
for STATUSTEXT and the log.

Local frame, x east, y north, metres; velocities (east, north) in m/s; times the vessel's
simulation seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.apf import (
    ApfForces, ApfParams, apf_forces, force_to_velocity_mps, is_local_minimum, merged_obstacles,
    place_virtual_obstacle,
)
from autopilot.formation.events import AvoidanceEntered, AvoidanceEvent, AvoidanceLeft, VirtualObstacleAdded
from autopilot.formation.vectors import as_xy, unit_or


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
    pos = as_xy(pos_xy_m, "pos_xy_m")
    goal = as_xy(goal_xy_m, "goal_xy_m")
    # the narrow-gap trap: two obstacles too close to pass between are one (merged_obstacles)
    obstacles, radii = merged_obstacles(pos, obstacles_xy_m, obstacle_radii_m, gap_m=params.merge_gap_m)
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

    vel = as_xy(vel_xy_mps, "vel_xy_mps")
    moving = float(np.hypot(vel[0], vel[1])) >= 0.5 * params.min_speed_mps
    velocity = force_to_velocity_mps(
        forces.total, max_speed_mps=params.max_speed_mps, min_speed_mps=params.min_speed_mps,
        fallback_unit_xy=unit_or(vel, goal - pos), course_unit_xy=unit_or(vel, vel) if moving else None,
        pace_mps=float(np.hypot(*as_xy(goal_velocity_xy_mps, "goal_velocity_xy_mps"))),
        turn_slowdown=params.turn_slowdown,
    )
    return state, AvoidanceCommand(velocity_xy_mps=velocity, forces=forces), tuple(events)
