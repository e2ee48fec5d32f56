"""A whole fleet in closed loop in one process, without sockets: the simulator's ground truth
(:class:`sim.world.World`: vessel model, range sensor, collisions) and one
:class:`autopilot.vessel.pilot.Pilot` per vessel, as the vessel processes run them, with the peers'
states delivered at the peer link's 5 Hz and the leader's routes handed to the followers at
once. Used by the tests of FOLLOW in closed loop and to tune the formation's defaults; the
real processes over UDP are in the e2e tests.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from autopilot.navigation.helm import Helm
from autopilot.mavlink.hil import SECTOR_INCREMENT_DEG
from autopilot.state import SectorScan
from autopilot.mavlink.modes import Mode
from autopilot.vessel.params import params_for_vessel
from autopilot.formation.peers import PeerState
from autopilot.vessel.pilot import Pilot
from autopilot.ground.report import Track, avoidance_episodes, formation_converged_s, virtual_obstacles
from autopilot.scenario import Scenario
from autopilot.vessel.streams import PEER_PERIOD_S
from autopilot.vessel.process import plan_route
from sim.world import World


@dataclass(kw_only=True)
class FleetRun:
    """What a closed-loop flight gave: per-vessel tracks (report.Track), the STATUSTEXT events
    (``{sysid, t_s, text}``), the simulator's collisions and extremes."""

    scenario: Scenario
    tracks: dict[int, Track]
    events: list[dict]
    collisions: list
    min_vessel_separation_m: float
    min_obstacle_clearance_m: float
    completed: bool
    end_s: float
    routes: list[tuple[float, tuple]] = field(default_factory=list)  # (t_s, leader route)

    @property
    def episodes(self):
        return avoidance_episodes(self.events, end_s=self.end_s)

    @property
    def virtual_obstacles(self):
        return virtual_obstacles(self.events)

    @property
    def converged_s(self) -> float | None:
        return formation_converged_s(self.tracks, followers=[v.sysid for v in self.scenario.followers],
                                     tolerance_m=self.scenario.formation.tolerance_m, episodes=self.episodes)

    def final_errors_m(self) -> dict[int, float]:
        return {s: float(t.slot_error_m[-1]) for s, t in self.tracks.items() if s != self.scenario.leader.sysid}

    def texts(self, sysid: int | None = None, prefix: str = "") -> list[tuple[float, str]]:
        return [(e["t_s"], e["text"]) for e in self.events
                if (sysid is None or e["sysid"] == sysid) and e["text"].startswith(prefix)]


