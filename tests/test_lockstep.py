"""The simulator over real loopback UDP, as a real process, with scripted stand-in autopilots:
it holds for the fleet, steps in lockstep, survives an autopilot dying, lets it rejoin, drops
bad input, and gives the same trajectory twice."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import math
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.cli import main as fleetpilot
from autopilot.geo import GeoOrigin
from autopilot.mavlink.hil import encode_actuators, time_usec_of
from autopilot.mavlink.link import MavEndpoint
from sim.standin import CourseHold, FixedControls, StandinAutopilot

STEP_US = time_usec_of(0.1)
GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)

THREE_VESSELS = """
    name = "lockstep-test"
    [world]
    origin = { lat_deg = 30.0, lon_deg = 122.0 }
    current_mps = [0.3, 0.0]
    [[obstacles]]
    xy_m = [0.0, 250.0]
    collision_radius_m = 30.0
    [mission]
    waypoints_xy_m = [[0.0, 3000.0]]
    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]
    speed_kn = 15.0
    [[vessels]]
    sysid = 2
    xy_m = [100.0, -170.0]
    speed_kn = 15.0
    [[vessels]]
    sysid = 3
    xy_m = [-100.0, -170.0]
    speed_kn = 15.0
"""


@contextlib.contextmanager
def simulator(scenario: Path, out: Path, *options: str):
    """``fleetpilot sim`` as a real process; always stopped in teardown."""
    stderr = (out.parent / f"{out.name}.stderr").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "autopilot", "sim", str(scenario), "--out", str(out), *options],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr, cwd=out.parent)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        stderr.close()


def stop(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=20)


async def until(condition, *, timeout_s: float, what: str) -> None:
    try:
        async with asyncio.timeout(timeout_s):
            while not condition():
                await asyncio.sleep(0.02)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}") from None


def consecutive(stamps: list[int]) -> bool:
    """Each step's frame once, in order (t = 0 may repeat: the hold re-sends it)."""
    while len(stamps) > 1 and stamps[0] == stamps[1] == 0:
        stamps = stamps[1:]
    return all(b - a == STEP_US for a, b in zip(stamps, stamps[1:]))


def read_events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "sim-events.jsonl").read_text().splitlines()]


