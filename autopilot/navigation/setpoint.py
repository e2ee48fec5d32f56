"""What the controllers track (:class:`Setpoint`: course and speed through the water) and the
station-keeping law that HOLD, LOITER and every mode without a target use."""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.geo import course_of


@dataclass(frozen=True, kw_only=True)
class Setpoint:
    """What the controllers track: a course (radians clockwise from north) and a speed
    through the water (m/s). ``speed_mps == 0`` lets the vessel coast (throttle 0)."""

    course_rad: float
    speed_mps: float


def station_keeping_setpoint(
    *, station_xy_m: tuple[float, float], xy_m: tuple[float, float], course_rad: float,
    hold_radius_m: float, hold_speed_mps: float,
) -> Setpoint:
    """HOLD: inside ``hold_radius_m`` of the station, coast on the present course (no
    throttle, no turning); outside, head for the station at a speed growing with the distance
    beyond the radius, up to ``hold_speed_mps`` (a proportional law with a dead band: the
    vessel cannot stop dead, so it drifts inside the circle and comes back when it leaves)."""
    dx, dy = station_xy_m[0] - xy_m[0], station_xy_m[1] - xy_m[1]
    distance = math.hypot(dx, dy)
    if distance <= hold_radius_m:
        return Setpoint(course_rad=course_rad, speed_mps=0.0)
    speed = min(hold_speed_mps, hold_speed_mps * (distance - hold_radius_m) / hold_radius_m + 0.2 * hold_speed_mps)
    return Setpoint(course_rad=course_of(dx, dy), speed_mps=speed)
