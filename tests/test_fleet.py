"""The launcher with the real processes: bad input starts nothing; an interrupted run leaves no
process and no bound port; a small mission flown by ``fleetpilot run`` leaves the contract's
outputs; two fleets side by side; ``fleetpilot up`` flown by ``fleetpilot gcs``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot.ground.missionfile import scenario_mission, write_mission_file
from autopilot.ports import FleetPorts
from autopilot.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent

LEADER_AND_FOLLOWER = """
    name = "pair"
    [world]
    origin = { lat_deg = 30.0, lon_deg = 122.0 }
    [[obstacles]]
    xy_m = [2000.0, 200.0]
    collision_radius_m = 50.0
    [formation]
    spacing_m = 150.0
    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]
    speed_kn = 10.0
    course_deg = 90.0
    [[vessels]]
    sysid = 2
    xy_m = [-150.0, -100.0]
    speed_kn = 10.0
    course_deg = 90.0
    [mission]
    waypoints_xy_m = [[700.0, 0.0]]
    planner = "direct"
    cruise_speed_kn = 12.0
    acceptance_radius_m = 40.0
    time_limit_s = 400.0
"""

LEADER_ONLY = """
    name = "solo"
    [world]
    origin = { lat_deg = 30.0, lon_deg = 122.0 }
    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]
    speed_kn = 12.0
    course_deg = 0.0
    [mission]
    waypoints_xy_m = [[0.0, 400.0], [300.0, 700.0]]
    planner = "direct"
    cruise_speed_kn = 12.0
    acceptance_radius_m = 40.0
    time_limit_s = 400.0
"""

CONTRACT_METRICS = {
    "scenario", "completed", "sim_time_s", "wall_time_s", "realtime_factor", "collisions",
    "min_obstacle_clearance_m", "min_vessel_separation_m", "formation_converged_s", "formation_error_final_m",
    "avoidance", "virtual_obstacles", "leader_path", "restarts",
    "avoidance_fleet_mate", "formation_rms_error_m", "radio",  # issue 12
    "min_land_clearance_m", "formation_in_tolerance_fraction", "formation_in_tolerance_by_sysid",
    "formation_changes",  # issue 13
}


def fleetpilot(*args: str) -> list[str]:
    return [sys.executable, "-m", "autopilot", *map(str, args)]


def processes_mentioning(marker: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose command line contains ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((line for line in (entry / "status").read_text().splitlines()
                          if line.startswith("State:")), "")
        except OSError:
            continue
        if marker in cmdline and "zombie" not in state:
            found.append((int(entry.name), cmdline))
    return found


def bound_ports(ports: FleetPorts, sysids) -> list[int]:
    """The fleet's ports that cannot be bound now (something still holds them)."""
    wanted = [ports.gcs_output, ports.sim_hil] + [ports.vessel_gcs(s) for s in sysids]
    wanted += [ports.vessel_peer(s) for s in sysids]
    busy = []
    for port in wanted:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            busy.append(port)
        finally:
            s.close()
    return busy


