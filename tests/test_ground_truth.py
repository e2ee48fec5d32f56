"""Completion from the simulator's ground truth: the launcher reads the leader's latest true
position from trajectory.csv, and forged datagrams claiming completion do not end a run."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.ground_truth import latest_position, leader_at_goal
from autopilot.mavlink.modes import Mode
from test_fleet import LEADER_AND_FOLLOWER, fleetpilot, kill_leftovers, stop, wait_for_line


def test_the_latest_row_of_a_vessel_is_read_from_the_tail(tmp_path):
    path = tmp_path / "trajectory.csv"
    assert latest_position(path, sysid=1) is None
    rows = ["t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode"]
    rows += [f"{t:.3f},{s},{10.0 * t + s},{-t},90.00,5.000,,AUTO" for t in range(3000) for s in (1, 2)]
    path.write_text("\n".join(rows) + "\n2999.5,1,12")  # a row being written: skipped
    pos = latest_position(path, sysid=1)
    assert pos is not None and pos.t_s == 2999.0 and pos.xy_m == (29991.0, -2999.0)
    assert leader_at_goal(path, sysid=2, goal_xy_m=(29992.0, -2960.0), radius_m=40.0) == (True, pytest.approx(39.0))
    assert leader_at_goal(path, sysid=2, goal_xy_m=(0.0, 0.0), radius_m=40.0)[0] is False
    assert leader_at_goal(path, sysid=7, goal_xy_m=(0.0, 0.0), radius_m=40.0) == (False, None)
    # came within the radius 20 s before its latest row (then coasted on): arrived; 40 s: not
    assert leader_at_goal(path, sysid=1, goal_xy_m=(29791.0, -2979.0), radius_m=1.0) == (
        True, pytest.approx(math.hypot(200.0, 20.0)))
    assert leader_at_goal(path, sysid=1, goal_xy_m=(29591.0, -2959.0), radius_m=1.0)[0] is False


@pytest.mark.e2e
def test_forged_completion_does_not_end_the_run(write_scenario, tmp_path, fleet_ports):
    path = write_scenario(LEADER_AND_FOLLOWER)
    out = tmp_path / "out"
    proc = subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base,
                                       "--speedup", "10", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # anyone on the machine, as the leader
    as_leader = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hold = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, Mode.HOLD,
        mavlink.MAV_STATE_ACTIVE, 3)
    complete = mavlink.MAVLink_mission_current_message(1, 2, mavlink.MISSION_STATE_COMPLETE, 0)
    try:
        wait_for_line(proc, "started: leader 1 AUTO", timeout_s=120, seen=seen)
        for _ in range(10):  # "the leader holds, its mission complete": two datagrams, ten times
            for msg in (hold, complete):
                forger.sendto(msg.pack(as_leader), ("127.0.0.1", fleet_ports.gcs_output))
            time.sleep(0.05)
        rest, _ = proc.communicate(timeout=120)
        seen.append(rest)
    finally:
        forger.close()
        stop(proc)
        kill_leftovers(str(out))
    text = "".join(seen)
    assert proc.returncode == 0, text
    assert "the leader reports the mission complete, but the simulator has the leader" in text  # heard, doubted
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is True and metrics["sim_time_s"] > 60.0
    final = latest_position(out / "trajectory.csv", sysid=1)
    assert final is not None and math.dist(final.xy_m, (700.0, 0.0)) <= 40.0  # the real end, at the goal
