"""The vessel's motion: a 3-DOF surface-vessel model (east, north, heading; surge speed, yaw rate).

Equations (local frame x east, y north; heading psi clockwise from north; rudder delta > 0 to
starboard turns the bow clockwise, r > 0):

- rudder servo:   delta' = clip(delta_c - delta, -delta_rate_max * dt, +delta_rate_max * dt) / dt,
  |delta_c| <= delta_max, delta_c = rudder_cmd * delta_max   (amplitude and rate saturation of the
  steering machine, as in Fossen's MSS / PythonVehicleSimulator ship models)
- Nomoto steering: T r' + r = K(u) delta   (Fossen 2021's first-order Nomoto model),
  with K scaled by the speed through the water, K(u) = K_ref * u / u_ref, as Fossen's
  nondimensional gain K' = K L / U is (roughly) constant for a given hull. The steady turning
  radius R = u / r = u / (K(u) delta) = u_ref / (K_ref delta) is then independent of speed, as for
  a real hull, and a stopped boat does not turn on its rudder. T is kept at its cruise value.
- surge:          T_u u' + u = u_c(throttle),  u_c = throttle * u_max ahead, throttle * u_astern
  astern (throttle sets propeller rpm; for a hull with quadratic drag the steady speed is
  proportional to rpm, so linear in throttle)
- kinematics:     x' = u sin(psi) + c_x,  y' = u cos(psi) + c_y,  psi' = r   (no sway: a 3-DOF
  kinematic model; a steady irrotational current c adds to the velocity through the water, as
  in Fossen 2021's relative-velocity formulation of currents)

Integration is fixed-step: each call advances by ``dt_s`` in ``n = ceil(dt_s / max_substep_s)``
equal substeps. Within a substep the rudder ramps linearly (its mean angle drives the yaw), and
surge and yaw rate use their exact exponential solutions for the substep's constant inputs
(so step responses are the analytic first-order curves to rounding); heading is the exact
integral of the exponential yaw rate, and position is integrated by Simpson's rule on the
analytic u(s), psi(s) (error O(h^5)).

Every function here is pure and elementwise: a :class:`VesselState` may hold floats (one
vessel) or equal-length numpy arrays (a fleet, one element per vessel).

Reference: T. I. Fossen (2021), *Handbook of Marine Craft Hydrodynamics and Motion Control*,
2nd ed., Wiley; and his PythonVehicleSimulator (MIT licence), whose frigate model anchors T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.units import KNOT_MPS


@dataclass(frozen=True, kw_only=True)
class VesselParams:
    """A small fast patrol-size craft: about 15 m, cruising at the paper's 15 kn, sprinting to
    25 kn. Ranges are checked on construction (ValueError)."""

    #: overall length, m (a patrol-size craft; sets the turning circle's scale)
    length_m: float = 15.0
    #: radius of the hull's collision circle, m: half the length, so the circle covers the hull
    hull_radius_m: float = 7.5
    #: steady speed at full ahead throttle, m/s (25 kn: the sprint speed the issue asks for)
    max_speed_mps: float = 25.0 * KNOT_MPS
    #: steady speed at full astern throttle, m/s (5 kn: propellers and hulls are weaker astern)
    max_astern_speed_mps: float = 5.0 * KNOT_MPS
    #: surge time constant T_u, s (chosen: 0 to 95 % of a new speed in 3 T_u = 12 s, a light
    #: planing craft; not from a cited hull)
    surge_time_constant_s: float = 4.0
    #: Nomoto time constant T, s: Fossen's frigate (PythonVehicleSimulator frigate.py, L = 100 m,
    #: T = 27 s at 9 m/s, so T' = T U / L = 2.4) scaled to L = 15 m at 15 kn: T = T' L / U = 4.7 s
    yaw_time_constant_s: float = 4.7
    #: Nomoto gain K at the reference speed, 1/s: chosen so the steady turning radius with full
    #: rudder, R = U / (K delta_max), is 3 boat lengths (45 m) at 15 kn; K' = K L / U = 0.55
    yaw_gain_per_s: float = 0.28
    #: the speed at which ``yaw_gain_per_s`` holds, m/s (the paper's 15 kn cruise)
    yaw_gain_reference_speed_mps: float = 15.0 * KNOT_MPS
    #: rudder amplitude limit, rad (35 deg: the usual hard-over angle of ships' rudders)
    max_rudder_rad: float = math.radians(35.0)
    #: rudder rate limit, rad/s (20 deg/s: small-craft hydraulic steering; ships' steering gear
    #: is 2.3-7 deg/s, the frigate model above uses 10 deg/s)
    max_rudder_rate_radps: float = math.radians(20.0)
    #: longest integration substep, s (the default lockstep step of 0.1 s is one substep: the
    #: first-order parts are exact and Simpson's rule is O(h^5), so more buys nothing measurable)
    max_substep_s: float = 0.1

    def __post_init__(self) -> None:
        positive = (
            "length_m", "hull_radius_m", "max_speed_mps", "max_astern_speed_mps",
            "surge_time_constant_s", "yaw_time_constant_s", "yaw_gain_per_s",
            "yaw_gain_reference_speed_mps", "max_rudder_rate_radps", "max_substep_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"VesselParams.{name} must be a positive finite number, got {value!r}")
        if not 0.0 < self.max_rudder_rad <= math.radians(60.0):
            raise ValueError(f"VesselParams.max_rudder_rad must be in (0, 60 deg], got {self.max_rudder_rad!r}")
        if self.max_astern_speed_mps > self.max_speed_mps:
            raise ValueError("VesselParams.max_astern_speed_mps must not exceed max_speed_mps")

    def yaw_gain_at(self, surge_mps):
        """Nomoto gain K(u) = K_ref * u / u_ref, 1/s (negative astern: the rudder then turns the
        other way)."""
        return self.yaw_gain_per_s * np.asarray(surge_mps) / self.yaw_gain_reference_speed_mps

    def steady_speed_mps(self, throttle):
        """The surge speed a throttle setting in [-1, 1] settles to, m/s."""
        thr = _unit(throttle)
        return np.where(thr >= 0.0, thr * self.max_speed_mps, thr * self.max_astern_speed_mps)

    def throttle_for_speed(self, surge_mps):
        """The throttle in [-1, 1] whose steady speed is ``surge_mps`` (clipped to the limits)."""
        u = np.asarray(surge_mps, dtype=float)
        return np.clip(np.where(u >= 0.0, u / self.max_speed_mps, u / self.max_astern_speed_mps), -1.0, 1.0)

    def turning_radius_m(self, rudder_rad: float) -> float:
        """Steady turning radius R = u / (K(u) delta) = u_ref / (K_ref delta), m (any speed ahead)."""
        return self.yaw_gain_reference_speed_mps / (self.yaw_gain_per_s * abs(rudder_rad))


def _unit(command):
    """A command clipped to [-1, 1], NaN as 0 (without np.clip's per-call overhead)."""
    c = np.asarray(command, dtype=float)
    return np.minimum(np.maximum(np.where(np.isnan(c), 0.0, c), -1.0), 1.0)


@dataclass(frozen=True, kw_only=True)
class VesselState:
    """Ground truth of one vessel (floats) or a fleet (arrays, one element per vessel).

    x east and y north in metres; heading clockwise from north in [-pi, pi); surge speed through
    the water along the heading (negative astern); yaw rate clockwise positive; rudder angle
    positive to starboard."""

    x_m: float | np.ndarray
    y_m: float | np.ndarray
    heading_rad: float | np.ndarray
    surge_mps: float | np.ndarray
    yaw_rate_radps: float | np.ndarray
    rudder_rad: float | np.ndarray


def velocity_over_ground_xy_mps(
    state: VesselState, *, current_xy_mps: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity over ground (east, north), m/s: surge along the heading plus the current."""
    return (state.surge_mps * np.sin(state.heading_rad) + current_xy_mps[0],
            state.surge_mps * np.cos(state.heading_rad) + current_xy_mps[1])


def step_vessel(
    state: VesselState,
    *,
    rudder_cmd,
    throttle_cmd,
    current_xy_mps: tuple[float, float],
    params: VesselParams,
    dt_s: float,
) -> VesselState:
    """Advance ``state`` by ``dt_s`` seconds under constant commands (each in [-1, 1]: rudder +1
    full starboard, throttle +1 full ahead; NaN is taken as 0) and a steady current (east,
    north, m/s). Returns the new state; the input is not modified."""
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive finite number, got {dt_s!r}")
    n = max(1, math.ceil(dt_s / params.max_substep_s - 1e-9))
    h = dt_s / n
    t_u, t_r = params.surge_time_constant_s, params.yaw_time_constant_s
    decay_u_half, decay_u = math.exp(-0.5 * h / t_u), math.exp(-h / t_u)
    decay_r_half, decay_r = math.exp(-0.5 * h / t_r), math.exp(-h / t_r)
    cx, cy = float(current_xy_mps[0]), float(current_xy_mps[1])

    delta_c = _unit(rudder_cmd) * params.max_rudder_rad
    u_c = params.steady_speed_mps(throttle_cmd)
    max_turn = params.max_rudder_rate_radps * h

    x, y, psi = state.x_m, state.y_m, state.heading_rad
    u, r, delta = state.surge_mps, state.yaw_rate_radps, state.rudder_rad
    for _ in range(n):
        delta_next = delta + np.minimum(np.maximum(delta_c - delta, -max_turn), max_turn)
        delta_mean = 0.5 * (delta + delta_next)
        # surge: exact first-order response, at mid-substep and at its end
        u_mid = u_c + (u - u_c) * decay_u_half
        u_end = u_c + (u - u_c) * decay_u
        # yaw: r(s) = r_ss + (r0 - r_ss) e^(-s/T), psi(s) = psi0 + r_ss s + (r0 - r_ss) T (1 - e^(-s/T))
        r_ss = params.yaw_gain_at(u_mid) * delta_mean
        r_end = r_ss + (r - r_ss) * decay_r
        psi_mid = psi + r_ss * 0.5 * h + (r - r_ss) * t_r * (1.0 - decay_r_half)
        psi_end = psi + r_ss * h + (r - r_ss) * t_r * (1.0 - decay_r)
        # position: Simpson's rule on x' = u sin(psi) + c_x, y' = u cos(psi) + c_y
        x = x + h / 6.0 * (u * np.sin(psi) + 4.0 * u_mid * np.sin(psi_mid) + u_end * np.sin(psi_end)) + cx * h
        y = y + h / 6.0 * (u * np.cos(psi) + 4.0 * u_mid * np.cos(psi_mid) + u_end * np.cos(psi_end)) + cy * h
        psi, u, r, delta = psi_end, u_end, r_end, delta_next
    return VesselState(
        x_m=x, y_m=y, heading_rad=(psi + math.pi) % (2.0 * math.pi) - math.pi,
        surge_mps=u, yaw_rate_radps=r, rudder_rad=delta,
    )
