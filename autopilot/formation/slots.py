"""The formation's slot geometry: each follower's slot in the leader's frame (paper sec. III, the
expected relative positions eta of eq. 22) and its offset, rotated with the leader's course,
in the local frame. The consensus law (:mod:`autopilot.formation.consensus`) drives every
follower to its slot; the simulator and the ground side measure slot errors with the same
geometry.

Leader frame: ``forward`` along the leader's course, ``starboard`` to its right. A V with
``wing_angle_deg`` between its wings puts each wing at half that angle off the leader's wake.
Followers take places by sysid order, alternating starboard and port and filling rank 1 before
rank 2: with the paper's graph (eq. 19, ``listens_to = {2=[1], 3=[1,2], 4=[2], 5=[3,4]}``)
sysid 2 leads the starboard wing, 3 the port wing, 4 and 5 follow them.

Local frame: x east, y north, metres; courses in radians clockwise from north.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from autopilot.scenario import FormationConfig


def v_slots_fwd_stbd_m(
    follower_sysids: Iterable[int], *, wing_angle_deg: float, spacing_m: float
) -> dict[int, tuple[float, float]]:
    """Slots of a V: sysid -> (forward_m, starboard_m) in the leader's frame (forward < 0:
    astern of the leader). Rank r sits r * spacing_m from the leader along its wing."""
    half_rad = math.radians(wing_angle_deg) / 2.0
    slots = {}
    for i, sysid in enumerate(sorted(follower_sysids)):
        rank = i // 2 + 1
        side = 1.0 if i % 2 == 0 else -1.0  # starboard first
        slots[sysid] = (-rank * spacing_m * math.cos(half_rad), side * rank * spacing_m * math.sin(half_rad))
    return slots


def formation_slots_fwd_stbd_m(
    formation: FormationConfig, follower_sysids: Iterable[int]
) -> dict[int, tuple[float, float]]:
    """The scenario's slots: its explicit ``slots_fwd_stbd_m`` if given, else the V."""
    if formation.slots_fwd_stbd_m:
        return dict(formation.slots_fwd_stbd_m)
    return v_slots_fwd_stbd_m(
        follower_sysids, wing_angle_deg=formation.wing_angle_deg, spacing_m=formation.spacing_m
    )


def slot_offset_xy_m(slot_fwd_stbd_m: tuple[float, float], leader_course_rad: float) -> np.ndarray:
    """A slot's offset from the leader in the local frame (x east, y north), metres, for a
    leader on ``leader_course_rad`` (clockwise from north)."""
    fwd, stbd = slot_fwd_stbd_m
    s, c = math.sin(leader_course_rad), math.cos(leader_course_rad)
    # forward unit (sin, cos); starboard unit (cos, -sin)
    return np.array([fwd * s + stbd * c, fwd * c - stbd * s])


def slot_velocity_xy_mps(
    slot_fwd_stbd_m: tuple[float, float], leader_course_rad: float, leader_turn_rate_radps: float
) -> np.ndarray:
    """The rate of change of ``slot_offset_xy_m`` (eta_i') while the leader turns at
    ``leader_turn_rate_radps`` (clockwise positive), m/s in the local frame: the slot swings
    round the leader. Feed it to ``consensus_velocity_mps`` as ``own_slot_velocity_xy_mps``."""
    fwd, stbd = slot_fwd_stbd_m
    s, c = math.sin(leader_course_rad), math.cos(leader_course_rad)
    return leader_turn_rate_radps * np.array([fwd * c - stbd * s, -fwd * s - stbd * c])
