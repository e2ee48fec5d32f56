"""The vessel's own work per HIL step (issue 5's performance note): what one
:meth:`autopilot.vessel.pilot.Pilot.step` costs a follower keeping its slot by consensus, a follower
in avoidance with an obstacle in view, and the leader on its route, each with four fresh peers
(paper-obstacles.toml's fleet). Prints microseconds per step (median and 95th percentile) and
the parts: the lookout, the follower's law, the helm.

    python benchmarks/bench_pilot.py [--steps N]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from autopilot.formation.follower import Follower
from autopilot.navigation.helm import Helm
from autopilot.mavlink.hil import SECTOR_COUNT
from autopilot.state import NavState, SectorScan
from autopilot.mavlink.modes import Mode
from autopilot.vessel.params import params_for_vessel
from autopilot.formation.peers import PeerState
from autopilot.vessel.pilot import Pilot
from autopilot.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent


def _nav(t_s: float, xy, course_rad: float, speed_mps: float = 7.72) -> NavState:
    vel = (speed_mps * math.sin(course_rad), speed_mps * math.cos(course_rad))
    return NavState(time_s=t_s, xy_m=tuple(xy), heading_rad=course_rad, vel_xy_mps=vel, yaw_rate_radps=0.0,
                    water_speed_mps=speed_mps, lat_deg=30.0, lon_deg=122.0)


def _scan(t_s: float, obstacle_m: float | None) -> SectorScan:
    d = np.full(SECTOR_COUNT, np.inf)
    if obstacle_m is not None:
        d[7:11] = obstacle_m + np.array([3.0, 0.5, 0.0, 2.0])  # an obstacle ahead, NE, in four sectors
    return SectorScan(time_s=t_s, distances_m=d, increment_deg=5.0, angle_offset_deg=0.0, max_range_m=200.0,
                      north_aligned=True)


def _time_steps(pilot: Pilot, *, steps: int, obstacle_m: float | None, xy, course_rad: float) -> list[float]:
    scenario_peers = {1: (0.0, 0.0), 2: (-52.0, -193.0), 3: (-193.0, -52.0), 4: (-103.0, -386.0), 5: (-386.0, -103.0)}
    out = []
    for k in range(steps):
        t = 10.0 + 0.1 * k
        if k % 2 == 0:  # peers at 5 Hz
            for s, p in scenario_peers.items():
                if s != pilot.sysid:
                    pilot.peers.update(PeerState.from_course_speed(
                        sysid=s, xy_m=(p[0] + 5.46 * t, p[1] + 5.46 * t), course_rad=math.radians(45.0),
                        speed_mps=7.72, time_s=t))
        nav = _nav(t, (xy[0] + 5.46 * t, xy[1] + 5.46 * t), course_rad)
        scan = _scan(t, obstacle_m)
        t0 = time.perf_counter()
        pilot.step(nav, scan)
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args(argv)
    scenario = load_scenario(REPO / "missions" / "paper-obstacles.toml")
    course = math.radians(45.0)
    rows = []
    for name, sysid, obstacle in (("follower, consensus", 3, None), ("follower, avoiding", 3, 120.0),
                                  ("leader, on its route", 1, None)):
        params = params_for_vessel(scenario)
        helm = Helm(params=params, chart=scenario.chart, home_xy_m=scenario.vessel(sysid).xy_m)
        pilot = Pilot.for_vessel(scenario, sysid=sysid, params=params, helm=helm)
        xy = (-193.0, -52.0) if sysid == 3 else (0.0, 0.0)
        helm.step(_nav(0.0, xy, course))
        helm.set_armed(True)
        if sysid == 1:
            helm.set_mission([(5000.0, 5000.0)])
            helm.set_mode(Mode.AUTO)
            request = helm.take_plan_request()
            helm.accept_route(request.generation, [xy, (5000.0, 5000.0)])
        else:
            helm.set_mode(Mode.FOLLOW)
        samples = _time_steps(pilot, steps=args.steps, obstacle_m=obstacle, xy=xy, course_rad=course)
        samples.sort()
        median = statistics.median(samples) * 1e6
        p95 = samples[int(0.95 * len(samples))] * 1e6
        avoiding = isinstance(pilot.follower, Follower) and pilot.follower.avoidance.active
        rows.append((name + (" (in avoidance)" if avoiding else ""), median, p95))
    print(f"Pilot.step per HIL state, {args.steps} steps each (microseconds)")
    print(f"{'case':<34} {'median':>8} {'p95':>8}")
    for name, median, p95 in rows:
        print(f"{name:<34} {median:8.0f} {p95:8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