def fly(scenario: Scenario, *, duration_s: float | None = None, params: Mapping[str, float] | None = None,
        record_every_s: float = 1.0) -> FleetRun:
    """Fly the scenario's mission as ``fleetpilot run`` does (the leader AUTO, the followers
    FOLLOW, all armed at t = 0) until the leader completes it or ``duration_s`` (default: the
    scenario's time limit) of simulation time passes."""
    world = World(scenario)
    step_s = world.step_s
    leader_id = scenario.leader.sysid
    pilots: dict[int, Pilot] = {}
    for v in scenario.vessels:
        p = params_for_vessel(scenario, overrides=params)
        helm = Helm(params=p, chart=scenario.chart, home_xy_m=v.xy_m)
        pilots[v.sysid] = Pilot.for_vessel(scenario, sysid=v.sysid, params=p, helm=helm)
    events: list[dict] = []
    routes: list[tuple[float, tuple]] = []
    navs = world.nav_states()

    def note(sysid: int, t_s: float, evs) -> None:
        for e in evs:
            if e.kind == "text":
                events.append({"sysid": sysid, "t_s": t_s, "text": e.text})

    def plan_if_asked(t_s: float) -> None:
        helm = pilots[leader_id].helm
        request = helm.take_plan_request()
        if request is None:
            return
        route = plan_route(pilots[leader_id].planning_chart, request, method=scenario.mission.planner,
                           safety_distance_m=scenario.mission.safety_distance_m)
        if helm.accept_route(request.generation, route):
            routes.append((t_s, tuple(route)))
            for s, pilot in pilots.items():
                if pilot.follower is not None:
                    pilot.follower.set_leader_route(route)
        note(leader_id, t_s, helm.take_events())

    for s, pilot in pilots.items():
        pilot.helm.step(navs[s])
        pilot.helm.set_armed(True)
    pilots[leader_id].helm.set_mission(scenario.mission.waypoints_xy_m)
    pilots[leader_id].helm.set_mode(Mode.AUTO)
    for s, pilot in pilots.items():
        if s != leader_id:
            pilot.helm.set_mode(Mode.FOLLOW)
    plan_if_asked(0.0)

    limit_s = scenario.mission.time_limit_s if duration_s is None else duration_s
    rows: dict[int, list] = {s: [] for s in pilots}
    next_peer_s = next_record_s = 0.0
    completed = False
    while True:
        t = world.time_s
        navs = world.nav_states()
        if t >= next_peer_s - 1e-9:
            next_peer_s += PEER_PERIOD_S
            for s, pilot in pilots.items():
                for j, nav in navs.items():
                    if j != s:
                        pilot.peers.update(PeerState(sysid=j, xy_m=nav.xy_m, velocity_xy_mps=nav.vel_xy_mps,
                                                     heading_rad=nav.heading_rad, time_s=t))
        if t >= next_record_s - 1e-9:
            next_record_s += record_every_s
            modes = {s: p.helm.mode.name for s, p in pilots.items()}
            for row in world.trajectory_rows(modes, navs):
                rows[row[1]].append(row)
        ranges = world.scan_ranges_m()
        for i, (s, pilot) in enumerate(pilots.items()):
            scan = SectorScan(time_s=t, distances_m=ranges[i], increment_deg=SECTOR_INCREMENT_DEG,
                              angle_offset_deg=0.0, max_range_m=world.sensor.range_m, north_aligned=True)
            out = pilot.step(navs[s], scan)
            note(s, t, out.events)
            world.set_controls(s, rudder=out.rudder, throttle=out.throttle)
        plan_if_asked(t)
        lead = pilots[leader_id].helm
        if lead.mission_complete and lead.mode == Mode.HOLD:
            completed = True
        if completed or t >= limit_s:
            break
        world.step()
    modes = {s: p.helm.mode.name for s, p in pilots.items()}
    for row in world.trajectory_rows(modes, world.nav_states()):
        rows[row[1]].append(row)
    tracks = {}
    for s, rs in rows.items():
        a = np.array([[r[0], r[2], r[3], r[4], r[5], math.nan if r[6] is None else r[6]] for r in rs])
        tracks[s] = Track(sysid=s, t_s=a[:, 0], xy_m=a[:, 1:3], course_deg=a[:, 3], speed_mps=a[:, 4],
                          slot_error_m=a[:, 5], modes=tuple(r[7] for r in rs))
    return FleetRun(scenario=scenario, tracks=tracks, events=events, collisions=list(world.collisions),
                    min_vessel_separation_m=world.min_vessel_separation_m,
                    min_obstacle_clearance_m=world.min_obstacle_clearance_m, completed=completed,
                    end_s=world.time_s, routes=routes)


def summary(run: FleetRun) -> str:
    """One paragraph for people: convergence, avoidance episodes, virtual obstacles, extremes."""
    eps = ", ".join(f"{e.sysid}: {e.start_s / 60:.1f}-{e.end_s / 60:.1f} min" for e in run.episodes) or "none"
    vos = ", ".join(f"{v['sysid']}@{v['t_s'] / 60:.1f} min" for v in run.virtual_obstacles) or "none"
    conv = run.converged_s
    finals = ", ".join(f"{s}: {e:.1f}" for s, e in run.final_errors_m().items())
    return (f"{run.scenario.name}: completed={run.completed} at {run.end_s / 60:.1f} min; converged "
            f"{'never' if conv is None else f'{conv / 60:.2f} min'}; final errors m {finals}; avoidance {eps}; "
            f"virtual obstacles {vos}; collisions {len(run.collisions)}; min separation "
            f"{run.min_vessel_separation_m:.1f} m; min obstacle clearance {run.min_obstacle_clearance_m:.1f} m; "
            f"re-plans {len(run.routes) - 1}")
