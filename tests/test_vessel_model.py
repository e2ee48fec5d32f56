"""The 3-DOF vessel model against its analytic first-order solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.vessel_model import VesselParams, VesselState, step_vessel, velocity_over_ground_xy_mps

P = VesselParams()
DT_S = 0.1


def _state(*, heading_rad=0.0, surge_mps=0.0, yaw_rate_radps=0.0, rudder_rad=0.0, x_m=0.0, y_m=0.0):
    return VesselState(x_m=x_m, y_m=y_m, heading_rad=heading_rad, surge_mps=surge_mps,
                       yaw_rate_radps=yaw_rate_radps, rudder_rad=rudder_rad)


def _run(state, *, seconds, rudder=0.0, throttle=0.0, current=(0.0, 0.0), params=P, dt_s=DT_S):
    out = [state]
    for _ in range(round(seconds / dt_s)):
        state = step_vessel(state, rudder_cmd=rudder, throttle_cmd=throttle, current_xy_mps=current,
                            params=params, dt_s=dt_s)
        out.append(state)
    return out


def test_defaults_are_a_fast_patrol_craft():
    knot = 1852.0 / 3600.0
    assert P.max_speed_mps == pytest.approx(25 * knot)
    assert 3.0 <= P.yaw_time_constant_s <= 5.0
    # a few boat lengths: the steady full-rudder circle at 15 kn
    assert 2.0 * P.length_m <= P.turning_radius_m(P.max_rudder_rad) <= 5.0 * P.length_m


def test_speed_step_response_is_the_first_order_solution():
    """T_u u' + u = u_c: u(t) = u_c (1 - exp(-t / T_u)) from rest."""
    states = _run(_state(), seconds=30.0, throttle=0.6)
    u_c = 0.6 * P.max_speed_mps
    for k, s in enumerate(states):
        t = k * DT_S
        assert s.surge_mps == pytest.approx(u_c * (1.0 - math.exp(-t / P.surge_time_constant_s)), abs=1e-9)


def test_astern_is_weaker_than_ahead():
    end = _run(_state(), seconds=60.0, throttle=-1.0)[-1]
    assert end.surge_mps == pytest.approx(-P.max_astern_speed_mps, rel=1e-4)
    assert P.max_astern_speed_mps < 0.5 * P.max_speed_mps


def test_yaw_rate_step_response_is_the_first_order_solution():
    """T r' + r = K delta at constant speed, rudder already at delta: r(t) = K delta (1 - e^(-t/T))
    and psi(t) = K delta (t - T (1 - e^(-t/T)))."""
    u = P.yaw_gain_reference_speed_mps
    delta = 0.5 * P.max_rudder_rad
    states = _run(_state(surge_mps=u, rudder_rad=delta), seconds=20.0, rudder=0.5,
                  throttle=float(P.throttle_for_speed(u)))
    r_ss = P.yaw_gain_per_s * delta
    T = P.yaw_time_constant_s
    for k, s in enumerate(states):
        t = k * DT_S
        assert s.yaw_rate_radps == pytest.approx(r_ss * (1.0 - math.exp(-t / T)), abs=1e-9)
        psi = r_ss * (t - T * (1.0 - math.exp(-t / T)))
        assert s.heading_rad == pytest.approx((psi + math.pi) % (2 * math.pi) - math.pi, abs=1e-9)


def test_rudder_moves_at_its_rate_limit_up_to_its_limit():
    states = _run(_state(surge_mps=5.0), seconds=3.0, rudder=1.0, throttle=0.4)
    for k, s in enumerate(states):
        expected = min(P.max_rudder_rate_radps * k * DT_S, P.max_rudder_rad)
        assert s.rudder_rad == pytest.approx(expected, abs=1e-12)


def _circle_fit(x, y):
    """Least-squares (Kasa) circle: centre and radius."""
    a = np.column_stack((2 * x, 2 * y, np.ones_like(x)))
    (cx, cy, c), *_ = np.linalg.lstsq(a, x**2 + y**2, rcond=None)
    return cx, cy, math.sqrt(c + cx**2 + cy**2)


