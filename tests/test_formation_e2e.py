"""The formation's distributed parts end to end, as a user runs them: ``fleetpilot run`` with the
real processes (the simulator and one autopilot per vessel) over loopback UDP in lockstep at
``--speedup max``, judged on the outputs it leaves (metrics.json, gcs-events.jsonl,
trajectory.csv, the ground station's tlogs).

- the leader, too: an obstacle on its route is found by its sensor, marked and the route
  re-planned round it; the followers get both routes over the peer link with the mission
  protocol, keep their slots by consensus and report their slot errors (NAMED_VALUE_FLOAT
  ``SLOT_ERR`` at 1 Hz); nobody closer than the safety distance;
- a follower refuses a route from anyone but the leader (MAV_MISSION_DENIED).

The paper's experiments themselves (paper-formation.toml: the V forms and holds to the goal;
paper-obstacles.toml: the followers in the obstacles' way avoid, keep clear and return; no two
vessels closer than PEER_SAFE_DIST) are flown once each by ``tests/test_experiments.py``; they
are not flown again here.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vessel.params import Params
from autopilot.scenario import load_scenario
from test_follow import TRIO

SAFETY_DISTANCE_M = Params.defaults()["PEER_SAFE_DIST"]
RUN_TIMEOUT_S = 540.0

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(RUN_TIMEOUT_S + 60.0)]


class Run:
    """A finished ``fleetpilot run``: exit status, console output, and the files it wrote."""

    def __init__(self, scenario_path: Path, out: Path, *, port_base: int) -> None:
        self.scenario = load_scenario(scenario_path)
        self.out = out
        argv = [sys.executable, "-m", "autopilot", "run", str(scenario_path), "--out", str(out), "--no-plots",
                "--port-base", str(port_base)]
        started = time.monotonic()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            self.console, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
        self.status = proc.returncode
        self.wall_s = time.monotonic() - started
        self.metrics = json.loads((out / "metrics.json").read_text())
        self.events = [json.loads(line) for line in (out / "gcs-events.jsonl").read_text().splitlines() if line]

    def texts(self, sysid: int, prefix: str) -> list[str]:
        return [e["text"] for e in self.events if e["sysid"] == sysid and e["text"].startswith(prefix)]

    def report(self) -> str:
        m = self.metrics
        conv = m["formation_converged_s"]
        episodes = ", ".join(f"{e['sysid']}: {e['start_s'] / 60:.1f}-{e['end_s'] / 60:.1f} min" for e in m["avoidance"])
        vos = ", ".join(f"{v['sysid']} at {v['t_s'] / 60:.1f} min" for v in m["virtual_obstacles"])
        return (f"{m['scenario']}: exit {self.status}, {m['sim_time_s']:.0f} s simulated in {self.wall_s:.0f} s wall "
                f"({m['realtime_factor']:.1f}x); converged {'never' if conv is None else f'{conv / 60:.2f} min'}; "
                f"final errors {m['formation_error_final_m']}; avoidance {episodes or 'none'}; virtual obstacles "
                f"{vos or 'none'}; min clearance {m['min_obstacle_clearance_m']} m; min separation "
                f"{m['min_vessel_separation_m']} m")


# ------------------------------------------------------------------------------------------------
# the leader, too: an obstacle on its route
# ------------------------------------------------------------------------------------------------
#: the leader's straight route runs through the obstacle (tests/test_follow.py's trio)
LEADER_BLOCKED = TRIO.format(obstacles="[[obstacles]]\nxy_m = [0.0, 1500.0]\ncollision_radius_m = 50.0",
                             goal_y=3000.0, planner="fms")


def test_the_leader_replans_round_an_obstacle_on_its_route_and_the_followers_get_it(tmp_path, fleet_ports):
    path = tmp_path / "leader-blocked.toml"
    path.write_text(LEADER_BLOCKED)
    run = Run(path, tmp_path / "out", port_base=fleet_ports.port_base)
    print(run.report())
    m = run.metrics
    assert run.status == 0, run.console[-3000:]
    assert m["completed"] and m["collisions"] == [] and m["min_obstacle_clearance_m"] > 0.0
    with open(run.out / "trajectory.csv", newline="") as f:
        leader = [r for r in csv.DictReader(f) if r["sysid"] == "1"]
    leader_clearance_m = min(math.hypot(float(r["x_m"]), float(r["y_m"]) - 1500.0) for r in leader) - 50.0
    assert leader_clearance_m > 100.0  # round it, well clear (the straight route ran through it)
    replans = run.texts(1, "REPLAN")
    assert len(replans) == 1, run.texts(1, "")
    for sysid in (2, 3):  # the first route and the re-planned one, both over the peer link
        assert len(run.texts(sysid, "Leader route accepted")) == 2, run.texts(sysid, "")
        assert run.texts(sysid, "FOLLOW: consensus on")
    assert m["min_vessel_separation_m"] > SAFETY_DISTANCE_M
    # each follower's slot error, in its telemetry at 1 Hz of simulation time
    log = mavutil.mavlink_connection(str(run.out / "vessel-3.tlog"), dialect="common")
    stamps, values = [], []
    while (msg := log.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
        if msg.get_srcSystem() == 3 and msg.name == "SLOT_ERR":
            stamps.append(msg.time_boot_ms / 1000.0)
            values.append(msg.value)
    log.close()
    span_s = stamps[-1] - stamps[0]
    assert span_s > 200.0 and 0.8 <= len(stamps) / span_s <= 1.2
    assert values[0] > 300.0 and min(values) < run.scenario.formation.tolerance_m  # it came to its slot


# ------------------------------------------------------------------------------------------------
# a route only from the leader
# ------------------------------------------------------------------------------------------------
def test_a_follower_refuses_a_route_from_anyone_but_the_leader(tmp_path, fleet_ports):
    from vessel_harness import VesselProc

    path = tmp_path / "leader-blocked.toml"
    path.write_text(LEADER_BLOCKED)
    follower = VesselProc(path, sysid=2, ports=fleet_ports, state_dir=tmp_path / "state" / "vessel-2")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((fleet_ports.host, 0))
        sock.settimeout(0.5)
        impostor = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)  # another follower, not the leader
        deadline = time.monotonic() + 30.0
        ack = None
        while ack is None and time.monotonic() < deadline:
            sock.sendto(mavlink.MAVLink_mission_count_message(2, 1, 2, 0).pack(impostor),
                        (fleet_ports.host, fleet_ports.vessel_peer(2)))
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            for msg in impostor.parse_buffer(data) or []:
                if msg.get_type() == "MISSION_ACK":
                    ack = msg
        assert ack is not None, follower.stderr_text[-2000:]
        assert ack.type == mavlink.MAV_MISSION_DENIED and ack.target_system == 3
        said = time.monotonic() + 10.0  # the STATUSTEXT's line on stderr follows the ACK
        while "Leader route refused from system 3" not in follower.stderr_text and time.monotonic() < said:
            time.sleep(0.1)
        assert "Leader route refused from system 3: only 1" in follower.stderr_text
    finally:
        sock.close()
        follower.stop()