@pytest.mark.e2e
def test_lockstep_with_a_late_joiner_that_dies_and_rejoins(fleet_ports, tmp_path, write_scenario):
    scenario = write_scenario(THREE_VESSELS)
    out = tmp_path / "run"
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)

    async def mission() -> None:
        law = FixedControls(rudder=0.2, throttle=0.6)
        # vessels 1 and 2 come up; 2 answers every frame 20 ms late, so the simulator must wait
        one = await StandinAutopilot(sysid=1, sim_addr=sim_addr, law=law, custom_mode=10).open()
        two = await StandinAutopilot(sysid=2, sim_addr=sim_addr, law=law, custom_mode=6, reply_delay_s=0.02).open()
        standins = [one, two]
        try:
            await until(lambda: len(one.frames_usec) > 40 and len(two.frames_usec) > 40, timeout_s=60,
                        what="steps without vessel 3 after the start timeout")
            # lockstep: both answered every step, and neither is ever more than one step ahead
            assert consecutive(one.frames_usec) and consecutive(two.frames_usec)
            assert abs(one.frames_usec[-1] - two.frames_usec[-1]) <= STEP_US

            # vessel 3 joins late, then its process dies
            three = await StandinAutopilot(sysid=3, sim_addr=sim_addr, law=law).open()
            standins.append(three)
            await until(lambda: len(three.frames_usec) > 20, timeout_s=30, what="vessel 3 to join")
            assert consecutive(three.frames_usec[1:])
            await three.close()
            standins.remove(three)
            n_one = len(one.frames_usec)
            # the others go on stepping once the simulator gives up on 3 (3 x 0.4 s of waiting)
            await until(lambda: len(one.frames_usec) > n_one + 60, timeout_s=60, what="stepping without vessel 3")
            assert consecutive(one.frames_usec) and consecutive(two.frames_usec)

            # a restarted vessel 3 speaks from a new port and rejoins
            again = await StandinAutopilot(sysid=3, sim_addr=sim_addr, law=law).open()
            standins.append(again)
            await until(lambda: len(again.frames_usec) > 20, timeout_s=30, what="vessel 3 to rejoin")

            # bad input: not MAVLink, an unknown sysid, controls stamped with a time never sent
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            raw.sendto(b"\xfd\x09 certainly not MAVLink", sim_addr)
            raw.close()
            stranger = await MavEndpoint.open(sysid=77, remote_addr=sim_addr)
            stranger.send(stranger.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                        0, 4, 0))
            one.endpoint.send(encode_actuators(time_usec=10**12, rudder=1.0, throttle=1.0, armed=True))
            # a stranger claiming to be vessel 2 from another port: its link does not move (issue 11)
            hijacker = await MavEndpoint.open(sysid=2, remote_addr=sim_addr)
            for _ in range(5):
                hijacker.send(hijacker.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT,
                                                            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 0))
                hijacker.send(encode_actuators(time_usec=0, rudder=1.0, throttle=1.0, armed=True))
            n_two = len(two.frames_usec)
            await until(lambda: len(two.frames_usec) > n_two + 20, timeout_s=30, what="vessel 2 keeps its link")
            hijacker.close()
            await hijacker.wait_closed()
            n_one = len(one.frames_usec)
            await until(lambda: len(one.frames_usec) > n_one + 20, timeout_s=30, what="stepping after bad input")
            stranger.close()
            await stranger.wait_closed()
        finally:
            for s in standins:
                await s.close()

    with simulator(scenario, out, "--port-base", str(fleet_ports.port_base), "--start-timeout-s", "3",
                   "--reply-timeout-s", "0.4", "--record-interval-s", "0.5") as proc:
        asyncio.run(mission())
        assert stop(proc) == 0

    stderr = (tmp_path / "run.stderr").read_text()
    assert "starting without vessel(s) 3" in stderr
    assert "vessel 3 dead" in stderr and "vessel 3 rejoined" in stderr
    events = read_events(out)
    kinds = [(e["kind"], e.get("sysid")) for e in events]
    assert kinds[0] == ("start", None) and kinds[-1] == ("stop", None)
    assert ("missing", None) in kinds
    order = [k for k in kinds if k in {("join", 3), ("dead", 3), ("rejoin", 3)}]
    assert order == [("join", 3), ("dead", 3), ("rejoin", 3)]
    assert ("dead", 1) not in kinds and ("dead", 2) not in kinds

    summary = json.loads((out / "sim-summary.json").read_text())
    counters = summary["counters"]
    assert counters["foreign_address_messages"]["2"] >= 10  # the hijacker's heartbeats and controls, dropped
    assert counters["invalid_datagrams"] >= 1
    assert counters["unknown_sysid_messages"] >= 1
    assert counters["future_controls"]["1"] == 1 and counters["wrong_time_controls"] >= 1
    assert counters["late_replies"]["3"] >= 3
    assert summary["stopped_by"] == "signal" and summary["steps"] > 100
    assert summary["sim_time_s"] == pytest.approx(summary["steps"] * 0.1)
    timing = summary["timing"]  # where the stepping's wall time went, and the link's counters
    assert timing["steps"] == summary["steps"] and timing["wall_s"]["wait_replies"] > 0
    assert 0 < timing["cpu_s"]["check"] <= timing["wall_s"]["check"] * 1.01 + 0.01
    assert set(timing["reply_latency_mean_ms"]) <= {"1", "2", "3"} and timing["last_to_answer"]
    link = summary["link"]
    assert link["datagrams_out"] >= summary["steps"] and link["bytes_in"] > 0
    assert link["by_type_in"]["HIL_ACTUATOR_CONTROLS"] >= summary["steps"]

    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_s", "sysid", "x_m", "y_m", "course_deg", "speed_mps", "slot_error_m", "mode",
                             "formation_scale", "formation_column"]
    assert {(r["formation_scale"], r["formation_column"]) for r in rows} == {("1.0000", "0.0000")}  # the V throughout
    assert {r["sysid"] for r in rows} == {"1", "2", "3"}
    modes = {(r["sysid"], r["mode"]) for r in rows}
    assert ("1", "AUTO") in modes and ("2", "FOLLOW") in modes
    times = sorted({float(r["t_s"]) for r in rows})
    assert times[:3] == [0.0, 0.5, 1.0]


async def drive_until_it_stops(proc: subprocess.Popen, standins: list[StandinAutopilot]) -> None:
    """Run stand-ins until the simulator process ends (--duration-s), then close them."""
    try:
        for s in standins:
            await s.open()
        await until(lambda: proc.poll() is not None, timeout_s=120, what="the simulator to finish")
    finally:
        for s in standins:
            if s.endpoint is not None:
                await s.close()


