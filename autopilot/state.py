"""The navigation state types every layer shares: what the vessel knows of itself
(:class:`NavState`, its "GPS and compass") and what its range sensor shows (:class:`SectorScan`).

Plain values in SI and the local frame (x east, y north, metres; angles radians clockwise from
north). The wire conventions that carry them (HIL_STATE_QUATERNION, OBSTACLE_DISTANCE) live in
:mod:`autopilot.mavlink.hil`; the laws of :mod:`autopilot.navigation` and
:mod:`autopilot.formation` read them; the simulator builds them from its ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.geo import wrap_pi


@dataclass(frozen=True, kw_only=True)
class NavState:
    """A vessel's navigation state from the simulator (its 'GPS and compass').

    Local frame x east, y north, metres; angles radians clockwise from north."""

    time_s: float
    xy_m: tuple[float, float]
    heading_rad: float
    vel_xy_mps: tuple[float, float]  # over ground, east and north
    yaw_rate_radps: float
    water_speed_mps: float
    lat_deg: float
    lon_deg: float

    @property
    def speed_mps(self) -> float:
        """Speed over ground."""
        return math.hypot(*self.vel_xy_mps)

    @property
    def course_rad(self) -> float:
        """Course over ground; the heading when (nearly) stopped."""
        if self.speed_mps < 0.05:
            return self.heading_rad
        return wrap_pi(math.atan2(self.vel_xy_mps[0], self.vel_xy_mps[1]))


@dataclass(frozen=True, kw_only=True)
class SectorScan:
    """A decoded OBSTACLE_DISTANCE: ranges in metres (``inf`` nothing in range, ``nan``
    unknown), bearings of the sector centres in degrees, clockwise from north when
    ``north_aligned`` else from the bow."""

    time_s: float
    distances_m: np.ndarray
    increment_deg: float
    angle_offset_deg: float
    max_range_m: float
    north_aligned: bool
