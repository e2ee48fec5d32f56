"""The simulator link's message conventions (HIL, after PX4's simulator interface).

The simulator sends each vessel, every lockstep step:

- ``HIL_STATE_QUATERNION``: ``time_usec`` = simulation time; attitude quaternion (NED, yaw only
  for a surface vessel); ``yawspeed`` rad/s; lat/lon degE7 from the scenario's ``world.origin``;
  ``vx`` north, ``vy`` east, cm/s (velocity over ground); ``true_airspeed`` = speed through the
  water, cm/s (a boat's log).
- ``OBSTACLE_DISTANCE``: 72 sectors of 5 deg, north-aligned (``MAV_FRAME_GLOBAL``): sector ``i``
  is centred on bearing ``angle_offset + i * increment`` degrees clockwise from north; distances
  in cm; ``max_distance + 1`` means nothing there, ``UINT16_MAX`` means unknown.

and takes back ``HIL_ACTUATOR_CONTROLS`` stamped with the same ``time_usec``, whose
``controls[RUDDER_INDEX]`` is the rudder in [-1, 1] (+1 full starboard: the bow swings clockwise,
yaw rate positive) and ``controls[THROTTLE_INDEX]`` the throttle in [-1, 1] (+1 full ahead). The
indices are PX4's actuator group 0 (yaw, throttle).

A *hold notice* (our lockstep's documented extension of the flags) is a HIL_ACTUATOR_CONTROLS
with the awaited ``time_usec`` and ``flags`` = :data:`HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP` |
:data:`HIL_ACTUATOR_CONTROLS_FLAG_HOLD`: "this state has come; I hold it while I plan (planning
costs no simulation time), wait for me"; its controls are not to be applied. The vessel repeats
it every ``HOLD_NOTICE_PERIOD_S`` (host s) until it answers the state.

Everything else a vessel sends on its simulator socket that is not in
:data:`SIMULATOR_MESSAGES` is for the other vessels: the simulator puts it on the radio
(``sim.radio``) and delivers it, in a later step's frame datagram, ahead of the frames.

Conversions to MAVLink units happen here and nowhere deeper: SI on both sides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.geo import GeoOrigin, wrap_pi
from autopilot.state import NavState, SectorScan

#: The simulator's MAVLink identity on the HIL link (the vessels accept state only from it).
SIM_SYSID = 250
SIM_COMPID = 1
RUDDER_INDEX = 2
THROTTLE_INDEX = 3
SECTOR_COUNT = 72
SECTOR_INCREMENT_DEG = 5.0
#: HIL_ACTUATOR_CONTROLS ``flags``: MAVLink's lockstep bit (missing from this pymavlink's dialect)
HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP = 1
#: ... and our extension: a hold notice (see the module's docstring), not controls to apply
HIL_ACTUATOR_CONTROLS_FLAG_HOLD = 2
#: What a vessel sends the simulator for itself; anything else on the HIL port goes on the radio.
SIMULATOR_MESSAGES = frozenset({"HEARTBEAT", "HIL_ACTUATOR_CONTROLS"})
#: "nothing in range" on the wire is max_distance + 1 (MAVLink OBSTACLE_DISTANCE)
UNKNOWN_CM = 65535


def time_usec_of(time_s: float) -> int:
    """Simulation time in microseconds, rounded (the lockstep stamp)."""
    return int(round(time_s * 1e6))


def encode_hil_state(
    mav: mavlink.MAVLink,
    *,
    time_s: float,
    xy_m: tuple[float, float],
    heading_rad: float,
    vel_xy_mps: tuple[float, float],
    yaw_rate_radps: float,
    water_speed_mps: float,
    geo: GeoOrigin,
) -> mavlink.MAVLink_hil_state_quaternion_message:
    return mav.hil_state_quaternion_encode(*hil_state_args(
        time_s=time_s, xy_m=xy_m, heading_rad=heading_rad, vel_xy_mps=vel_xy_mps, yaw_rate_radps=yaw_rate_radps,
        water_speed_mps=water_speed_mps, geo=geo))


def hil_state_args(
    *,
    time_s: float,
    xy_m: tuple[float, float],
    heading_rad: float,
    vel_xy_mps: tuple[float, float],
    yaw_rate_radps: float,
    water_speed_mps: float,
    geo: GeoOrigin,
) -> tuple:
    """HIL_STATE_QUATERNION's constructor arguments (MAVLink units) for this state: for
    :func:`encode_hil_state`, or for :meth:`autopilot.mavlink.link.MavEndpoint.send_args_together`,
    which frames them without building the message object."""
    lat_deg, lon_deg = geo.to_latlon_deg(xy_m[0], xy_m[1])
    half = 0.5 * heading_rad
    return (
        time_usec_of(time_s),
        [math.cos(half), 0.0, 0.0, math.sin(half)],
        0.0, 0.0, float(yaw_rate_radps),
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), 0,
        _cm_s(vel_xy_mps[1]), _cm_s(vel_xy_mps[0]), 0,
        _ucm_s(water_speed_mps), _ucm_s(water_speed_mps),
        0, 0, 1000,
    )


def decode_hil_state(msg: mavlink.MAVLink_hil_state_quaternion_message, geo: GeoOrigin) -> NavState:
    w, _, _, z = msg.attitude_quaternion
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    x_m, y_m = geo.to_local_m(lat_deg, lon_deg)
    return NavState(
        time_s=msg.time_usec * 1e-6,
        xy_m=(x_m, y_m),
        heading_rad=wrap_pi(2.0 * math.atan2(z, w)),
        vel_xy_mps=(msg.vy * 0.01, msg.vx * 0.01),
        yaw_rate_radps=float(msg.yawspeed),
        water_speed_mps=msg.true_airspeed * 0.01,
        lat_deg=lat_deg,
        lon_deg=lon_deg,
    )


def encode_actuators(*, time_usec: int, rudder: float, throttle: float, armed: bool
                     ) -> mavlink.MAVLink_hil_actuator_controls_message:
    """The vessel's answer to a HIL state: rudder and throttle clipped to [-1, 1] in their
    channels (:data:`RUDDER_INDEX`, :data:`THROTTLE_INDEX`), stamped with the state's
    ``time_usec``; built without a codec object (the lockstep's hot path)."""
    controls = [0.0] * 16
    controls[RUDDER_INDEX] = -1.0 if rudder < -1.0 else 1.0 if rudder > 1.0 else float(rudder)
    controls[THROTTLE_INDEX] = -1.0 if throttle < -1.0 else 1.0 if throttle > 1.0 else float(throttle)
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, 0)


