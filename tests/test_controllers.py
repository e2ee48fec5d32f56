"""Heading and speed PID: analytic single steps (P, derivative on measurement, wrap-around),
anti-windup by clamping, the integral limit and the throttle feed-forward."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, strategies as st

from autopilot.navigation.controllers import (
    PidGains, PidState, heading_gains, pid_step, rudder_for_heading, speed_gains, throttle_for_speed,
)
from autopilot.vessel.params import Params


def test_proportional_term_and_output_limits():
    gains = PidGains(kp=2.0)
    assert pid_step(gains, PidState(), error=0.1, measurement_rate=0.0, dt_s=0.1)[0] == pytest.approx(0.2)
    assert pid_step(gains, PidState(), error=3.0, measurement_rate=0.0, dt_s=0.1)[0] == 1.0
    assert pid_step(gains, PidState(), error=-3.0, measurement_rate=0.0, dt_s=0.1)[0] == -1.0


def test_derivative_acts_on_the_measurement_not_the_error():
    gains = PidGains(kp=0.0, kd=5.0)
    # a set-point jump (large error) gives no derivative kick; a yaw rate is damped
    assert pid_step(gains, PidState(), error=0.5, measurement_rate=0.0, dt_s=0.1)[0] == 0.0
    assert pid_step(gains, PidState(), error=0.0, measurement_rate=0.1, dt_s=0.1)[0] == pytest.approx(-0.5)


def test_integral_accumulates_ki_error_dt():
    gains = PidGains(kp=0.0, ki=0.5, integral_limit=1.0)
    state = PidState()
    for _ in range(10):
        out, state = pid_step(gains, state, error=0.2, measurement_rate=0.0, dt_s=0.1)
    assert state.integral == pytest.approx(10 * 0.5 * 0.2 * 0.1)
    assert out == pytest.approx(state.integral)


def test_clamping_anti_windup_stops_the_integral_while_saturated():
    gains = PidGains(kp=2.0, ki=0.5, integral_limit=1.0)
    state = PidState()
    for _ in range(1000):  # a long saturation: error 1 rad, output pinned at +1
        out, state = pid_step(gains, state, error=1.0, measurement_rate=0.0, dt_s=0.1)
        assert out == 1.0
    assert state.integral == 0.0
    # the error reverses: the output leaves saturation at once (no wound-up integral to unwind)
    out, _ = pid_step(gains, state, error=-0.1, measurement_rate=0.0, dt_s=0.1)
    assert out == pytest.approx(-0.2 - 0.5 * 0.1 * 0.1)


def test_integral_limit_bounds_the_term():
    gains = PidGains(kp=0.0, ki=1.0, integral_limit=0.3, output_min=-5.0, output_max=5.0)
    state = PidState()
    for _ in range(100):
        _, state = pid_step(gains, state, error=1.0, measurement_rate=0.0, dt_s=0.1)
    assert state.integral == pytest.approx(0.3)


def test_heading_error_takes_the_short_way_round():
    gains = heading_gains(Params.defaults())
    rudder, _ = rudder_for_heading(gains, PidState(), heading_cmd_rad=math.radians(179.0),
                                   heading_rad=math.radians(-179.0), yaw_rate_radps=0.0, dt_s=0.1)
    # 2 deg to port, not 358 deg to starboard
    assert rudder == pytest.approx(-gains.kp * math.radians(2.0) - gains.ki * math.radians(2.0) * 0.1)


@given(st.floats(min_value=-math.pi, max_value=math.pi), st.floats(min_value=-math.pi, max_value=math.pi))
def test_rudder_is_bounded_and_turns_toward_the_command(cmd, heading):
    gains = heading_gains(Params.defaults())
    rudder, _ = rudder_for_heading(gains, PidState(), heading_cmd_rad=cmd, heading_rad=heading,
                                   yaw_rate_radps=0.0, dt_s=0.1)
    error = (cmd - heading + math.pi) % (2 * math.pi) - math.pi
    assert -1.0 <= rudder <= 1.0
    if abs(error) > 1e-6:
        assert math.copysign(1.0, rudder) == math.copysign(1.0, error)


def test_throttle_feed_forward_and_coasting():
    params = Params.defaults()
    gains = speed_gains(params)
    throttle, _ = throttle_for_speed(gains, PidState(), speed_cmd_mps=6.0, speed_mps=6.0, speed_max_mps=12.0, dt_s=0.1)
    assert throttle == pytest.approx(0.5)
    throttle, state = throttle_for_speed(gains, PidState(integral=0.2), speed_cmd_mps=0.0, speed_mps=6.0,
                                         speed_max_mps=12.0, dt_s=0.1)
    assert throttle == 0.0 and state.integral == 0.0
    throttle, _ = throttle_for_speed(gains, PidState(), speed_cmd_mps=12.0, speed_mps=0.0, speed_max_mps=12.0, dt_s=0.1)
    assert throttle == 1.0


def test_gains_are_validated():
    with pytest.raises(ValueError, match="kp"):
        PidGains(kp=-1.0)
    with pytest.raises(ValueError, match="output_min"):
        PidGains(kp=1.0, output_min=1.0, output_max=0.0)
