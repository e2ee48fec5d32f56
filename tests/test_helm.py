"""The helm in closed loop with the simulator's vessel model (no sockets): station keeping, the
leader flying the FMS route across the island chart to its goal without touching land, the
waypoint reports and HOLD at the end; the chart-edge guard."""

from __future__ import annotations

import math

import pytest

from autopilot.navigation.helm import Helm
from autopilot.state import NavState
from autopilot.mavlink.modes import Mode
from autopilot.vessel.params import params_for_vessel
from autopilot.scenario import load_scenario
from autopilot.vessel.process import plan_route
from sim.vessel_model import VesselParams, VesselState, step_vessel, velocity_over_ground_xy_mps

STEP_S = 0.1


def _nav(chart, state: VesselState, t_s: float) -> NavState:
    vx, vy = velocity_over_ground_xy_mps(state, current_xy_mps=(0.0, 0.0))
    lat, lon = chart.latlon_of((float(state.x_m), float(state.y_m)))
    return NavState(time_s=t_s, xy_m=(float(state.x_m), float(state.y_m)), heading_rad=float(state.heading_rad),
                    vel_xy_mps=(float(vx), float(vy)), yaw_rate_radps=float(state.yaw_rate_radps),
                    water_speed_mps=float(state.surge_mps), lat_deg=lat, lon_deg=lon)


def _fly(helm: Helm, state: VesselState, *, seconds: float, plan=None, stop=None):
    model = VesselParams()
    events, t = [], 0.0
    track = []
    while t < seconds:
        nav = _nav(helm.chart, state, t)
        out = helm.step(nav)
        events += list(out.events) + list(helm.take_events())
        request = helm.take_plan_request()
        if request is not None:
            helm.accept_route(request.generation, plan(request))
        track.append(nav.xy_m)
        if stop is not None and stop(helm, events):
            break
        state = step_vessel(state, rudder_cmd=out.rudder, throttle_cmd=out.throttle, current_xy_mps=(0.0, 0.0),
                            params=model, dt_s=STEP_S)
        t += STEP_S
    return state, events, track


def test_leader_flies_the_fms_route_across_the_islands_and_holds_at_the_goal(missions_dir):
    scenario = load_scenario(missions_dir / "paper-fms-route.toml")
    leader = scenario.leader
    helm = Helm(params=params_for_vessel(scenario), chart=scenario.chart, home_xy_m=leader.xy_m)
    helm.set_mission(scenario.mission.waypoints_xy_m)
    state = VesselState(x_m=leader.xy_m[0], y_m=leader.xy_m[1], heading_rad=leader.course_rad,
                        surge_mps=leader.speed_mps, yaw_rate_radps=0.0, rudder_rad=0.0)
    helm.step(_nav(scenario.chart, state, 0.0))
    helm.set_armed(True)
    assert helm.set_mode(Mode.AUTO) is None

    def plan(request):
        return plan_route(scenario.chart, request, method="fms", safety_distance_m=scenario.mission.safety_distance_m)

    state, events, track = _fly(helm, state, seconds=scenario.mission.time_limit_s, plan=plan,
                                stop=lambda h, ev: h.mode == Mode.HOLD and h.mission_complete)
    goal = scenario.mission.waypoints_xy_m[-1]
    assert helm.mission_complete and helm.mode == Mode.HOLD
    assert [e.seq for e in events if e.kind == "reached"] == list(range(1, len(scenario.mission.waypoints_xy_m) + 1))
    assert math.dist(track[-1], goal) <= helm.params["WP_RADIUS"] + 1.0
    clearance = scenario.chart.clearance_m(track)
    assert not any(scenario.chart.is_land(p) for p in track[::5])
    assert clearance.min() > 200.0  # the FMS route keeps well clear of land (flown: ~370 m)
    assert helm.station_xy_m == pytest.approx(goal)


def test_hold_keeps_station_within_its_radius(missions_dir):
    scenario = load_scenario(missions_dir / "paper-fms-route.toml")
    helm = Helm(params=params_for_vessel(scenario), chart=scenario.chart, home_xy_m=(0.0, 0.0))
    state = VesselState(x_m=0.0, y_m=0.0, heading_rad=0.0, surge_mps=7.7, yaw_rate_radps=0.0, rudder_rad=0.0)
    helm.step(_nav(scenario.chart, state, 0.0))
    helm.set_armed(True)
    helm.set_mode(Mode.HOLD)
    state, _, track = _fly(helm, state, seconds=600.0)
    late = track[len(track) // 2:]
    assert max(math.dist(p, (0.0, 0.0)) for p in late) < helm.params["HOLD_RADIUS"] + 120.0


def test_chart_edge_ahead_switches_to_hold(missions_dir):
    scenario = load_scenario(missions_dir / "paper-fms-route.toml")
    x_min, x_max, y_min, y_max = scenario.chart.extent_xy_m
    helm = Helm(params=params_for_vessel(scenario), chart=scenario.chart, home_xy_m=(0.0, 0.0))
    # GUIDED has no target: it keeps station; drive it out by hand with FOLLOW's station far away
    state = VesselState(x_m=x_max - 60.0, y_m=0.0, heading_rad=math.pi / 2, surge_mps=7.7, yaw_rate_radps=0.0,
                        rudder_rad=0.0)
    helm.step(_nav(scenario.chart, state, 0.0))
    helm.set_mode(Mode.GUIDED)
    out = helm.step(_nav(scenario.chart, state, 0.1))
    assert helm.mode == Mode.HOLD
    assert any("Chart edge" in e.text for e in out.events)
    assert helm.station_xy_m[0] <= x_max - helm.params["CHART_MARGIN_M"]