def _deterministic_run(scenario: Path, out: Path, ports) -> str:
    sim_addr = (ports.host, ports.sim_hil)
    with simulator(scenario, out, "--port-base", str(ports.port_base), "--duration-s", "30",
                   "--reply-timeout-s", "10", "--range-noise-m", "2.0", "--record-interval-s", "0.5") as proc:
        asyncio.run(drive_until_it_stops(proc, [
            StandinAutopilot(sysid=s, sim_addr=sim_addr, geo=GEO, law=CourseHold(course_rad=math.radians(c), throttle=0.7))
            for s, c in ((1, 0.0), (2, 10.0), (3, -10.0))]))
        assert proc.wait(timeout=10) == 0
    return (out / "trajectory.csv").read_text()


@pytest.mark.e2e
def test_the_same_scenario_and_seed_give_identical_trajectories(fleet_ports, tmp_path, write_scenario):
    scenario = write_scenario(THREE_VESSELS)
    first = _deterministic_run(scenario, tmp_path / "first", fleet_ports)
    second = _deterministic_run(scenario, tmp_path / "second", fleet_ports)
    assert first == second
    rows = first.splitlines()
    assert len(rows) == 1 + 3 * 61  # t = 0, 0.5, ... 30 s
    summary = json.loads((tmp_path / "first" / "sim-summary.json").read_text())
    assert summary["stopped_by"] == "duration" and summary["steps"] == 300
    assert sum(summary["counters"]["late_replies"].values()) == 0
    # the leader's stand-in turned away from the obstacle it saw ahead (rudder +1 within 60 m)
    assert summary["min_obstacle_clearance_m"] > 0 and summary["collisions"] == []


