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
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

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


# ------------------------------------------------------------------------------------------------
# The formation's shape in confined water: scaled, or morphed into a column (line ahead)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class FormationShape:
    """The leader's command for the formation's geometry (issue 13), and its rate of change:

    - ``scale`` in (0, 1]: every slot offset (V or column) is multiplied by it;
    - ``column`` in [0, 1]: the blend from the V (0) to the column (1, line ahead astern of the
      leader in sysid order, ``spacing_m`` apart before scaling);
    - ``scale_rate_per_s`` and ``column_rate_per_s``: their time derivatives, 1/s, fed forward
      as the slots' rate (:func:`shaped_slot_velocity_xy_mps`).

    The open-water V is ``FormationShape()``: scale 1, column 0, not changing."""

    scale: float = 1.0
    column: float = 0.0
    scale_rate_per_s: float = 0.0
    column_rate_per_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and 0.0 < self.scale <= 1.0):
            raise ValueError(f"scale must be in (0, 1], got {self.scale!r}")
        if not (math.isfinite(self.column) and 0.0 <= self.column <= 1.0):
            raise ValueError(f"column must be in [0, 1], got {self.column!r}")
        if not (math.isfinite(self.scale_rate_per_s) and math.isfinite(self.column_rate_per_s)):
            raise ValueError("the shape's rates must be finite")

    @property
    def name(self) -> str:
        """``"V"``, ``"column"`` (column >= 1) or ``"V to column"`` (between)."""
        if self.column >= 1.0:
            return "column"
        return "V" if self.column <= 0.0 else "V to column"


#: The open-water V: the scenario's slots as they are.
OPEN_WATER = FormationShape()


def column_slots_fwd_stbd_m(follower_sysids: Iterable[int], *, spacing_m: float) -> dict[int, tuple[float, float]]:
    """The column (line ahead): the followers astern of the leader in sysid order, ``spacing_m``
    apart, in the leader's wake: sysid -> (forward_m, starboard_m) = (-k * spacing_m, 0), k = 1, 2..."""
    return {sysid: (-(k + 1) * spacing_m, 0.0) for k, sysid in enumerate(sorted(follower_sysids))}


def column_at_first_rank_fwd_stbd_m(slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
                                    ) -> dict[int, tuple[float, float]]:
    """The column of these followers spaced as the formation's nearest slot is from the leader (a
    V's first rank: its ``spacing_m``), for a leader or follower built without the scenario's
    column (:func:`column_slots_fwd_stbd_m`)."""
    spacing = min((math.hypot(*v) for v in slots_fwd_stbd_m.values()), default=0.0)
    return column_slots_fwd_stbd_m(slots_fwd_stbd_m, spacing_m=spacing)


def shaped_slot_fwd_stbd_m(v_slot_fwd_stbd_m: tuple[float, float], column_slot_fwd_stbd_m: tuple[float, float],
                           shape: FormationShape) -> tuple[float, float]:
    """A slot under ``shape``, in the leader's frame (m):
    ``scale * ((1 - column) * v_slot + column * column_slot)``. The linear blend never makes two
    slots meet on the way (a V slot and a column slot differ in the starboard offset)."""
    s, c = shape.scale, shape.column
    return (s * ((1.0 - c) * v_slot_fwd_stbd_m[0] + c * column_slot_fwd_stbd_m[0]),
            s * ((1.0 - c) * v_slot_fwd_stbd_m[1] + c * column_slot_fwd_stbd_m[1]))


def shaped_slots_fwd_stbd_m(formation: FormationConfig, follower_sysids: Iterable[int],
                            shape: FormationShape) -> dict[int, tuple[float, float]]:
    """Every follower's slot under ``shape`` (leader frame, m): the scenario's slots
    (:func:`formation_slots_fwd_stbd_m`) blended toward the column of ``formation.spacing_m``
    and scaled."""
    ids = sorted(follower_sysids)
    v = formation_slots_fwd_stbd_m(formation, ids)
    col = column_slots_fwd_stbd_m(ids, spacing_m=formation.spacing_m)
    return {s: shaped_slot_fwd_stbd_m(v[s], col[s], shape) for s in ids}


def shaped_slot_velocity_xy_mps(v_slot_fwd_stbd_m: tuple[float, float], column_slot_fwd_stbd_m: tuple[float, float],
                                shape: FormationShape, leader_course_rad: float,
                                leader_turn_rate_radps: float) -> np.ndarray:
    """The rate of change of the shaped slot's offset in the local frame (m/s): the swing with
    the leader's turn (:func:`slot_velocity_xy_mps`) plus the shape's own change,
    ``d/dt [s ((1-c) v + c col)] = s' ((1-c) v + c col) + s c' (col - v)``, rotated with the
    leader's course."""
    slot = shaped_slot_fwd_stbd_m(v_slot_fwd_stbd_m, column_slot_fwd_stbd_m, shape)
    s, c = shape.scale, shape.column
    ds, dc = shape.scale_rate_per_s, shape.column_rate_per_s
    rate_fwd = ds * ((1.0 - c) * v_slot_fwd_stbd_m[0] + c * column_slot_fwd_stbd_m[0]) \
        + s * dc * (column_slot_fwd_stbd_m[0] - v_slot_fwd_stbd_m[0])
    rate_stbd = ds * ((1.0 - c) * v_slot_fwd_stbd_m[1] + c * column_slot_fwd_stbd_m[1]) \
        + s * dc * (column_slot_fwd_stbd_m[1] - v_slot_fwd_stbd_m[1])
    return (slot_velocity_xy_mps(slot, leader_course_rad, leader_turn_rate_radps)
            + slot_offset_xy_m((rate_fwd, rate_stbd), leader_course_rad))


def least_slot_separation_m(slots_fwd_stbd_m: Iterable[tuple[float, float]]) -> float:
    """The least distance between two of the slots or a slot and the leader (at (0, 0)), m
    (inf for none): how close the formation itself puts two hulls."""
    pts = np.vstack(([(0.0, 0.0)], np.asarray(list(slots_fwd_stbd_m), dtype=float).reshape(-1, 2)))
    gaps = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    return float(gaps[np.triu_indices(len(pts), k=1)].min(initial=np.inf))