def wait_for_line(proc: subprocess.Popen, needle: str, *, timeout_s: float, seen: list[str]) -> None:
    """Read ``proc``'s stdout lines until one contains ``needle``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if needle in line:
            return
    raise AssertionError(f"{needle!r} not printed within {timeout_s} s; got: {''.join(seen)[-2000:]}")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=30)


def kill_leftovers(marker: str) -> None:
    for pid, _ in processes_mentioning(marker):
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


# ------------------------------------------------------------------------------------------------
# Bad input: one line, exit 2, nothing started
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["run", "up"])
@pytest.mark.parametrize("problem, text, extra", ids=["unknown-key", "out-of-range", "speedup", "port-base", "mqtt"], argvalues=[
    ("unknown key", LEADER_ONLY.replace('name = "solo"', 'name = "solo"\nspeed = 3'), []),
    ("vessels[0].course_deg: must be <= 360", LEADER_ONLY.replace("course_deg = 0.0", "course_deg = 999.0"), []),
    ("--speedup", LEADER_ONLY, ["--speedup", "fast"]),
    ("--port-base", LEADER_ONLY, ["--port-base", "99999"]),
    ("--mqtt", LEADER_ONLY, ["--mqtt", "http://127.0.0.1:1883"]),
])
def test_bad_input_is_one_line_exit_2_and_starts_nothing(write_scenario, tmp_path, command, problem, text, extra):
    path = write_scenario(text)
    argv = fleetpilot(command, path, *extra) + (["--out", tmp_path / "out"] if command == "run" else [])
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    if problem.startswith("--"):
        assert problem in proc.stderr
    else:
        assert str(path) in proc.stderr and problem in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
    assert processes_mentioning(str(path)) == []


def test_a_missing_scenario_is_exit_2(tmp_path):
    proc = subprocess.run(fleetpilot("run", tmp_path / "nope.toml"), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nope.toml: file not found" in proc.stderr


def test_a_busy_ground_station_port_is_exit_2_before_starting(write_scenario, tmp_path, fleet_ports):
    path = write_scenario(LEADER_ONLY)
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", fleet_ports.gcs_output))
    try:
        proc = subprocess.run(fleetpilot("run", path, "--out", tmp_path / "out", "--port-base",
                                         fleet_ports.port_base), capture_output=True, text=True, timeout=60)
    finally:
        holder.close()
    assert proc.returncode == 2 and "another fleet" in proc.stderr
    assert f"port {fleet_ports.gcs_output} (the ground-station output)" in proc.stderr
    assert processes_mentioning(str(path)) == []


# ------------------------------------------------------------------------------------------------
# Process hygiene with the real simulator and vessels
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_an_interrupted_run_leaves_no_process_and_no_bound_port(write_scenario, tmp_path, fleet_ports, sig):
    path = write_scenario(LEADER_AND_FOLLOWER)
    out = tmp_path / "out"
    # real time: the mission is still running when the signal comes
    proc = subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base,
                                       "--speedup", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        wait_for_line(proc, "started: leader 1 AUTO", timeout_s=120, seen=seen)
        children = [cmd for _, cmd in processes_mentioning(str(out)) if " -m autopilot run " not in cmd]
        assert len(children) == 3, children  # the simulator and two vessels
        proc.send_signal(sig)
        rest, _ = proc.communicate(timeout=60)
        seen.append(rest)
        assert proc.returncode == 1, "".join(seen)
        assert "FAILED: interrupted" in rest
        assert processes_mentioning(str(out)) == []
        assert bound_ports(fleet_ports, [1, 2]) == []
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["completed"] is False and set(metrics) == CONTRACT_METRICS
    finally:
        stop(proc)
        kill_leftovers(str(out))


def test_a_dying_simulator_fails_the_run_and_the_rest_is_stopped(write_scenario, tmp_path, fleet_ports):
    """(A dying vessel is restarted: tests/test_supervision.py.)"""
    path = write_scenario(LEADER_AND_FOLLOWER)
    out = tmp_path / "out"
    proc = subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base,
                                       "--speedup", "1", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        wait_for_line(proc, "started: leader 1 AUTO", timeout_s=120, seen=seen)
        victim = next(pid for pid, cmd in processes_mentioning(str(out)) if " -m autopilot sim " in cmd)
        os.kill(victim, signal.SIGKILL)
        rest, _ = proc.communicate(timeout=60)
        assert proc.returncode == 1
        assert "FAILED: sim exited with status -9" in rest
        assert processes_mentioning(str(out)) == [] and bound_ports(fleet_ports, [1, 2]) == []
    finally:
        stop(proc)
        kill_leftovers(str(out))


# ------------------------------------------------------------------------------------------------
# Missions flown end to end
# ------------------------------------------------------------------------------------------------
@pytest.mark.e2e
def test_run_flies_the_mission_and_leaves_the_outputs(write_scenario, tmp_path, fleet_ports):
    path = write_scenario(LEADER_AND_FOLLOWER)
    out = tmp_path / "out"
    try:
        proc = subprocess.run(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base),
                              capture_output=True, text=True, timeout=240)
    finally:
        kill_leftovers(str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "COMPLETED: mission complete" in proc.stdout and "leader 1" in proc.stdout
    assert processes_mentioning(str(out)) == []

    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == CONTRACT_METRICS
    assert metrics["completed"] is True and metrics["collisions"] == []
    assert 0 < metrics["sim_time_s"] < 400 and metrics["realtime_factor"] > 1
    assert metrics["min_obstacle_clearance_m"] > 0 and metrics["min_vessel_separation_m"] > 0
    assert set(metrics["formation_error_final_m"]) == {"2"}
    assert metrics["leader_path"]["planner"] == "direct"
    assert metrics["leader_path"]["length_m"] == pytest.approx(700.0)

    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t_s,sysid,x_m,y_m,course_deg,speed_mps,slot_error_m,mode,formation_scale,formation_column"
    for sysid in (1, 2):
        types = {t for t, src in tlog_types(out / f"vessel-{sysid}.tlog") if src == sysid}
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK"} <= types
    assert ("MISSION_ITEM_REACHED", 1) in tlog_types(out / "vessel-1.tlog")
    for picture in ("trajectory.png", "formation-error.png"):
        assert (out / picture).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def tlog_types(tlog: Path) -> set[tuple[str, int]]:
    """(type, source sysid) of every message in a tlog, read back with pymavlink."""
    log = mavutil.mavlink_connection(str(tlog))
    try:
        types = set()
        while (m := log.recv_match()) is not None:
            types.add((m.get_type(), m.get_srcSystem()))
        return types
    finally:
        log.close()


@pytest.mark.e2e
def test_two_fleets_run_side_by_side(write_scenario, tmp_path, fleet_ports):
    path = write_scenario(LEADER_ONLY)
    bases = [fleet_ports.port_base, fleet_ports.port_base + 1000]
    assert bound_ports(FleetPorts(port_base=bases[1]), [1]) == []
    outs = [tmp_path / f"out{i}" for i in range(2)]
    procs = [subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", base, "--no-plots"),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for out, base in zip(outs, bases)]
    try:
        results = [p.communicate(timeout=240) for p in procs]
    finally:
        for p, out in zip(procs, outs):
            stop(p)
            kill_leftovers(str(out))
    for p, (stdout, _) in zip(procs, results):
        assert p.returncode == 0, stdout
    for out in outs:
        assert json.loads((out / "metrics.json").read_text())["completed"] is True
        assert not (out / "trajectory.png").exists()


@pytest.mark.e2e
def test_up_then_gcs_upload_arm_start_watch(write_scenario, tmp_path, fleet_ports):
    """What a user does in two terminals: ``fleetpilot up``, then the ground station."""
    path = write_scenario(LEADER_ONLY)
    mission = tmp_path / "solo.waypoints"
    write_mission_file(mission, scenario_mission(load_scenario(path)))
    connect = ["--connect", f"udpin:127.0.0.1:{fleet_ports.gcs_output}", "--wait-s", "20"]
    up = subprocess.Popen(fleetpilot("up", path, "--speedup", "20", "--port-base", fleet_ports.port_base),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    seen: list[str] = []
    try:
        wait_for_line(up, "Ctrl-C stops the fleet", timeout_s=120, seen=seen)
        text = "".join(seen)
        assert f"vessel 1 (leader): udpout:127.0.0.1:{fleet_ports.vessel_gcs(1)}" in text
        assert f"udpin:0.0.0.0:{fleet_ports.gcs_output}" in text
        for action in (["upload", mission], ["arm"], ["start"]):
            step = subprocess.run(fleetpilot("gcs", *action, *connect), capture_output=True, text=True, timeout=90)
            assert step.returncode == 0, (action, step.stdout, step.stderr)
        watch = subprocess.run(fleetpilot("gcs", "watch", "--scenario", path, "--timeout-s", "120", *connect),
                               capture_output=True, text=True, timeout=180)
        assert watch.returncode == 0, watch.stdout + watch.stderr
        assert "mission complete" in watch.stdout and "Reached waypoint" in watch.stdout
        assert "leader 1 HOLD" in watch.stdout and "[####" in watch.stdout
        up.send_signal(signal.SIGINT)
        rest, _ = up.communicate(timeout=60)
        assert up.returncode == 0, rest
        assert processes_mentioning(str(path)) == [] and bound_ports(fleet_ports, [1]) == []
    finally:
        stop(up)
        kill_leftovers(str(path))
