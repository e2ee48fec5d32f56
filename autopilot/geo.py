"""Conversions between the local metric frame and WGS84 latitude / longitude.

The local frame is the scenario's: x east, y north, metres, origin at ``world.origin``.
Over a fleet's working area (tens of kilometres) an equirectangular projection about the
origin with the WGS84 meridional and prime-vertical radii of curvature at the origin's
latitude is accurate to well under a metre (Fossen 2021, sec. 2.5, flat-Earth navigation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, kw_only=True)
class GeoOrigin:
    """The local frame's origin; precomputes the radii of curvature there."""

    lat_deg: float
    lon_deg: float

    @property
    def _radii_m(self) -> tuple[float, float]:
        lat_rad = math.radians(self.lat_deg)
        s2 = math.sin(lat_rad) ** 2
        meridional_m = WGS84_A_M * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2) ** 1.5
        prime_vertical_m = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s2)
        return meridional_m, prime_vertical_m * math.cos(lat_rad)

    def to_latlon_deg(self, x_east_m: float, y_north_m: float) -> tuple[float, float]:
        """Local (x east, y north) in metres to (lat, lon) in degrees."""
        r_north_m, r_east_m = self._radii_m
        return (
            self.lat_deg + math.degrees(y_north_m / r_north_m),
            self.lon_deg + math.degrees(x_east_m / r_east_m),
        )

    def to_local_m(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) in degrees to local (x east, y north) in metres."""
        r_north_m, r_east_m = self._radii_m
        return (
            math.radians(lon_deg - self.lon_deg) * r_east_m,
            math.radians(lat_deg - self.lat_deg) * r_north_m,
        )


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def course_of(dx_east_m: float, dy_north_m: float) -> float:
    """Course of a displacement, radians clockwise from north, in [-pi, pi)."""
    return wrap_pi(math.atan2(dx_east_m, dy_north_m))
