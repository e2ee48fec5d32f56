"""Simulator throughput: lockstep steps per second for 5, 20 and 50 vessels over loopback UDP,
and where the time of one step goes.

    python benchmarks/bench_sim.py [--duration-s 30] [--fleets 5,20,50]

For each fleet size it runs ``fleetpilot sim`` as a process against minimal autopilots (all in
one separate ``python -m sim.standin`` process, answering each HIL frame with fixed controls)
and reads steps and wall time from ``sim-summary.json``. Then, in this process and without any
I/O, it times the simulator's own work per step: the vessel model, the range sensor (open
water, and with a coast in range), the ground-truth checks, and the MAVLink encoding of each
vessel's frame and decoding of its reply. Numbers depend on the machine and its load (this
one has 2 shared cores): compare rows, not runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.navigation.chart import Chart
from autopilot.mavlink.hil import decode_actuators, encode_actuators, encode_hil_state, encode_obstacle_distance
from autopilot.ports import FleetPorts
from autopilot.scenario import load_scenario
from sim.vessel_model import step_vessel
from sim.world import World


def scenario_text(n_vessels: int) -> str:
    """A fleet on a grid 120 m apart (each sees its neighbours), with a few obstacles."""
    side = math.ceil(math.sqrt(n_vessels))
    vessels = []
    for i in range(n_vessels):
        x, y = (i % side) * 120.0, (i // side) * 120.0
        role = "leader" if i == 0 else "follower"
        vessels.append(f'[[vessels]]\nsysid = {i + 1}\nrole = "{role}"\nxy_m = [{x}, {y}]\n'
                       f'speed_kn = 15.0\ncourse_deg = 0.0\n')
    obstacles = "".join(f"[[obstacles]]\nxy_m = [{x}, {y}]\ncollision_radius_m = 40.0\n"
                        for x, y in ((300.0, 900.0), (-200.0, 1500.0), (600.0, 2500.0)))
    return (f'name = "bench-{n_vessels}"\n[world]\norigin = {{ lat_deg = 30.0, lon_deg = 122.0 }}\n'
            f'{obstacles}[mission]\nwaypoints_xy_m = [[0.0, 8000.0]]\n' + "\n".join(vessels))


def free_port_base() -> int:
    for base in range(20_000, 40_000, 100):
        ports = FleetPorts(port_base=base)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((ports.host, ports.sim_hil))
                return base
            except OSError:
                continue
    raise RuntimeError("no free UDP port for the simulator")


def lockstep_run(n_vessels: int, duration_s: float, work: Path) -> dict:
    """Steps and wall time of one simulator run driven by minimal autopilots."""
    scenario = work / f"bench-{n_vessels}.toml"
    scenario.write_text(scenario_text(n_vessels))
    base = free_port_base()
    out = work / f"out-{n_vessels}"
    standins = subprocess.Popen([sys.executable, "-m", "sim.standin", "--port-base", str(base),
                                 "--sysids", f"1-{n_vessels}", "--rudder", "0.05", "--throttle", "0.6"])
    try:
        subprocess.run([sys.executable, "-m", "autopilot", "sim", str(scenario), "--port-base", str(base),
                        "--duration-s", str(duration_s), "--out", str(out), "--reply-timeout-s", "5"],
                       check=True, stderr=subprocess.DEVNULL, timeout=600)
    finally:
        standins.terminate()
        standins.wait(timeout=10)
    return json.loads((out / "sim-summary.json").read_text())


def per_call_s(fn, *, repeat: int, rounds: int = 5) -> float:
    """Seconds per call: the best of ``rounds`` rounds (timeit's rule: the least disturbed by
    the other processes on the machine)."""
    fn()
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def in_process_costs(n_vessels: int, work: Path) -> dict[str, float]:
    """Seconds per step of each part of the simulator's own work, for the whole fleet."""
    sc = load_scenario(work / f"bench-{n_vessels}.toml")
    world = World(sc)
    repeat = max(20, 1000 // n_vessels)
    model = per_call_s(lambda: step_vessel(world.state, rudder_cmd=world.rudder_cmd, throttle_cmd=world.throttle_cmd,
                                           current_xy_mps=world.current_xy_mps, params=world.params,
                                           dt_s=world.step_s), repeat=repeat)
    sensor = per_call_s(world.scan_ranges_m, repeat=repeat)
    checks = per_call_s(world._check, repeat=repeat)
    navs = per_call_s(world.nav_states, repeat=repeat)
    # a coast 100 m east of every vessel: the land ray-march runs for all of them
    coast_x_m = 2000.0
    chart = Chart.open_water(min_xy_m=(-2000.0, -2000.0), max_xy_m=(coast_x_m + 1000.0, 10_000.0), cell_m=25.0,
                             geo=sc.world.origin)
    land = chart.land.copy()
    land[:, int((coast_x_m + 2000.0) / 25.0):] = True  # land from x = coast_x_m east
    coast = World(dataclasses.replace(sc, chart=Chart(land=land, cell_m=25.0, origin_xy_m=chart.origin_xy_m,
                                                      geo=sc.world.origin)))
    coast.state = dataclasses.replace(coast.state, x_m=np.full(n_vessels, coast_x_m - 100.0))
    coast._check()
    assert not coast._fix.blocked.any() and np.isfinite(coast.scan_ranges_m()[:, 18]).all()
    sensor_coast = per_call_s(coast.scan_ranges_m, repeat=max(20, repeat // 4))

    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    nav = world.nav_states()[1]
    scan = world.scan_ranges_m()[0]

    def encode_one():
        encode_obstacle_distance(mav, time_s=nav.time_s, distances_m=scan, max_range_m=200.0).pack(mav)
        encode_hil_state(mav, time_s=nav.time_s, xy_m=nav.xy_m, heading_rad=nav.heading_rad, vel_xy_mps=nav.vel_xy_mps,
                         yaw_rate_radps=nav.yaw_rate_radps, water_speed_mps=nav.water_speed_mps,
                         geo=sc.world.origin).pack(mav)

    reply = encode_actuators(time_usec=100_000, rudder=0.1, throttle=0.6, armed=True).pack(mav)
    parser = mavlink.MAVLink(None)
    encode = per_call_s(encode_one, repeat=500) * n_vessels
    decode = per_call_s(lambda: decode_actuators(parser.parse_buffer(reply)[0]), repeat=500) * n_vessels
    return {"model": model, "sensor": sensor, "sensor_coast": sensor_coast, "checks": checks, "navs": navs,
            "encode": encode, "decode": decode}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=30.0, help="simulation seconds per run (default 30)")
    parser.add_argument("--fleets", default="5,20,50", help="fleet sizes (default 5,20,50)")
    args = parser.parse_args()
    sizes = [int(n) for n in args.fleets.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
        work = Path(tmp)
        rows = []
        for n in sizes:
            summary = lockstep_run(n, args.duration_s, work)
            costs = in_process_costs(n, work)
            rows.append((n, summary, costs))

    print(f"lockstep over loopback UDP, {args.duration_s:g} s of simulation at step 0.1 s, "
          "minimal autopilots in one separate process")
    print(f"{'vessels':>7} {'steps/s':>8} {'ms/step':>8} {'us/vessel':>10} {'x real time':>11}")
    for n, s, _ in rows:
        per_step_s = s["wall_time_s"] / s["steps"]
        print(f"{n:>7} {s['steps'] / s['wall_time_s']:>8.0f} {per_step_s * 1e3:>8.2f} "
              f"{per_step_s / n * 1e6:>10.0f} {s['realtime_factor']:>11.1f}")
    print()
    print("the simulator's own work per step, in-process without I/O (microseconds for the whole fleet;")
    print("per vessel in brackets); sensor+coast: every vessel 100 m from a coast, land ray-march on")
    names = ("model", "sensor", "sensor_coast", "checks", "navs", "encode", "decode")
    print(f"{'vessels':>7} " + " ".join(f"{k:>17}" for k in names) + f" {'total':>17}")
    for n, _, c in rows:
        total = sum(c[k] for k in names if k != "sensor_coast")
        cells = [f"{c[k] * 1e6:7.0f} ({c[k] / n * 1e6:5.1f})" for k in names]
        print(f"{n:>7} " + " ".join(f"{x:>17}" for x in cells) + f" {total * 1e6:7.0f} ({total / n * 1e6:5.1f})")
    if len(rows) > 1:
        (n0, s0, _), (n1, s1, _) = rows[0], rows[-1]
        per0, per1 = s0["wall_time_s"] / s0["steps"], s1["wall_time_s"] / s1["steps"]
        print()
        print(f"cost per step grows {per1 / per0:.1f}x from {n0} to {n1} vessels ({n1 / n0:.0f}x the vessels): "
              f"about {(per1 - per0) / (n1 - n0) * 1e6:.0f} us per added vessel")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