@pytest.mark.parametrize("speed_kn", [15.0, 25.0])
@pytest.mark.parametrize("rudder", [1.0, 0.4])
def test_steady_turning_circle_is_U_over_K_delta(speed_kn, rudder):
    """R = U / (K(U) delta); with K proportional to speed the circle is the same at any speed."""
    u = speed_kn * 1852.0 / 3600.0
    delta = rudder * P.max_rudder_rad
    states = _run(_state(surge_mps=u, rudder_rad=delta), seconds=120.0, rudder=rudder,
                  throttle=float(P.throttle_for_speed(u)))
    tail = states[len(states) // 2:]  # transients (T = 4.7 s) long gone
    x = np.array([s.x_m for s in tail])
    y = np.array([s.y_m for s in tail])
    _, _, radius = _circle_fit(x, y)
    expected = u / (float(P.yaw_gain_at(u)) * delta)
    assert radius == pytest.approx(expected, rel=1e-4)
    assert radius == pytest.approx(P.turning_radius_m(delta), rel=1e-4)
    assert tail[-1].yaw_rate_radps == pytest.approx(u / expected, rel=1e-6)  # starboard: clockwise


def test_drifts_with_the_current_at_the_currents_speed():
    current = (0.6, -0.8)  # 1 m/s towards south-east
    states = _run(_state(heading_rad=1.0), seconds=50.0, current=current)
    end = states[-1]
    assert (end.x_m, end.y_m) == pytest.approx((0.6 * 50.0, -0.8 * 50.0), abs=1e-9)
    vx, vy = velocity_over_ground_xy_mps(end, current_xy_mps=current)
    assert math.hypot(vx, vy) == pytest.approx(1.0)
    assert end.heading_rad == pytest.approx(1.0)  # no rudder, no turning


def test_velocity_over_ground_is_surge_plus_current():
    s = _state(heading_rad=math.pi / 2, surge_mps=5.0)  # heading east
    vx, vy = velocity_over_ground_xy_mps(s, current_xy_mps=(0.0, 1.0))
    assert (vx, vy) == pytest.approx((5.0, 1.0))
    end = _run(s, seconds=10.0, throttle=float(P.throttle_for_speed(5.0)), current=(0.0, 1.0))[-1]
    assert (end.x_m, end.y_m) == pytest.approx((50.0, 10.0), abs=1e-9)


def test_a_fleet_of_arrays_steps_like_each_vessel_alone():
    fleet = _state(heading_rad=np.array([0.0, 1.0, -2.0]), surge_mps=np.array([0.0, 5.0, 9.0]),
                   yaw_rate_radps=np.array([0.0, 0.1, -0.05]), rudder_rad=np.array([0.0, 0.2, -0.3]),
                   x_m=np.zeros(3), y_m=np.zeros(3))
    rudder, throttle = np.array([1.0, -0.3, 0.0]), np.array([0.5, 0.0, -1.0])
    both = step_vessel(fleet, rudder_cmd=rudder, throttle_cmd=throttle, current_xy_mps=(0.2, 0.1), params=P, dt_s=0.1)
    for i in range(3):
        one = step_vessel(_state(heading_rad=fleet.heading_rad[i], surge_mps=fleet.surge_mps[i],
                                 yaw_rate_radps=fleet.yaw_rate_radps[i], rudder_rad=fleet.rudder_rad[i]),
                          rudder_cmd=rudder[i], throttle_cmd=throttle[i], current_xy_mps=(0.2, 0.1),
                          params=P, dt_s=0.1)
        for name in ("x_m", "y_m", "heading_rad", "surge_mps", "yaw_rate_radps", "rudder_rad"):
            assert getattr(both, name)[i] == pytest.approx(float(getattr(one, name)), abs=1e-12)


def test_nan_commands_are_neutral_and_bad_parameters_are_refused():
    s = step_vessel(_state(surge_mps=5.0), rudder_cmd=float("nan"), throttle_cmd=float("nan"),
                    current_xy_mps=(0.0, 0.0), params=P, dt_s=0.1)
    assert s.rudder_rad == 0.0 and s.surge_mps < 5.0
    with pytest.raises(ValueError, match="yaw_gain_per_s"):
        VesselParams(yaw_gain_per_s=-0.1)
    with pytest.raises(ValueError, match="max_astern_speed_mps"):
        VesselParams(max_astern_speed_mps=20.0)
    with pytest.raises(ValueError, match="dt_s"):
        step_vessel(s, rudder_cmd=0.0, throttle_cmd=0.0, current_xy_mps=(0.0, 0.0), params=P, dt_s=0.0)


_unit = st.floats(-1.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(heading=st.floats(-math.pi, math.pi - 1e-9), surge=st.floats(-2.0, 12.0), rudder=_unit,
       throttle=_unit, cx=st.floats(-2.0, 2.0), cy=st.floats(-2.0, 2.0))
def test_two_half_steps_equal_one_step_when_the_rudder_has_settled(heading, surge, rudder, throttle, cx, cy):
    """The integrator is consistent: with the rudder at its command, halving the step changes the
    result only by Simpson's O(h^5) error."""
    s = _state(heading_rad=heading, surge_mps=surge, rudder_rad=rudder * P.max_rudder_rad, yaw_rate_radps=0.05)
    kw = dict(rudder_cmd=rudder, throttle_cmd=throttle, current_xy_mps=(cx, cy), params=P)
    one = step_vessel(s, dt_s=0.1, **kw)
    two = step_vessel(step_vessel(s, dt_s=0.05, **kw), dt_s=0.05, **kw)
    assert (two.x_m, two.y_m) == pytest.approx((one.x_m, one.y_m), abs=1e-5)
    assert two.surge_mps == pytest.approx(one.surge_mps, abs=1e-9)
    assert -math.pi <= one.heading_rad < math.pi
    assert abs(one.rudder_rad) <= P.max_rudder_rad + 1e-12