@pytest.mark.e2e
def test_speedup_paces_the_steps(fleet_ports, tmp_path, write_scenario):
    scenario = write_scenario(THREE_VESSELS)
    out = tmp_path / "paced"
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)
    with simulator(scenario, out, "--port-base", str(fleet_ports.port_base), "--duration-s", "30",
                   "--speedup", "40") as proc:
        asyncio.run(drive_until_it_stops(proc, [
            StandinAutopilot(sysid=s, sim_addr=sim_addr, law=FixedControls()) for s in (1, 2, 3)]))
        assert proc.wait(timeout=10) == 0
    summary = json.loads((out / "sim-summary.json").read_text())
    assert summary["wall_time_s"] >= 30.0 / 40.0 * 0.95  # never faster than asked
    assert summary["realtime_factor"] <= 40.0 * 1.05


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, write_scenario):
    assert fleetpilot(["sim", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.toml" in err and "not found" in err
    scenario = write_scenario(THREE_VESSELS)
    for bad in (["--speedup", "0"], ["--speedup", "fast"], ["--reply-timeout-s", "0"], ["--duration-s", "-1"]):
        with pytest.raises(SystemExit) as exc:
            fleetpilot(["sim", str(scenario), *bad])
        assert exc.value.code == 2
        assert capsys.readouterr().err.count("\n") == 1


def test_a_taken_port_is_one_line_and_exit_1(fleet_ports, tmp_path, capsys, write_scenario):
    scenario = write_scenario(THREE_VESSELS)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((fleet_ports.host, fleet_ports.sim_hil))
        status = fleetpilot(["sim", str(scenario), "--port-base", str(fleet_ports.port_base),
                             "--out", str(tmp_path / "out"), "--duration-s", "1"])
    assert status == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(fleet_ports.sim_hil) in err


def test_send_together_puts_messages_in_one_datagram_in_order():
    async def exchange():
        got = []
        rx = await MavEndpoint.open(sysid=9, on_message=lambda m, a: got.append(m.get_type()))
        tx = await MavEndpoint.open(sysid=250)
        tx.send_together([tx.mav.heartbeat_encode(0, 0, 0, 0, 0), tx.mav.system_time_encode(1, 2)], rx.local_addr)
        await until(lambda: len(got) == 2, timeout_s=5, what="two messages")
        datagrams = rx.stats.datagrams_in
        tx.close(), rx.close()
        await tx.wait_closed(), await rx.wait_closed()
        return got, datagrams, tx.stats, rx.stats

    got, datagrams, tx_stats, rx_stats = asyncio.run(exchange())
    assert got == ["HEARTBEAT", "SYSTEM_TIME"] and datagrams == 1
    assert (tx_stats.datagrams_out, tx_stats.messages_out) == (1, 2)
    assert tx_stats.bytes_out == rx_stats.bytes_in > 0


def test_an_autopilot_always_a_step_late_is_given_up_and_not_waited_for_again(fleet_ports, tmp_path, write_scenario):
    """In-process (the policy, quickly): replies that always come after the step's timeout are
    stale; after three misses the vessel is dead, and its stale answers do not make it live."""
    from autopilot.scenario import load_scenario
    from sim.lockstep import LockstepParams, LockstepSimulator
    from sim.world import World

    world = World(load_scenario(write_scenario(THREE_VESSELS)))
    params = LockstepParams(port_base=fleet_ports.port_base, duration_s=5.0, reply_timeout_s=0.1, start_timeout_s=5.0)
    sim = LockstepSimulator(world, params=params, out_dir=tmp_path / "out", log=(tmp_path / "log").open("w"))
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)

    async def run():
        stop = asyncio.Event()
        task = asyncio.create_task(sim.run(stop))
        law = FixedControls()
        standins = [await StandinAutopilot(sysid=1, sim_addr=sim_addr, law=law).open(),
                    await StandinAutopilot(sysid=2, sim_addr=sim_addr, law=law).open(),
                    await StandinAutopilot(sysid=3, sim_addr=sim_addr, law=law, reply_delay_s=0.3).open()]
        try:
            async with asyncio.timeout(60):
                return await task, standins
        finally:
            for s in standins:
                await s.close()

    summary, standins = asyncio.run(run())
    sim._log_file.close()
    assert summary["steps"] == 50 and summary["stopped_by"] == "duration"
    assert summary["counters"]["late_replies"] == {"1": 0, "2": 0, "3": 3}
    assert summary["counters"]["stale_controls"]["3"] >= 1
    assert sim.links[3].dead and not sim.links[1].dead
    assert consecutive(standins[0].frames_usec) and len(set(standins[2].frames_usec)) == 50  # still fed every step
    assert [e["kind"] for e in read_events(tmp_path / "out") if e.get("sysid") == 3] == ["late", "late", "late", "dead"]


# ------------------------------------------------------------------------------------------------
# the hold until released, hold notices, the radio on the simulator link (in-process simulator,
# hand-written vessels on real loopback sockets)
# ------------------------------------------------------------------------------------------------
class ScriptedVessel:
    """A vessel's simulator link: answers every state at once with rudder 0 (``extra``: messages
    for the radio sent in the same datagram before the answer, by state time) except the state
    at ``hold_at_s``, which it holds for ``hold_for_s`` with hold notices claiming rudder 1. Keeps
    every message heard as (datagram number, type, time_usec, source sysid)."""

    def __init__(self, sysid: int, *, sim_addr, extra=None, hold_at_s: float | None = None,
                 hold_for_s: float = 0.0) -> None:
        self.sysid, self.sim_addr, self.extra = sysid, sim_addr, extra or {}
        self.hold_usec = None if hold_at_s is None else time_usec_of(hold_at_s)
        self.hold_for_s = hold_for_s
        self.heard: list[tuple[int, str, int | None, int]] = []
        self.tasks: list[asyncio.Task] = []

    async def open(self) -> "ScriptedVessel":
        self.ep = await MavEndpoint.open(sysid=self.sysid, remote_addr=self.sim_addr, on_message=self._on)
        self.ep.send(self.ep.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, 3, 0, 0, 0))
        return self

    def _on(self, msg, addr) -> None:
        self.heard.append((self.ep.stats.datagrams_in, msg.get_type(), getattr(msg, "time_usec", None),
                           msg.get_srcSystem()))
        if msg.get_type() != "HIL_STATE_QUATERNION":
            return
        answer = encode_actuators(time_usec=msg.time_usec, rudder=0.0, throttle=0.5, armed=True)
        if msg.time_usec == self.hold_usec:
            self.hold_usec = None
            self.tasks.append(asyncio.ensure_future(self._hold(msg.time_usec, answer)))
            return
        self.ep.send_together([*self.extra.get(msg.time_usec, []), answer])

    async def _hold(self, time_usec: int, answer) -> None:
        from autopilot.mavlink.hil import HIL_ACTUATOR_CONTROLS_FLAG_HOLD, HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP

        notice = mavlink.MAVLink_hil_actuator_controls_message(
            time_usec, [0.0, 0.0, 1.0, 0.5] + [0.0] * 12, 0,
            HIL_ACTUATOR_CONTROLS_FLAG_LOCKSTEP | HIL_ACTUATOR_CONTROLS_FLAG_HOLD)
        for _ in range(round(self.hold_for_s / 0.25)):
            self.ep.send(notice)
            await asyncio.sleep(0.25)
        self.ep.send(answer)

    async def close(self) -> None:
        for t in self.tasks:
            t.cancel()
        self.ep.close()
        await self.ep.wait_closed()


