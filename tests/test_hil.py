"""The simulator link's conventions survive a MAVLink 2 round trip in SI units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.geo import GeoOrigin
from autopilot.mavlink.hil import (
    decode_actuators, decode_hil_state, decode_obstacle_distance, encode_actuators,
    encode_hil_state, encode_obstacle_distance, hil_state_args, obstacle_distance_args,
)

GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)


def _wire(mav, msg):
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 90.0, 179.0, -135.0])
def test_hil_state_round_trip(heading_deg):
    mav = mavlink.MAVLink(None, srcSystem=250)
    msg = encode_hil_state(mav, time_s=12.3, xy_m=(4321.5, -987.25), heading_rad=math.radians(heading_deg),
                           vel_xy_mps=(5.0, -2.5), yaw_rate_radps=0.02, water_speed_mps=5.5, geo=GEO)
    nav = decode_hil_state(_wire(mav, msg), GEO)
    assert nav.time_s == pytest.approx(12.3)
    assert nav.xy_m == pytest.approx((4321.5, -987.25), abs=0.02)
    assert math.degrees(nav.heading_rad) == pytest.approx(heading_deg, abs=1e-4)
    assert nav.vel_xy_mps == pytest.approx((5.0, -2.5))
    assert nav.course_rad == pytest.approx(math.atan2(5.0, -2.5))
    assert nav.water_speed_mps == pytest.approx(5.5)


def test_actuators_round_trip_and_clip():
    mav = mavlink.MAVLink(None, srcSystem=2)
    msg = _wire(mav, encode_actuators(time_usec=100_000, rudder=-0.25, throttle=3.0, armed=True))
    assert msg.time_usec == 100_000
    assert decode_actuators(msg) == pytest.approx((-0.25, 1.0))


def test_obstacle_distance_round_trip():
    mav = mavlink.MAVLink(None, srcSystem=250)
    d = np.full(72, np.inf)
    d[9] = 123.45  # sector 9 is centred on bearing 45 deg
    d[10] = np.nan
    scan = decode_obstacle_distance(_wire(mav, encode_obstacle_distance(
        mav, time_s=1.0, distances_m=d, max_range_m=200.0)))
    assert scan.distances_m[9] == pytest.approx(123.45)
    assert np.isnan(scan.distances_m[10])
    assert np.isinf(scan.distances_m[0])
    assert scan.increment_deg == 5.0 and scan.angle_offset_deg == 0.0 and scan.north_aligned
    assert scan.max_range_m == 200.0


@pytest.mark.parametrize("scan", [
    np.full(72, np.inf),  # nothing in range: the usual scan
    np.r_[np.full(70, np.inf), 123.45, np.nan],  # something, and an unknown sector
    np.r_[np.full(71, 250.0), -3.0],  # beyond the range, and a negative range
])
def test_the_simulators_frames_are_the_messages_frames(scan):
    """What the simulator sends (constructor arguments framed by autopilot.mavlink.codec.frame_of) is
    byte for byte the pack of encode_obstacle_distance / encode_hil_state."""
    from autopilot.mavlink.codec import frame_of

    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    mav.seq = 200
    args = obstacle_distance_args(time_s=3.2, distances_m=scan, max_range_m=200.0)
    assert frame_of(mav, mavlink.MAVLink_obstacle_distance_message, args) == encode_obstacle_distance(
        mav, time_s=3.2, distances_m=scan, max_range_m=200.0).pack(mav)
    state = dict(time_s=3.2, xy_m=(4321.5, -987.25), heading_rad=-2.0, vel_xy_mps=(-3.5, 6.25), yaw_rate_radps=0.02,
                 water_speed_mps=7.5, geo=GEO)
    assert frame_of(mav, mavlink.MAVLink_hil_state_quaternion_message, hil_state_args(**state)) == encode_hil_state(
        mav, **state).pack(mav)
