"""GLOBAL_POSITION_INT: the one encoder and decoder of a vessel's position report, used for its
telemetry to ground stations, its peer stream to the fleet, and by everyone who reads them
(vessels' peer tables, the ground station, the MQTT bridge).

Wire (MAVLink common): ``lat``/``lon`` degE7, ``vx`` north / ``vy`` east in cm/s over ground,
``hdg`` heading in cdeg 0..35999 (65535 unknown), ``time_boot_ms`` the sender's clock (here the
simulation time while the simulator runs). Inside: :class:`PositionReport` in SI, velocity
(east, north) m/s, heading radians clockwise from north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.state import NavState

#: ``hdg`` of a GLOBAL_POSITION_INT that carries no heading
HEADING_UNKNOWN_CDEG = 65535


def time_boot_ms(time_s: float) -> int:
    """Seconds of the vessel's clock as MAVLink's ``time_boot_ms`` (uint32, saturated)."""
    return int(max(0, min(2**32 - 1, round(time_s * 1000.0))))


def _cm_s(v_mps: float) -> int:
    return max(-32768, min(32767, int(round(v_mps * 100.0))))


def cdeg(angle_rad: float) -> int:
    """An angle as MAVLink's centidegrees in 0..35999."""
    return int(round(math.degrees(angle_rad) * 100.0)) % 36000


def global_position_int(nav: NavState, *, time_s: float) -> mavlink.MAVLink_message:
    """The vessel's GLOBAL_POSITION_INT from its navigation state (altitudes 0: on the water)."""
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms(time_s), int(round(nav.lat_deg * 1e7)), int(round(nav.lon_deg * 1e7)), 0, 0,
        _cm_s(nav.vel_xy_mps[1]), _cm_s(nav.vel_xy_mps[0]), 0, cdeg(nav.heading_rad))


@dataclass(frozen=True, kw_only=True)
class PositionReport:
    """A decoded GLOBAL_POSITION_INT in SI: WGS84 degrees, velocity over ground (east, north)
    m/s, heading radians clockwise from north (None when the sender gave none), and the
    sender's clock in seconds."""

    time_s: float
    lat_deg: float
    lon_deg: float
    vel_en_mps: tuple[float, float]
    heading_rad: float | None

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.vel_en_mps)

    @property
    def course_or_heading_rad(self) -> float:
        """The heading if known, else the course over ground (radians clockwise from north)."""
        if self.heading_rad is not None:
            return self.heading_rad
        return math.atan2(self.vel_en_mps[0], self.vel_en_mps[1])


def decode_global_position_int(msg: mavlink.MAVLink_global_position_int_message) -> PositionReport:
    """The SI content of a GLOBAL_POSITION_INT."""
    return PositionReport(
        time_s=msg.time_boot_ms * 1e-3, lat_deg=msg.lat * 1e-7, lon_deg=msg.lon * 1e-7,
        vel_en_mps=(msg.vy * 0.01, msg.vx * 0.01),
        heading_rad=None if msg.hdg == HEADING_UNKNOWN_CDEG else math.radians(msg.hdg * 0.01))
