"""The leader's shape schedule (issue 13): the formation's scale and its blend to a column
commanded along the route so that every slot stays in safe water, reached ``FORM_LOOKAHEAD``
before it is needed and changed no faster than ``FORM_SLOT_SPD``.

**The morph path** (:class:`ShapePath`): one scalar, the morph time ``q`` in seconds. For
``q in [0, T_scale]`` the V shrinks, ``scale = 1 - (1 - s_min) q / T_scale``; for
``q in [T_scale, T_scale + T_col]`` the scale stays ``s_min`` and the V blends into the column,
``column = (q - T_scale) / T_col`` (:func:`autopilot.formation.slots.shaped_slot_fwd_stbd_m`).
With ``q`` moving at most 1 s per s the fastest slot moves at ``v_max = FORM_SLOT_SPD``
relative to the leader: ``T_scale = (1 - s_min) max_i |v_i| / v_max`` and
``T_col = s_min max_i |col_i - v_i| / v_max`` (``v_i``, ``col_i`` the V and column slots, m).

**What fits** (:func:`required_morph_s`): at each station ``sigma`` of the route
(:func:`autopilot.formation.channel.route_stations`, every ~20 m or a chart cell), ``q_req(sigma)``
is the least ``q`` whose shape fits with the leader there, among the scaled Vs (a grid of 0.01
in scale) and the column (the blends between them are the way from one to the other, not
targets: when even ``s_min`` does not fit, the formation becomes the column): every shaped slot ``(f, s)`` has its lateral offset within the free width on its
side at its own station ``sigma + f``, ``|s| <= width(sigma + f) - FORM_LAND_SAFE``
(:func:`autopilot.formation.channel.free_widths_m`), and its rigid position about the leader
(route point and route course at ``sigma``) at least ``FORM_LAND_SAFE`` from land and from the
found obstacles' edges; ``q_max = T_scale + T_col`` (the column) where nothing fits. Computed
once per route and per newly found obstacle, vectorised.

**Just in time** (:func:`morph_target_s`): with the leader at arc length ``sigma_0`` and
``tau(sigma) = (sigma - sigma_0) / CRUISE_SPEED`` the time to get to ``sigma``,

    q_target = max over sigma >= sigma_0 of [ q_req(sigma) - max(tau(sigma) - FORM_LOOKAHEAD, 0) ]

so that ``q``, moving toward it at 1 s per s (:func:`next_morph_s`), reaches ``q_req(sigma)``
``FORM_LOOKAHEAD`` before the leader is at ``sigma``; only the window ``tau <= FORM_LOOKAHEAD +
q_max`` can matter. ``FORM_ADAPT = 0``: ``q = 0``, the open-water V everywhere.

**Events** (:func:`shape_events`): a :class:`autopilot.formation.events.FormationShapeChanged`
when the commanded scale crosses a multiple of 0.1 (either way) or comes down to ``s_min``, when
the column is reached or left, and when the whole V is back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from autopilot.formation.channel import RouteStations, clearance_m, free_widths_m, interpolate_along, route_stations
from autopilot.formation.events import FormationShapeChanged
from autopilot.formation.slots import OPEN_WATER, FormationShape
from autopilot.navigation.chart import Chart

Point = tuple[float, float]
#: Stations along the route at least this far apart (or a chart cell, if larger), m.
STATION_SPACING_M = 20.0
#: The longest step q takes at once, s (the navigation states come every 0.1-0.2 s).
MAX_STEP_S = 1.0
#: The grid of shapes tried for q_req: steps of scale (then the column).
SCALE_GRID_STEP = 0.01


@dataclass(frozen=True, kw_only=True)
class ShapeParams:
    """The schedule's parameters (vessel parameters :data:`SHAPE_PARAM_NAMES`): ``adapt`` (0: the
    open-water V everywhere), ``scale_min`` s_min (1), ``land_safe_m`` every slot's least clearance
    from land and found obstacles (m), ``lookahead_s`` the shape is reached this long before it
    is needed (s), ``slot_speed_mps`` the fastest a slot moves relative to the leader (m/s)."""

    adapt: int = 1
    scale_min: float = 0.5
    land_safe_m: float = 60.0
    lookahead_s: float = 60.0
    slot_speed_mps: float = 1.0

    def __post_init__(self) -> None:
        if self.adapt not in (0, 1):
            raise ValueError(f"adapt must be 0 or 1, got {self.adapt!r}")
        if not (math.isfinite(self.scale_min) and 0.0 < self.scale_min <= 1.0):
            raise ValueError(f"scale_min must be in (0, 1], got {self.scale_min!r}")
        for name in ("land_safe_m", "lookahead_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.slot_speed_mps) and self.slot_speed_mps > 0.0):
            raise ValueError(f"slot_speed_mps must be positive, got {self.slot_speed_mps!r}")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "ShapeParams":
        """From the vessel parameters in force (:data:`SHAPE_PARAM_NAMES`)."""
        values: dict[str, float | int] = {f: float(params[name]) for f, name in SHAPE_PARAM_NAMES.items()}
        values["adapt"] = int(values["adapt"])
        return cls(**values)


#: ShapeParams field -> the vessel parameter (autopilot.vessel.params) it is built from.
SHAPE_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "adapt": "FORM_ADAPT",
    "scale_min": "FORM_SCL_MIN",
    "land_safe_m": "FORM_LAND_SAFE",
    "lookahead_s": "FORM_LOOKAHEAD",
    "slot_speed_mps": "FORM_SLOT_SPD",
})


@dataclass(frozen=True, kw_only=True, eq=False)
class ShapePath:
    """The morph path q -> shape (see the module's docstring). ``v_slots_fwd_stbd_m`` and
    ``column_slots_fwd_stbd_m``: every follower's V and column slot (leader frame, m)."""

    v_slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    column_slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    scale_min: float
    slot_speed_mps: float
    t_scale_s: float = field(init=False)
    t_column_s: float = field(init=False)

    def __post_init__(self) -> None:
        ids = sorted(self.v_slots_fwd_stbd_m)
        v = np.array([self.v_slots_fwd_stbd_m[s] for s in ids], dtype=float).reshape(-1, 2)
        col = np.array([self.column_slots_fwd_stbd_m[s] for s in ids], dtype=float).reshape(-1, 2)
        reach_m = float(np.hypot(v[:, 0], v[:, 1]).max(initial=0.0))
        blend_m = float(np.hypot(*(col - v).T).max(initial=0.0)) if len(v) else 0.0
        object.__setattr__(self, "t_scale_s", (1.0 - self.scale_min) * reach_m / self.slot_speed_mps)
        object.__setattr__(self, "t_column_s", self.scale_min * blend_m / self.slot_speed_mps)

    @property
    def q_max_s(self) -> float:
        """The column's morph time (the end of the path), s."""
        return self.t_scale_s + self.t_column_s

    def scale_column(self, q_s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(scale, column) at morph times ``q_s`` (clipped to [0, q_max])."""
        q = np.clip(np.asarray(q_s, dtype=float), 0.0, self.q_max_s)
        ts, tc = self.t_scale_s, self.t_column_s
        end = q >= self.q_max_s - 1e-9  # (exactly the column there, whatever the rounding)
        scale = np.where(q >= ts - 1e-9, self.scale_min, 1.0 - (1.0 - self.scale_min) * q / max(ts, 1e-12))
        column = np.where(end & (self.q_max_s > 0.0), 1.0, np.clip((q - ts) / max(tc, 1e-12), 0.0, 1.0))
        return scale, column

    def shape(self, q_s: float, *, q_before_s: float | None = None, dt_s: float = 0.0) -> FormationShape:
        """The shape at ``q_s``; its rates from the step from ``q_before_s`` over ``dt_s``."""
        scale, column = (float(x) for x in self.scale_column(q_s))
        if q_before_s is None or not dt_s > 0.0:
            return FormationShape(scale=scale, column=column)
        scale0, column0 = (float(x) for x in self.scale_column(q_before_s))
        return FormationShape(scale=scale, column=column, scale_rate_per_s=(scale - scale0) / dt_s,
                              column_rate_per_s=(column - column0) / dt_s)

    def q_grid_s(self) -> np.ndarray:
        """The morph times tried for q_req: the scaled Vs in 0.01 steps of scale, then the column
        (the blends between are the way there, never a target: the issue's "a change of shape to
        a column" when even s_min does not fit)."""
        n_scale = max(1, int(math.ceil((1.0 - self.scale_min) / SCALE_GRID_STEP)))
        return np.unique(np.append(np.linspace(0.0, self.t_scale_s, n_scale + 1), self.q_max_s))


def required_morph_s(*, path: ShapePath, chart: Chart, stations: RouteStations, land_safe_m: float,
                     discs_xy_m: ArrayLike = (), discs_radius_m: ArrayLike = ()) -> np.ndarray:
    """``q_req`` at every station (n,), s: the least morph time whose shape fits there, ``q_max``
    where none does (see the module's docstring)."""
    ids = sorted(path.v_slots_fwd_stbd_m)
    n = len(stations.sigma_m)
    if not ids or path.q_max_s <= 0.0:
        return np.zeros(n)
    qs = path.q_grid_s()
    scale, column = path.scale_column(qs)  # (m,)
    v = np.array([path.v_slots_fwd_stbd_m[s] for s in ids], dtype=float)  # (k, 2)
    col = np.array([path.column_slots_fwd_stbd_m[s] for s in ids], dtype=float)
    slots = scale[:, None, None] * ((1.0 - column)[:, None, None] * v[None] + column[:, None, None] * col[None])
    fwd, stbd = slots[..., 0], slots[..., 1]  # (m, k)
    reach = float(np.abs(v[:, 1]).max(initial=0.0))
    port_m, stbd_m = free_widths_m(chart, stations, max_width_m=reach + land_safe_m + 2.0 * chart.cell_m,
                                   discs_xy_m=discs_xy_m, discs_radius_m=discs_radius_m)
    # lateral: each slot within the free width on its side at its own station sigma + f
    at = stations.sigma_m[:, None, None] + fwd[None]  # (n, m, k)
    room = np.where(stbd[None] >= 0.0, interpolate_along(stations, stbd_m, at),
                    interpolate_along(stations, port_m, at)) - land_safe_m
    lateral = (np.abs(stbd)[None] <= room) | (np.abs(stbd)[None] <= 1e-9)
    # rigid: each slot about the leader at the station, clear of land and found obstacles
    sn, cs = np.sin(stations.course_rad)[:, None, None], np.cos(stations.course_rad)[:, None, None]
    x = stations.xy_m[:, 0, None, None] + fwd[None] * sn + stbd[None] * cs
    y = stations.xy_m[:, 1, None, None] + fwd[None] * cs - stbd[None] * sn
    clear = clearance_m(chart, np.stack((x, y), axis=-1), discs_xy_m=discs_xy_m, discs_radius_m=discs_radius_m)
    fits = (lateral & (clear >= land_safe_m)).all(axis=2)  # (n, m)
    first = np.argmax(fits, axis=1)
    return np.where(fits.any(axis=1), qs[first], path.q_max_s)


def morph_target_s(*, stations: RouteStations, q_req_s: np.ndarray, sigma_now_m: float, speed_mps: float,
                   lookahead_s: float, q_max_s: float) -> float:
    """``q_target`` now (see the module's docstring), s: the window of stations from the one
    at or behind ``sigma_now_m`` to ``(lookahead_s + q_max_s) * speed_mps`` ahead."""
    sigma = stations.sigma_m
    lo = max(int(np.searchsorted(sigma, sigma_now_m, side="right")) - 1, 0)
    hi = int(np.searchsorted(sigma, sigma_now_m + (lookahead_s + q_max_s) * max(speed_mps, 0.0), side="right"))
    hi = max(hi, lo + 1)
    tau = np.maximum(sigma[lo:hi] - sigma_now_m, 0.0) / max(speed_mps, 1e-6)
    return float(max(0.0, (q_req_s[lo:hi] - np.maximum(tau - lookahead_s, 0.0)).max()))


def next_morph_s(q_s: float, *, target_s: float, dt_s: float) -> float:
    """``q`` moved toward ``target_s`` by at most ``dt_s`` (1 s per s), s."""
    return q_s + min(max(target_s - q_s, -max(dt_s, 0.0)), max(dt_s, 0.0))


def arc_length_m(route_xy_m: Sequence[Point], xy_m: Point, segment_index: int) -> float:
    """The arc length along the route of ``xy_m``'s foot on leg ``segment_index`` (the leg
    being sailed), m."""
    pts = np.asarray(route_xy_m, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    lengths = np.hypot(*np.diff(pts, axis=0).T)
    k = min(max(segment_index, 0), len(lengths) - 1)
    a, ab = pts[k], pts[k + 1] - pts[k]
    u = float(np.clip(np.dot(np.asarray(xy_m) - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(lengths[:k].sum() + u * lengths[k])


def _tenth_crossed(before: float, after: float) -> float | None:
    """The multiple of 0.1 below 1 that the scale, going from ``before`` to ``after``, reached
    last (None if none it was not on already)."""
    lo, hi = sorted((before * 10.0, after * 10.0))
    tenths = [k for k in range(max(1, math.ceil(lo - 1e-6)), min(9, math.floor(hi + 1e-6)) + 1)
              if abs(before * 10.0 - k) > 1e-6]
    if not tenths:
        return None
    return (min(tenths) if after < before else max(tenths)) / 10.0


def shape_events(before: FormationShape, after: FormationShape, *, t_s: float,
                 scale_min: float) -> tuple[FormationShapeChanged, ...]:
    """The event of a change of the commanded shape (see the module's docstring), if any: a
    tenth crossed is announced as that tenth (``FORM scale=0.60``, whatever the step's rounding),
    ``s_min`` reached and the column left with the scale."""
    if after.column >= 1.0:
        return () if before.column >= 1.0 else (FormationShapeChanged(t_s=t_s, scale=after.scale, column=1.0),)
    if after.column <= 0.0 and after.scale >= 1.0:
        whole = before.column <= 0.0 and before.scale >= 1.0
        return () if whole else (FormationShapeChanged(t_s=t_s, scale=1.0, column=0.0),)
    tenth = _tenth_crossed(before.scale, after.scale)
    if before.column >= 1.0 or (after.scale <= scale_min < before.scale and tenth != after.scale):
        return (FormationShapeChanged(t_s=t_s, scale=after.scale, column=after.column),)
    return () if tenth is None else (FormationShapeChanged(t_s=t_s, scale=tenth, column=after.column),)


@dataclass(kw_only=True)
class ShapeSchedule:
    """The leader's schedule: the morph time ``q_s`` and the shape in force, with ``q_req``
    cached for the route and the found obstacles it was computed for. :meth:`step` each
    navigation state in AUTO."""

    chart: Chart
    v_slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    column_slots_fwd_stbd_m: Mapping[int, tuple[float, float]]
    params: ShapeParams
    q_s: float = 0.0
    shape: FormationShape = OPEN_WATER
    _path: ShapePath | None = None
    _key: tuple | None = None
    _stations: RouteStations | None = None
    _q_req_s: np.ndarray | None = None
    _time_s: float | None = None

    def set_params(self, params: ShapeParams) -> None:
        if params != self.params:
            self.params, self._path, self._key = params, None, None

    @property
    def path(self) -> ShapePath:
        if self._path is None:
            self._path = ShapePath(v_slots_fwd_stbd_m=self.v_slots_fwd_stbd_m,
                                   column_slots_fwd_stbd_m=self.column_slots_fwd_stbd_m,
                                   scale_min=self.params.scale_min, slot_speed_mps=self.params.slot_speed_mps)
            self.q_s = min(self.q_s, self._path.q_max_s)
        return self._path

    def step(self, *, time_s: float, xy_m: Point, route_xy_m: Sequence[Point], segment_index: int,
             speed_mps: float, discs_xy_m: Sequence[Point] = (),
             discs_radius_m: Sequence[float] = ()) -> tuple[FormationShapeChanged, ...]:
        """Move ``q`` toward its target for the leader at ``xy_m`` on leg ``segment_index`` of
        ``route_xy_m`` at ``time_s``; the new :attr:`shape` and its events."""
        # (a step after a pause, out of AUTO, moves q by one step's worth at most)
        dt_s = 0.0 if self._time_s is None else min(max(time_s - self._time_s, 0.0), MAX_STEP_S)
        self._time_s = time_s
        path, q0 = self.path, self.q_s
        if self.params.adapt and len(route_xy_m) >= 2:
            key = (tuple(route_xy_m), tuple(map(tuple, discs_xy_m)), tuple(discs_radius_m))
            if key != self._key:
                self._key = key
                self._stations = route_stations(route_xy_m, spacing_m=max(STATION_SPACING_M, self.chart.cell_m))
                self._q_req_s = required_morph_s(path=path, chart=self.chart, stations=self._stations,
                                                 land_safe_m=self.params.land_safe_m, discs_xy_m=discs_xy_m,
                                                 discs_radius_m=discs_radius_m)
            target = morph_target_s(stations=self._stations, q_req_s=self._q_req_s,
                                    sigma_now_m=arc_length_m(route_xy_m, xy_m, segment_index), speed_mps=speed_mps,
                                    lookahead_s=self.params.lookahead_s, q_max_s=path.q_max_s)
        else:
            target = 0.0
        # (FORM_ADAPT set to 0 mid-way: back to the V at the same rate, never a jump)
        self.q_s = next_morph_s(q0, target_s=target, dt_s=dt_s)
        before, self.shape = self.shape, path.shape(self.q_s, q_before_s=q0, dt_s=dt_s)
        return shape_events(before, self.shape, t_s=time_s, scale_min=self.params.scale_min)
