"""A fleet that survives its own processes: the launcher restarts a vessel process that dies and
the vessel resumes what it was doing (a follower its slot, the leader its route); the simulator
steers a dead vessel's hull with neutral controls; the supervisor gives up after three restarts."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from autopilot.ground.supervisor import MAX_RESTARTS, Supervisor
from sim.standin import FixedControls, StandinAutopilot
from test_fleet import LEADER_AND_FOLLOWER, fleetpilot, kill_leftovers, processes_mentioning, stop, wait_for_line

#: the pair of test_fleet with a waypoint on the way, so the leader has an item 2 to resume at
#: a longer leg than test_fleet's pair, so the restarted follower has time to close on its slot
#: before the goal even at a high load (at 700 m it ended 19-24 m out, against a 20 m tolerance)
PAIR_LONGER = LEADER_AND_FOLLOWER.replace("waypoints_xy_m = [[700.0, 0.0]]", "waypoints_xy_m = [[1500.0, 0.0]]")
PAIR_TWO_WAYPOINTS = LEADER_AND_FOLLOWER.replace("waypoints_xy_m = [[700.0, 0.0]]",
                                                 "waypoints_xy_m = [[350.0, 0.0], [700.0, 0.0]]")


def kill_vessel(out: Path, sysid: int) -> None:
    [pid] = [pid for pid, cmd in processes_mentioning(str(out)) if f"--sysid {sysid} " in cmd]
    os.kill(pid, signal.SIGKILL)


def fly_and_kill(write_scenario, tmp_path, fleet_ports, *, text: str, sysid: int, when: str, delay_s: float):
    """``fleetpilot run`` at 10x real time; SIGKILL vessel ``sysid`` ``delay_s`` after ``when`` is
    printed; (exit status, everything printed, metrics, the ground station's STATUSTEXTs)."""
    path = write_scenario(text)
    out = tmp_path / "out"
    proc = subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base,
                                       "--speedup", "10", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        wait_for_line(proc, when, timeout_s=120, seen=seen)
        time.sleep(delay_s)
        kill_vessel(out, sysid)
        rest, _ = proc.communicate(timeout=120)
        seen.append(rest)
        assert processes_mentioning(str(out)) == []
    finally:
        stop(proc)
        kill_leftovers(str(out))
    events = [json.loads(line) for line in (out / "gcs-events.jsonl").read_text().splitlines()]
    return proc.returncode, "".join(seen), json.loads((out / "metrics.json").read_text()), events


@pytest.mark.e2e
def test_a_follower_killed_mid_mission_is_restarted_and_back_in_its_slot(write_scenario, tmp_path, fleet_ports):
    status, text, metrics, events = fly_and_kill(write_scenario, tmp_path, fleet_ports, text=PAIR_LONGER,
                                                 sysid=2, when="Leader route accepted", delay_s=2.0)
    assert status == 0, text
    assert "vessel 2 exited with status -9" in text and "restarted (1 of 3)" in text
    assert "COMPLETED: mission complete" in text
    assert [r["sysid"] for r in metrics["restarts"]] == [2] and metrics["restarts"][0]["t_s"] > 10
    assert metrics["completed"] is True and metrics["collisions"] == []
    assert metrics["formation_error_final_m"]["2"] < 20.0  # the formation's tolerance: in its slot
    assert any(e["sysid"] == 2 and e["text"] == "Restarted: resuming FOLLOW" for e in events)


@pytest.mark.e2e
def test_a_leader_killed_after_its_first_waypoint_resumes_its_route(write_scenario, tmp_path, fleet_ports):
    status, text, metrics, events = fly_and_kill(write_scenario, tmp_path, fleet_ports, text=PAIR_TWO_WAYPOINTS,
                                                 sysid=1, when="Reached waypoint #1", delay_s=0.0)
    assert status == 0, text
    assert [r["sysid"] for r in metrics["restarts"]] == [1]
    assert any(e["sysid"] == 1 and e["text"] == "Restarted: resuming AUTO at item 2" for e in events)
    leader_texts = [e["text"] for e in events if e["sysid"] == 1]
    restarted = leader_texts.index("Restarted: resuming AUTO at item 2")
    assert "Reached waypoint #2" in leader_texts[restarted:] and "Reached waypoint #1" not in leader_texts[restarted:]
    assert metrics["completed"] is True and metrics["collisions"] == []


def test_a_dead_vessels_hull_goes_on_under_neutral_controls(fleet_ports, tmp_path, write_scenario):
    """In-process lockstep: vessel 3 answers with full controls, then its process is gone; once
    the simulator gives up on it its hull has rudder 0 and throttle 0, not its last controls."""
    from autopilot.scenario import load_scenario
    from sim.lockstep import LockstepParams, LockstepSimulator
    from sim.world import World
    from test_lockstep import THREE_VESSELS

    world = World(load_scenario(write_scenario(THREE_VESSELS)))
    params = LockstepParams(port_base=fleet_ports.port_base, duration_s=3.0, reply_timeout_s=0.1, start_timeout_s=5.0)
    sim = LockstepSimulator(world, params=params, out_dir=tmp_path / "out", log=(tmp_path / "log").open("w"))
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)
    hard_over = FixedControls(rudder=0.5, throttle=0.9)

    async def run():
        task = asyncio.create_task(sim.run(asyncio.Event()))
        standins = [await StandinAutopilot(sysid=s, sim_addr=sim_addr, law=hard_over).open() for s in (1, 2, 3)]
        try:
            async with asyncio.timeout(60):
                while world.time_s < 1.0:
                    await asyncio.sleep(0.01)
                i = world.index[3]
                alive = (world.rudder_cmd[i], world.throttle_cmd[i])
                await standins[2].close()  # vessel 3's autopilot is gone
                await task
                return alive
        finally:
            for s in standins:
                await s.close()

    alive = asyncio.run(run())
    sim._log_file.close()
    assert alive == pytest.approx((0.5, 0.9))
    assert sim.links[3].dead and not sim.links[1].dead
    assert (world.rudder_cmd[world.index[3]], world.throttle_cmd[world.index[3]]) == (0.0, 0.0)
    assert (world.rudder_cmd[world.index[1]], world.throttle_cmd[world.index[1]]) == pytest.approx((0.5, 0.9))


