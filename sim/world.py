"""Ground truth: every vessel's true state, the obstacles and the land, the sensor's view of
them, collision detection, clearances, and the recorded trajectory and events.

The world never takes an autopilot's word for where it is: it integrates each vessel's
:mod:`sim.vessel_model` from the actuator commands alone.

Collisions (each episode reported once, when it begins; it ends when the contact clears):

- ``"obstacle N"``: the vessel's centre is within obstacle N's ``collision_radius_m`` (the
  contract's "vessel within an obstacle's collision radius"; the radius is the scenario's
  keep-out circle, so no hull radius is added; the range sensor measures to the same circle,
  so a sensor range of 0 is a collision);
- ``"land"``: the vessel's hull circle (``hull_radius_m`` about its centre) overlaps land, i.e.
  its centre is on a land cell, or off the chart (the chart's edge is a coast: the world ends
  there, and the range sensor sees it as land), or nearer than ``hull_radius_m`` to a land
  cell's square (:meth:`Chart.clearance_m`): a hull aground is a collision;
- ``"vessel N"``: two hull circles overlap (centres closer than the sum of the hull radii);
  one event per pair, with ``sysid`` the lower of the two.

Clearances kept over the run (for ``sim-summary.json``): the least distance from any vessel's
centre to any obstacle's edge or to land (a land cell's square; not the chart's edge; negative
when a centre went inside an obstacle's circle, 0 on land), and the least centre-to-centre
distance between two vessels; and the least land clearance from a hull's edge
(``min_land_clearance_m``: centre clearance minus ``hull_radius_m``, clamped at 0 when aground;
``inf`` on a chart without land).

Slot errors (trajectory.csv's ``slot_error_m``): each follower's distance from its slot of the
moment, the slot of the formation's shape the leader last commanded (:meth:`World.set_shape`,
set by :mod:`sim.formation_shape` from what the leader puts on the air; the open-water V until
then), rotated with the leader's course over ground about its position.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from autopilot.formation.safe_water import SafeWater, safe_slot_xy_m
from autopilot.formation.slots import OPEN_WATER, FormationShape, shaped_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.state import NavState
from autopilot.scenario import Scenario
from sim.sensors import ChartFix, LandScanner, RangeSensorParams, add_range_noise_m, circle_ranges_m
from sim.vessel_model import VesselParams, VesselState, step_vessel, velocity_over_ground_xy_mps

TRAJECTORY_COLUMNS = ("t_s", "sysid", "x_m", "y_m", "course_deg", "speed_mps", "slot_error_m", "mode",
                      "formation_scale", "formation_column")


@dataclass(frozen=True, kw_only=True)
class Collision:
    """The start of a collision episode; ``with_`` is ``"obstacle N"``, ``"land"`` or
    ``"vessel N"`` (written ``with`` in the events file)."""

    sysid: int
    with_: str
    t_s: float

    def as_event(self) -> dict[str, Any]:
        return {"kind": "collision", "sysid": self.sysid, "with": self.with_, "t_s": round(self.t_s, 6)}


class World:
    """The simulated fleet's ground truth, advanced in fixed steps of ``step_s``.

    Vessels start from the scenario's ``xy_m``, ``course_rad`` (as heading) and ``speed_mps``
    (as surge speed), rudder amidships and the throttle that holds that speed, which is what
    each vessel keeps until its autopilot first answers."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        vessel_params: VesselParams | None = None,
        sensor_params: RangeSensorParams | None = None,
        step_s: float | None = None,
        seed: int | None = None,
        slot_land_safe_m: float | None = None,
    ) -> None:
        self.scenario = scenario
        # the followers move a slot that falls within FORM_LAND_SAFE of land to safe water, and the
        # ground truth measures them against the same point (None: the slots as they are)
        self._safe_water = (None if slot_land_safe_m is None or not scenario.chart.land.any()
                            else SafeWater(chart=scenario.chart, clearance_m=float(slot_land_safe_m)))
        self.params = vessel_params or VesselParams()
        self.sensor = sensor_params or RangeSensorParams(range_m=scenario.sensing.range_m)
        self.step_s = float(step_s if step_s is not None else scenario.sim.step_s)
        self.geo = scenario.world.origin
        self.current_xy_mps = (float(scenario.world.current_mps[0]), float(scenario.world.current_mps[1]))
        self.sysids = tuple(v.sysid for v in scenario.vessels)
        self.index = {s: i for i, s in enumerate(self.sysids)}
        self.steps = 0

        speeds = np.array([v.speed_mps for v in scenario.vessels], dtype=float)
        self.state = VesselState(
            x_m=np.array([v.xy_m[0] for v in scenario.vessels], dtype=float),
            y_m=np.array([v.xy_m[1] for v in scenario.vessels], dtype=float),
            heading_rad=(np.array([v.course_rad for v in scenario.vessels]) + math.pi) % (2 * math.pi) - math.pi,
            surge_mps=speeds,
            yaw_rate_radps=np.zeros(len(speeds)),
            rudder_rad=np.zeros(len(speeds)),
        )
        self.rudder_cmd = np.zeros(len(speeds))
        self.throttle_cmd = np.asarray(self.params.throttle_for_speed(speeds), dtype=float)

        self.obstacle_xy_m = np.array([o.xy_m for o in scenario.obstacles], dtype=float).reshape(-1, 2)
        self.obstacle_radius_m = np.array([o.collision_radius_m for o in scenario.obstacles], dtype=float)
        self.obstacle_names = tuple(f"obstacle {o.index}" for o in scenario.obstacles)
        self.land = LandScanner(scenario.chart, range_m=self.sensor.range_m,
                                sample_step_cells=self.sensor.land_sample_step_cells)
        self._rng = np.random.default_rng(scenario.sim.seed if seed is None else seed)
        self._self_mask = np.eye(len(speeds), dtype=bool)
        # the sensor's circles: the obstacles, then every hull (a vessel does not see its own)
        self._circle_radius_m = np.concatenate(
            (self.obstacle_radius_m, np.full(len(speeds), self.params.hull_radius_m)))
        self._circle_exclude = np.hstack((np.zeros((len(speeds), len(self.obstacle_radius_m)), bool),
                                          self._self_mask))

        leader = scenario.leader.sysid
        self._leader_i = self.index[leader]
        self._follower_sysids = tuple(v.sysid for v in scenario.followers)
        self.set_shape(OPEN_WATER)
        #: shape values overheard out of range (sim.formation_shape), refused
        self.shape_refused = 0

        self._contacts: set[tuple[int, str]] = set()
        self.collisions: list[Collision] = []
        self.min_obstacle_clearance_m = math.inf
        self.min_vessel_separation_m = math.inf
        self.min_land_clearance_m = math.inf
        self._initial_collisions = self._check()

    # -- time ---------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulation time, s: ``steps * step_s`` (no accumulated rounding)."""
        return self.steps * self.step_s

    def initial_collisions(self) -> list[Collision]:
        """Collisions already present at t = 0 (a vessel started inside something)."""
        return list(self._initial_collisions)

    def set_controls(self, sysid: int, *, rudder: float, throttle: float) -> None:
        """The actuator commands a vessel keeps until changed, each in [-1, 1]."""
        i = self.index[sysid]
        self.rudder_cmd[i] = rudder
        self.throttle_cmd[i] = throttle

    def step(self) -> list[Collision]:
        """Integrate every vessel by ``step_s`` and return the collisions that began."""
        self.advance()
        return self.check_contacts()

    def advance(self) -> None:
        """Integrate every vessel by ``step_s`` and locate it on the chart (all the sensor and
        the nav states need); the new instant's collisions and clearances wait for
        :meth:`check_contacts` (the simulator checks while the autopilots work)."""
        self.state = step_vessel(
            self.state, rudder_cmd=self.rudder_cmd, throttle_cmd=self.throttle_cmd,
            current_xy_mps=self.current_xy_mps, params=self.params, dt_s=self.step_s,
        )
        self.steps += 1
        self._fix = self.land.locate(self.xy_m)
        self._contacts_checked = False

    def check_contacts(self) -> list[Collision]:
        """The collisions that began at this instant (their episodes start now), with the
        clearances updated; once per instant (again, it returns no collision)."""
        if self._contacts_checked:
            return []
        self._contacts_checked = True
        return self._contacts_now()

    # -- what the vessels are told ------------------------------------------------------------
    @property
    def xy_m(self) -> np.ndarray:
        """Vessel centres, N x 2 (x east, y north), metres."""
        return np.column_stack((self.state.x_m, self.state.y_m))

    def positions_xy_m(self) -> dict[int, tuple[float, float]]:
        """Each vessel's centre by sysid (x east, y north), metres: what the radio needs."""
        return {s: (float(x), float(y)) for s, x, y in zip(self.sysids, self.state.x_m, self.state.y_m)}

    def nav_states(self) -> dict[int, NavState]:
        """Every vessel's true navigation state (its 'GPS and compass', before encoding)."""
        vx, vy = velocity_over_ground_xy_mps(self.state, current_xy_mps=self.current_xy_mps)
        st = self.state
        navs = {}
        for i, sysid in enumerate(self.sysids):
            x, y = float(st.x_m[i]), float(st.y_m[i])
            lat_deg, lon_deg = self.geo.to_latlon_deg(x, y)
            navs[sysid] = NavState(
                time_s=self.time_s, xy_m=(x, y), heading_rad=float(st.heading_rad[i]),
                vel_xy_mps=(float(vx[i]), float(vy[i])), yaw_rate_radps=float(st.yaw_rate_radps[i]),
                water_speed_mps=abs(float(st.surge_mps[i])), lat_deg=lat_deg, lon_deg=lon_deg,
            )
        return navs

    def scan_ranges_m(self) -> np.ndarray:
        """Every vessel's range-sensor sectors now (N x 72, metres, ``inf`` nothing in range):
        obstacles, land and the other vessels' hull circles, with the configured noise."""
        xy = self._fix.xy_m
        r = self.sensor.range_m
        circles = circle_ranges_m(xy, np.vstack((self.obstacle_xy_m, xy)), self._circle_radius_m,
                                  range_m=r, exclude=self._circle_exclude)
        ranges = np.minimum(circles, self.land.ranges_m(xy, fix=self._fix))
        return add_range_noise_m(ranges, noise_std_m=self.sensor.noise_std_m, range_m=r, rng=self._rng)

    # -- ground truth -------------------------------------------------------------------------
    def set_shape(self, shape: FormationShape) -> None:
        """The formation's shape the leader commands now (what the simulator overheard it send:
        :mod:`sim.formation_shape`); the slots of :meth:`slot_errors_m` and the trajectory's
        ``formation_scale`` and ``formation_column`` follow it from this instant."""
        self.shape = shape
        #: each follower's slot under ``shape`` (leader frame: forward, starboard), m
        self.slots_fwd_stbd_m = shaped_slots_fwd_stbd_m(self.scenario.formation, self._follower_sysids, shape)

    def slot_errors_m(self, navs: Mapping[int, NavState]) -> dict[int, float]:
        """Each follower's distance from its slot, m, from ground truth: the leader's position
        plus the slot of the current shape (:meth:`set_shape`) rotated by the leader's course
        over ground (its heading when nearly stopped: :attr:`NavState.course_rad`), moved to
        safe water (:meth:`_safe_slot_xy_m`)."""
        leader = navs[self.sysids[self._leader_i]]
        lx, ly = leader.xy_m
        errors = {}
        for sysid, slot in self.slots_fwd_stbd_m.items():
            off = slot_offset_xy_m(slot, leader.course_rad)
            sx, sy = self._safe_slot_xy_m((lx + off[0], ly + off[1]))
            x, y = navs[sysid].xy_m
            errors[sysid] = math.hypot(x - sx, y - sy)
        return errors

    def _safe_slot_xy_m(self, slot_xy_m: tuple[float, float]) -> tuple[float, float]:
        """A slot where the followers are sent: moved to the nearest point at least
        ``slot_land_safe_m`` (the scenario's FORM_LAND_SAFE) from land, as the followers move their
        own goals (:func:`autopilot.formation.safe_water.safe_slot_xy_m`, with the chart's land only)."""
        if self._safe_water is None:
            return slot_xy_m
        xy, _ = safe_slot_xy_m(self._safe_water, slot_xy_m)
        return float(xy[0]), float(xy[1])

    def trajectory_rows(self, modes: Mapping[int, str], navs: Mapping[int, NavState] | None = None) -> list[tuple]:
        """One row per vessel now, in :data:`TRAJECTORY_COLUMNS` order (slot error ``None``
        for the leader; the shape's scale and column on every row, the leader's too); ``navs``
        are this instant's :meth:`nav_states` if already at hand."""
        navs = navs if navs is not None else self.nav_states()
        errors = self.slot_errors_m(navs)
        rows = []
        for s in self.sysids:
            nav = navs[s]
            course_deg = math.degrees(nav.course_rad) % 360.0
            rows.append((self.time_s, s, nav.xy_m[0], nav.xy_m[1], course_deg, nav.speed_mps,
                         errors.get(s), modes.get(s, "UNKNOWN"), self.shape.scale, self.shape.column))
        return rows

    def _check(self) -> list[Collision]:
        """Locate the vessels, find contacts now; new ones start collision episodes; update the
        clearances."""
        self._fix = self.land.locate(self.xy_m)
        self._contacts_checked = True
        return self._contacts_now()

    def _contacts_now(self) -> list[Collision]:
        fix = self._fix
        xy = fix.xy_m
        now: set[tuple[int, str]] = set()
        obstacle_gap = np.hypot(xy[:, None, 0] - self.obstacle_xy_m[None, :, 0],
                                xy[:, None, 1] - self.obstacle_xy_m[None, :, 1]) - self.obstacle_radius_m[None, :]
        for i, j in zip(*np.nonzero(obstacle_gap < 0.0)):
            now.add((self.sysids[i], self.obstacle_names[j]))
        if obstacle_gap.size:
            self.min_obstacle_clearance_m = min(self.min_obstacle_clearance_m, float(obstacle_gap.min()))
        land_m = self._land_clearance_m(fix)
        for i in np.nonzero(fix.blocked | (land_m < self.params.hull_radius_m))[0]:
            now.add((self.sysids[i], "land"))
        separation = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        separation[self._self_mask] = np.inf
        for i, j in zip(*np.nonzero(separation < 2.0 * self.params.hull_radius_m)):
            a, b = sorted((self.sysids[i], self.sysids[j]))
            now.add((a, f"vessel {b}"))
        began = [Collision(sysid=s, with_=w, t_s=self.time_s) for s, w in sorted(now - self._contacts)]
        self._contacts = now
        self.collisions.extend(began)

        if len(xy) > 1:
            self.min_vessel_separation_m = min(self.min_vessel_separation_m, float(separation.min()))
        if len(land_m):
            self.min_obstacle_clearance_m = min(self.min_obstacle_clearance_m, float(land_m.min()))
            hull_gap_m = float(np.maximum(land_m - self.params.hull_radius_m, 0.0).min())
            if math.isfinite(hull_gap_m):
                self.min_land_clearance_m = min(self.min_land_clearance_m, hull_gap_m)
        return began

    def _land_clearance_m(self, fix: ChartFix) -> np.ndarray:
        """Each centre's distance to land, m (0 on land or off the chart: blocked), exact (the
        KD-tree's :meth:`Chart.clearance_m`) only where it matters: where the distance field's
        lower bound (``land_distance_m - sqrt(2) * cell_m``, the centre anywhere in its cell and
        the land anywhere in its square) is below the hull radius (a possible grounding) or could
        beat a running minimum; elsewhere that lower bound, which does neither. The chart's edge
        is not land for this measure: in open water it is only where the chart ends, and the
        contract's clearance is to obstacles and land (leaving the chart is a collision all the
        same: ``fix.blocked``)."""
        chart = self.land.chart
        out = fix.land_distance_m - math.sqrt(2.0) * chart.cell_m
        out = np.where(fix.blocked, 0.0, out)
        worth_m = max(self.params.hull_radius_m, self.min_obstacle_clearance_m,
                      self.min_land_clearance_m + self.params.hull_radius_m)
        close = ~fix.blocked & (out < worth_m)
        if close.any():
            out[close] = chart.clearance_m(fix.xy_m[close])
        return out


def _fmt(value: float | None, digits: int) -> str:
    return "" if value is None else f"{value:.{digits}f}"


class TrajectoryWriter:
    """``trajectory.csv`` with the contract's columns; flushed after every recorded instant so
    a killed run leaves its data."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: TextIO | None = open(path, "w", encoding="utf-8", newline="")
        self._csv = csv.writer(self._file, lineterminator="\n")
        self._csv.writerow(TRAJECTORY_COLUMNS)
        self._file.flush()

    def write(self, rows: Iterable[tuple]) -> None:
        if self._file is None:
            return
        for t_s, sysid, x, y, course_deg, speed, slot_error, mode, scale, column in rows:
            self._csv.writerow((f"{t_s:.3f}", sysid, _fmt(x, 3), _fmt(y, 3), _fmt(course_deg, 2),
                                _fmt(speed, 3), _fmt(slot_error, 3), mode, _fmt(scale, 4), _fmt(column, 4)))
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class EventLog:
    """``sim-events.jsonl``: one JSON object per line, flushed at once."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: TextIO | None = open(path, "w", encoding="utf-8")

    def write(self, event: Mapping[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(event, separators=(", ", ": ")) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