def encode_hold_notice(*, time_usec: int, armed: bool) -> mavlink.MAVLink_hil_actuator_controls_message:
    """The hold notice for the state stamped ``time_usec`` (neutral controls, never applied)."""
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_hil_actuator_controls_message(
        time_usec, [0.0] * 16, mode, HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP | HIL_ACTUATOR_CONTROLS_FLAG_HOLD)


def is_hold_notice(msg: mavlink.MAVLink_hil_actuator_controls_message) -> bool:
    """A HIL_ACTUATOR_CONTROLS that is a hold notice, not controls."""
    return bool(int(msg.flags) & HIL_ACTUATOR_CONTROLS_FLAG_HOLD)


def decode_actuators(msg: mavlink.MAVLink_hil_actuator_controls_message) -> tuple[float, float]:
    """(rudder, throttle), each clipped to [-1, 1]; NaN becomes 0 (neutral)."""
    def clean(v: float) -> float:
        return 0.0 if not math.isfinite(v) else max(-1.0, min(1.0, float(v)))
    return clean(msg.controls[RUDDER_INDEX]), clean(msg.controls[THROTTLE_INDEX])


def encode_obstacle_distance(
    mav: mavlink.MAVLink, *, time_s: float, distances_m: np.ndarray, max_range_m: float, min_range_m: float = 1.0
) -> mavlink.MAVLink_obstacle_distance_message:
    """``distances_m``: 72 sector ranges, metres, north-aligned from bearing 0; ``inf`` (or
    anything beyond ``max_range_m``) is nothing there, ``nan`` unknown."""
    return mav.obstacle_distance_encode(*obstacle_distance_args(
        time_s=time_s, distances_m=distances_m, max_range_m=max_range_m, min_range_m=min_range_m))


def obstacle_distance_args(
    *, time_s: float, distances_m: np.ndarray, max_range_m: float, min_range_m: float = 1.0
) -> tuple:
    """OBSTACLE_DISTANCE's constructor arguments (cm) for a scan, as :func:`encode_obstacle_distance`
    takes it: for it, or for :meth:`autopilot.mavlink.link.MavEndpoint.send_args_together`."""
    max_cm = int(round(max_range_m * 100.0))
    d = np.asarray(distances_m, dtype=float)
    if d.min() > max_range_m:  # nothing in range anywhere (a NaN fails this test): the usual scan
        cm = [max_cm + 1] * SECTOR_COUNT
    else:
        # np.minimum/np.maximum and tolist(): the same values as np.clip and a list of int(), 4x
        # faster (the simulator encodes one of these per vessel per step)
        cm = np.where(np.isnan(d), UNKNOWN_CM,
                      np.where(d > max_range_m, max_cm + 1,
                               np.minimum(np.maximum(np.round(d * 100.0), 0), max_cm))).astype(np.int64).tolist()
    return (
        time_usec_of(time_s), mavlink.MAV_DISTANCE_SENSOR_RADAR, cm,
        int(SECTOR_INCREMENT_DEG), int(round(min_range_m * 100.0)), max_cm,
        SECTOR_INCREMENT_DEG, 0.0, mavlink.MAV_FRAME_GLOBAL,
    )


def decode_obstacle_distance(msg: mavlink.MAVLink_obstacle_distance_message) -> SectorScan:
    raw = np.asarray(msg.distances, dtype=float)
    max_cm = float(msg.max_distance)
    d = raw * 0.01
    d = np.where(raw == UNKNOWN_CM, np.nan, np.where(raw > max_cm, np.inf, d))
    increment = float(msg.increment_f) if msg.increment_f else float(msg.increment)
    return SectorScan(
        time_s=msg.time_usec * 1e-6,
        distances_m=d,
        increment_deg=increment,
        angle_offset_deg=float(msg.angle_offset),
        max_range_m=max_cm * 0.01,
        north_aligned=msg.frame != mavlink.MAV_FRAME_BODY_FRD,
    )


def _cm_s(v_mps: float) -> int:
    return int(max(-32768, min(32767, round(v_mps * 100.0))))


def _ucm_s(v_mps: float) -> int:
    return int(max(0, min(65535, round(abs(v_mps) * 100.0))))