def test_held_start_release_hold_notices_and_radio_deliveries(fleet_ports, tmp_path, write_scenario):
    from autopilot.scenario import load_scenario
    from sim.lockstep import LockstepParams, LockstepSimulator
    from sim.world import World

    world = World(load_scenario(write_scenario(THREE_VESSELS)))
    params = LockstepParams(port_base=fleet_ports.port_base, duration_s=1.0, reply_timeout_s=0.3,
                            start_timeout_s=5.0, hold_until_released=True, hold_resend_s=0.1)
    sim = LockstepSimulator(world, params=params, out_dir=tmp_path / "out", log=(tmp_path / "log").open("w"))
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)
    said = mavlink.MAVLink_named_value_int_message(300, b"ROUTE", 7)

    async def run():
        stop = asyncio.Event()
        task = asyncio.create_task(sim.run(stop))
        vessels = [await ScriptedVessel(1, sim_addr=sim_addr, extra={time_usec_of(0.3): [said]},
                                        hold_at_s=0.5, hold_for_s=1.5).open(),
                   await ScriptedVessel(2, sim_addr=sim_addr).open(),
                   await ScriptedVessel(3, sim_addr=sim_addr).open()]
        acks = []
        gcs = await MavEndpoint.open(sysid=255, compid=190, on_message=lambda m, a: acks.append(m))
        try:
            await asyncio.sleep(1.0)  # held: only t = 0 frames, however long
            held = {v.sysid: {u for _, t, u, _ in v.heard if t == "HIL_STATE_QUATERNION"} for v in vessels}
            gcs.send(mavlink.MAVLink_command_long_message(250, 1, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0,
                                                          1, 0, 0, 0, 0, 0, 0), sim_addr)
            async with asyncio.timeout(60):
                return await task, vessels, acks, held
        finally:
            gcs.close()
            for v in vessels:
                await v.close()

    summary, vessels, acks, held = asyncio.run(run())
    sim._log_file.close()
    assert held == {1: {0}, 2: {0}, 3: {0}}
    assert [(a.get_type(), a.command, a.result) for a in acks] == [
        ("COMMAND_ACK", mavlink.MAV_CMD_DO_PAUSE_CONTINUE, mavlink.MAV_RESULT_ACCEPTED)]
    assert summary["steps"] == 10 and summary["stopped_by"] == "duration"
    # the held step was waited for: nobody late, the notices' rudder never applied
    assert summary["counters"]["late_replies"] == {"1": 0, "2": 0, "3": 0}
    assert summary["counters"]["held_steps"]["1"] == 1 and summary["counters"]["hold_notices"]["1"] >= 5
    assert summary["timing"]["reply_latency_max_ms"]["1"] > 1000.0
    assert abs(world.nav_states()[1].yaw_rate_radps) < 1e-9
    # vessel 1's message at t = 0.3 reaches the others at the head of their t = 0.4 datagram
    for v in vessels[1:]:
        [datagram] = [d for d, t, u, _ in v.heard if t == "HIL_STATE_QUATERNION" and u == time_usec_of(0.4)]
        assert [(t, src) for d, t, _, src in v.heard if d == datagram] == [
            ("NAMED_VALUE_INT", 1), ("OBSTACLE_DISTANCE", 250), ("HIL_STATE_QUATERNION", 250)]
    assert not [t for _, t, _, _ in vessels[0].heard if t == "NAMED_VALUE_INT"]  # not to its sender
    radio = summary["radio"]
    assert radio["ideal"] and radio["transmissions"] == {"1": 1, "2": 0, "3": 0}
    assert radio["deliveries"] == {"1": 0, "2": 1, "3": 1}
    assert [e["kind"] for e in read_events(tmp_path / "out")][:2] == ["start", "released"]
