"""End to end with the real simulator: the leader alone flies a mission across the island chart
on the FMS route and reaches the goal without touching land.

The ground station (pymavlink over loopback UDP) uploads the mission, arms, starts it, and waits
for the waypoint report and HOLD; then the simulator's own ground truth (trajectory.csv,
sim-events.jsonl) is read: no collision, the track never on land, the goal reached.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.scenario import load_scenario
from vessel_harness import Gcs, VesselProc

AUTO, HOLD = 10, 4


def _leader_alone(missions_dir, tmp_path):
    """paper-fms-route.toml with its leader only."""
    text = (missions_dir / "paper-fms-route.toml").read_text()
    head, _, rest = text.partition("[[vessels]]")
    leader, _, _ = rest.partition("[[vessels]]")
    mission = text[text.index("[mission]"):]
    chart = (missions_dir / "charts" / "paper-islands.png").as_posix()
    head = head.replace('chart = "charts/paper-islands.png"', f'chart = "{chart}"')
    head = head.split("[formation]")[0]
    path = tmp_path / "leader-alone.toml"
    path.write_text(head + "[[vessels]]" + leader + mission)
    return path


@pytest.mark.e2e
def test_leader_flies_the_fms_route_across_the_islands(missions_dir, tmp_path, fleet_ports):
    scenario_path = _leader_alone(missions_dir, tmp_path)
    scenario = load_scenario(scenario_path)
    assert [v.sysid for v in scenario.vessels] == [1]
    goal = scenario.mission.waypoints_xy_m[-1]
    out = tmp_path / "sim"
    sim_log = open(tmp_path / "sim.stderr", "wb")
    sim = subprocess.Popen([sys.executable, "-m", "autopilot", "sim", str(scenario_path), "--port-base",
                            str(fleet_ports.port_base), "--speedup", "max", "--out", str(out),
                            "--duration-s", str(scenario.mission.time_limit_s)],
                           stdout=subprocess.DEVNULL, stderr=sim_log)
    vessel = VesselProc(scenario_path, sysid=1, ports=fleet_ports, state_dir=tmp_path / "state" / "vessel-1",
                        extra_args=("--tlog", str(tmp_path / "vessel-1.tlog")))
    gcs = Gcs(fleet_ports)
    try:
        gcs.wait_heartbeat(timeout_s=30.0)
        # as an operator would: arm once the vessel has a position from the simulator (PreArm)
        assert gcs.recv("GLOBAL_POSITION_INT", timeout_s=60.0, where=lambda m: m.lat != 0) is not None
        lat, lon = scenario.chart.latlon_of(goal)
        items = [gcs.item(0, scenario.leader.xy_m, frame=mavlink.MAV_FRAME_GLOBAL), gcs.item(1, goal)]
        assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED
        reached = hold = None
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and not (reached and hold):
            for msg in gcs.messages(1.0):
                if msg.get_type() == "MISSION_ITEM_REACHED":
                    reached = msg
                elif reached and msg.get_type() == "HEARTBEAT" and msg.custom_mode == HOLD:
                    hold = msg
            gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert reached is not None and reached.seq == 1, "the goal was not reported reached"
        assert hold is not None, "the vessel did not hold at the goal"
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(timeout=20)
        finally:
            if sim.poll() is None:
                sim.kill()
                sim.wait()
            sim_log.close()
            vessel.stop()
            gcs.close()
    with open(out / "trajectory.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["sysid"] == "1"]
    track = [(float(r["x_m"]), float(r["y_m"])) for r in rows]
    assert len(track) > 100
    assert not any(scenario.chart.is_land(p) for p in track)
    assert scenario.chart.clearance_m(track).min() > 100.0
    assert min(math.dist(p, goal) for p in track) <= scenario.mission.acceptance_radius_m + 5.0
    events = [json.loads(line) for line in (out / "sim-events.jsonl").read_text().splitlines() if line.strip()]
    assert not [e for e in events if e["kind"] == "collision"]
    assert (tmp_path / "vessel-1.tlog").stat().st_size > 0
