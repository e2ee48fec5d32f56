"""The vessel's telemetry encoders: the MAVLink messages built from SI state (degE7, cm/s, cdeg
and ms appear only here and in :mod:`autopilot.mavlink.position`). Which streams go out and how
often is the vessel's business (:mod:`autopilot.vessel.streams`).

Frames: HIL/MAVLink NED — yaw and heading clockwise from north, vx north, vy east.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.position import time_boot_ms
from autopilot.state import NavState

#: SYS_STATUS sensor bits: GPS, heading (3-D mag stands in), yaw and x/y control, motor outputs.
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
NAV_SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
#: The version this vessel reports in AUTOPILOT_VERSION (major.minor.patch, FIRMWARE_VERSION_TYPE_DEV).
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 0
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT)


def attitude(nav: NavState, *, time_s: float) -> mavlink.MAVLink_message:
    yaw = math.atan2(math.sin(nav.heading_rad), math.cos(nav.heading_rad))
    return mavlink.MAVLink_attitude_message(time_boot_ms(time_s), 0.0, 0.0, yaw, 0.0, 0.0, nav.yaw_rate_radps)


def vfr_hud(nav: NavState, *, throttle: float) -> mavlink.MAVLink_message:
    heading_deg = int(round(math.degrees(nav.heading_rad))) % 360
    return mavlink.MAVLink_vfr_hud_message(nav.water_speed_mps, nav.speed_mps, heading_deg,
                                           int(round(max(0.0, min(1.0, abs(throttle))) * 100.0)), 0.0, 0.0)


def sys_status(*, nav_healthy: bool) -> mavlink.MAVLink_message:
    health = SENSORS if nav_healthy else SENSORS & ~NAV_SENSORS
    return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, 12600, -1, -1, 0, 0, 0, 0, 0, 0)


def heartbeat(*, custom_mode: int, base_mode: int, system_status: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base_mode, custom_mode, system_status, 3)


def mission_current(*, seq: int, total: int, state: int, in_auto: bool) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_mission_current_message(seq, total, state, 1 if in_auto else 0)


def home_position(*, lat_deg: float, lon_deg: float, xy_m: tuple[float, float], time_s: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_home_position_message(
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), 0, xy_m[1], xy_m[0], 0.0, [1.0, 0.0, 0.0, 0.0],
        0.0, 0.0, 0.0, int(time_s * 1e6))


def autopilot_version(*, sysid: int, uid: int = 0) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION; ``uid`` (uint64) is the fleet's identity (the launcher's fleet id, 0: none)."""
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)


def statustext_chunks(severity: int, text: str, *, chunk_id: int) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT: up to 50 characters per message; longer texts are split into chunks sharing
    ``id`` (MAVLink 2's chunking; ``id`` 0 for a single message)."""
    data = text.encode("ascii", errors="replace")
    if len(data) <= 50:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
    return [mavlink.MAVLink_statustext_message(severity, c, chunk_id, i) for i, c in enumerate(chunks)]


#: NAMED_VALUE_FLOAT name of a follower's slot error (read by autopilot.ground.station and the MQTT bridge)
SLOT_ERROR_NAME = "SLOT_ERR"


#: NAMED_VALUE_FLOAT names of the leader's command of the formation's shape (issue 13): its scale,
#: in (0, 1], and its blend from the V to the column, in [0, 1]; the followers and the simulator's
#: ground truth read the same two.
FORM_SCALE_NAME = "FORM_SCL"
FORM_COLUMN_NAME = "FORM_COL"
SHAPE_NAMES = frozenset({FORM_SCALE_NAME, FORM_COLUMN_NAME})


def named_value_float(*, name: str, value: float, time_s: float) -> mavlink.MAVLink_message:
    """NAMED_VALUE_FLOAT ``name`` (at most 10 characters) = ``value``, stamped ``time_boot_ms``."""
    return mavlink.MAVLink_named_value_float_message(time_boot_ms(time_s), name.encode("ascii"), float(value))