# ------------------------------------------------------------------------------------------------
# the supervisor's policy, with stand-in processes
# ------------------------------------------------------------------------------------------------
@dataclass
class _Popen:
    status: int | None = None

    def poll(self) -> int | None:
        return self.status


@dataclass
class _Child:
    name: str
    popen: _Popen = field(default_factory=_Popen)
    critical: bool = True


@dataclass
class _Processes:
    children: list[_Child]
    respawned: list[str] = field(default_factory=list)

    def respawn(self, child: _Child) -> None:
        self.respawned.append(child.name)
        child.popen = _Popen()

    def log_tail(self, name: str) -> str:
        return "last words"


def test_a_vessel_is_restarted_three_times_then_its_death_ends_the_fleet(capsys):
    processes = _Processes(children=[_Child("sim"), _Child("vessel-1"), _Child("vessel-2"),
                                     _Child("bridge", critical=False)])
    notes: list[str] = []
    supervisor = Supervisor(processes=processes, on_note=notes.append)
    assert supervisor.check(time_s=1.0) is None and processes.respawned == []
    processes.children[3].popen.status = 1  # the bridge: never restarted, never fatal
    for k in range(MAX_RESTARTS):
        processes.children[2].popen.status = -9
        assert supervisor.check(time_s=10.0 * (k + 1)) is None
    assert processes.respawned == ["vessel-2"] * MAX_RESTARTS
    assert [(r.sysid, r.t_s) for r in supervisor.restarts] == [(2, 10.0), (2, 20.0), (2, 30.0)]
    assert notes[0] == "vessel 2 exited with status -9 at t=10.0 s: restarted (1 of 3)"
    assert "fleetpilot: vessel 2 exited with status -9 at t=10.0 s" in capsys.readouterr().err
    assert supervisor.restarting(2) and not supervisor.restarting(1)
    processes.children[2].popen.status = -9
    death = supervisor.check(time_s=40.0)
    assert death is not None and death.name == "vessel-2" and "after 3 restarts" in death.reason
    processes.children[2].popen.status = None
    processes.children[0].popen.status = 1  # the simulator: never restarted
    death = supervisor.check(time_s=41.0)
    assert death is not None and death.reason == "sim exited with status 1: last words"
