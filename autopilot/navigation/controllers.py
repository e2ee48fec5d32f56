"""Heading and speed controllers: PID with anti-windup, as pure step functions.

Both are the textbook parallel PID (Fossen 2021, sec. 15.3, the PID autopilot for the Nomoto
model; Astrom and Murray, Feedback Systems, 2nd ed., sec. 11.3 for the windup fix):

    u = kp * e + ki * integral(e) - kd * d(measurement)/dt (+ feed-forward),   u in [lo, hi]

- derivative on the measurement (no derivative kick when the set-point jumps): the heading
  loop uses the measured yaw rate directly;
- anti-windup by conditional integration (clamping): the integral does not grow while the
  output is saturated in the direction the error pushes, and it is bounded by ``integral_limit``;
- explicit state: a :class:`PidState` goes in and a new one comes out; nothing is mutated.

Sign conventions: heading and course in radians clockwise from north, yaw rate positive
clockwise; rudder +1 swings the bow clockwise (autopilot.mavlink.hil); throttle +1 full ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.geo import wrap_pi
from autopilot.scenario import ParamValues


@dataclass(frozen=True, kw_only=True)
class PidGains:
    """Gains and limits of one loop; units depend on the loop (see the factories below)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    integral_limit: float = 1.0  # bound on |ki * integral|, output units
    output_min: float = -1.0
    output_max: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "integral_limit"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"PidGains.{name} must be finite and >= 0, got {value}")
        if not self.output_min < self.output_max:
            raise ValueError(f"PidGains: output_min {self.output_min} must be below output_max {self.output_max}")


@dataclass(frozen=True, kw_only=True)
class PidState:
    """The integral term, already multiplied by ki (output units), so a gain change does not
    make the output jump."""

    integral: float = 0.0


def pid_step(
    gains: PidGains, state: PidState, *, error: float, measurement_rate: float, dt_s: float,
    feed_forward: float = 0.0,
) -> tuple[float, PidState]:
    """One step: ``(output, new_state)``.

    ``error`` = set-point - measurement; ``measurement_rate`` = d(measurement)/dt (the D term
    acts on it, with a minus sign); ``dt_s`` > 0 the time since the last step (a non-positive
    or non-finite step integrates nothing)."""
    p_term = gains.kp * error
    d_term = -gains.kd * measurement_rate
    unsat = feed_forward + p_term + state.integral + d_term
    integral = state.integral
    if gains.ki > 0.0 and dt_s > 0.0 and math.isfinite(dt_s):
        pushing_up = error > 0.0 and unsat >= gains.output_max
        pushing_down = error < 0.0 and unsat <= gains.output_min
        if not (pushing_up or pushing_down):
            integral = integral + gains.ki * error * dt_s
        integral = max(-gains.integral_limit, min(gains.integral_limit, integral))
    output = feed_forward + p_term + integral + d_term
    output = max(gains.output_min, min(gains.output_max, output))
    return output, PidState(integral=integral)


def heading_gains(params: ParamValues) -> PidGains:
    """Heading loop: error in radians, rate in rad/s, output rudder in [-1, 1]."""
    return PidGains(kp=params["HDG_P"], ki=params["HDG_I"], kd=params["HDG_D"],
                    integral_limit=params["HDG_IMAX"], output_min=-1.0, output_max=1.0)


def speed_gains(params: ParamValues) -> PidGains:
    """Speed loop: error in m/s, output throttle in [0, 1] (no astern: a surface vessel on a
    route never backs)."""
    return PidGains(kp=params["SPD_P"], ki=params["SPD_I"], kd=0.0,
                    integral_limit=params["SPD_IMAX"], output_min=0.0, output_max=1.0)


def rudder_for_heading(
    gains: PidGains, state: PidState, *, heading_cmd_rad: float, heading_rad: float,
    yaw_rate_radps: float, dt_s: float,
) -> tuple[float, PidState]:
    """Rudder in [-1, 1] that turns ``heading_rad`` toward ``heading_cmd_rad`` the short way
    round (the error is wrapped to [-pi, pi)); the yaw rate damps (derivative on measurement)."""
    return pid_step(gains, state, error=wrap_pi(heading_cmd_rad - heading_rad),
                    measurement_rate=yaw_rate_radps, dt_s=dt_s)


def throttle_for_speed(
    gains: PidGains, state: PidState, *, speed_cmd_mps: float, speed_mps: float, speed_max_mps: float,
    dt_s: float,
) -> tuple[float, PidState]:
    """Throttle in [0, 1]: feed-forward ``speed_cmd / speed_max`` (the steady state of a
    first-order surge model whose full throttle gives ``speed_max``) plus a PI on the error.
    A zero command gives zero throttle and clears the integral (the vessel coasts)."""
    if speed_cmd_mps <= 0.0:
        return 0.0, PidState()
    # speed rate unknown here: kd is 0 for this loop
    return pid_step(gains, state, error=speed_cmd_mps - speed_mps, measurement_rate=0.0, dt_s=dt_s,
                    feed_forward=speed_cmd_mps / speed_max_mps)
