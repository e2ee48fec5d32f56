"""Fuzzing the fleet's inputs (issue 11): every ``common`` message type with random, extreme and
NaN fields, from strangers, on every link of every vessel. The formation and the mission fly as
without the fuzz, and nothing breaks. The bulk runs on the in-process fleet (the real cores); a
short part over UDP fuzzes the ports of a real ``fleetpilot run`` (marker e2e).
``benchmarks/fuzz_fleet.py`` is the longer version."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Mode
from autopilot.scenario import load_scenario
from autopilot.vessel.core import Link
from sim.fuzz import COMMON_MESSAGES, FUZZ_ADDRS, FUZZ_SYSIDS, FuzzedFleet, fuzz_frames, fuzz_message, parse, udp_ports_of
from sim.inprocess import fly
from test_inputs import flying_leader, scenario  # noqa: F401  (the fixture)

SMALL_FLEET = """
name = "fuzz"
[world]
origin = { lat_deg = 30.0, lon_deg = 122.0 }
[formation]
spacing_m = 150.0
[[vessels]]
sysid = 1
role = "leader"
xy_m = [0.0, 0.0]
course_deg = 45.0
speed_kn = 10.0
[[vessels]]
sysid = 2
xy_m = [-150.0, 0.0]
course_deg = 45.0
speed_kn = 10.0
[[vessels]]
sysid = 3
xy_m = [0.0, -150.0]
course_deg = 45.0
speed_kn = 10.0
[mission]
waypoints_xy_m = [[1200.0, 1200.0]]
planner = "direct"
cruise_speed_kn = 12.0
time_limit_s = 600.0
"""


def snapshot(core) -> tuple:
    """What a fuzzed message must not change of a flying leader."""
    helm = core.helm
    return (helm.mode, helm.armed, helm.waypoints_xy_m, helm.current_seq, core.nav.time_s, core.nav.xy_m,
            tuple(sorted(core.parameters.overrides.items())), core.sim_link.address,
            core.sim_link.last_time_s)


def test_every_common_message_on_every_link_leaves_a_flying_vessel_as_it_was(scenario):  # noqa: F811
    core, now = flying_leader(scenario)
    before = snapshot(core)
    rng = random.Random(11)
    received = 0
    for cls in COMMON_MESSAGES:
        for link in Link:
            for _ in range(4):
                msg = fuzz_message(rng, cls)
                try:
                    data = bytes(msg.pack(_sender(rng)))
                except (OverflowError, ValueError, TypeError):
                    continue
                for parsed in parse(data):
                    core.receive(link, parsed, rng.choice(FUZZ_ADDRS), now)
                    received += 1
                core.handle_timer(now)
    assert received > 0.9 * len(COMMON_MESSAGES) * 3 * 4
    assert snapshot(core) == before and core.helm.mode == Mode.AUTO


def _sender(rng: random.Random) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=rng.choice(FUZZ_SYSIDS), srcComponent=rng.randrange(256))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), link=st.sampled_from(list(Link)), count=st.integers(1, 20))
def test_fuzzed_datagrams_never_break_or_steer_a_flying_vessel(scenario, seed, link, count):  # noqa: F811
    core, now = flying_leader(scenario)
    before = snapshot(core)
    rng = random.Random(seed)
    for _ in range(count):
        data, _names = fuzz_frames(rng)
        for msg in parse(data):
            core.receive(link, msg, rng.choice(FUZZ_ADDRS), now)
    core.handle_timer(now + 0.05)
    assert snapshot(core) == before


@pytest.fixture(scope="module")
def small_fleet(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.toml"
    path.write_text(SMALL_FLEET, encoding="utf-8")
    return load_scenario(path)


def test_a_fuzzed_fleet_flies_the_mission_and_the_formation_as_the_plain_one(small_fleet):
    plain = fly(small_fleet)
    fleet = FuzzedFleet(small_fleet, seed=2026, per_step=1)
    fuzzed = fleet.run()
    assert plain.completed and fuzzed.completed, (plain.reason, fuzzed.reason)
    assert fuzzed.collisions == plain.collisions == []
    assert fuzzed.end_s == pytest.approx(plain.end_s, abs=1.0)
    for sysid, error_m in plain.final_errors_m().items():
        assert fuzzed.final_errors_m()[sysid] == pytest.approx(error_m, abs=1.0)
    # every vessel got every link's share: about a datagram per link per vessel per step
    steps = fuzzed.end_s / small_fleet.sim.step_s
    assert fleet.sent > 0.9 * steps * 3 * 3 and len(fleet.sent_by_type) > 0.9 * len(COMMON_MESSAGES)


# ------------------------------------------------------------------------------------------------
# over UDP, against a real fleetpilot run
# ------------------------------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", encoding="utf-8") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


@pytest.mark.e2e
def test_fuzzing_the_ports_of_a_real_run_changes_nothing(tmp_path, fleet_ports):
    path = tmp_path / "fuzz.toml"
    path.write_text(SMALL_FLEET, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "autopilot", "run", str(path), "--out", str(tmp_path / "out"),
                             "--port-base", str(fleet_ports.port_base), "--speedup", "max", "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop = threading.Event()
    sent = [0]
    ports = fleet_ports

    def fuzzer() -> None:
        rng = random.Random(7)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            targets: list[int] = []
            while not stop.is_set():
                if sent[0] % 200 == 0:  # the vessels' simulator-link ports are ephemeral: look them up
                    vessel_ports = {p for child in _children(proc.pid) for p in udp_ports_of(child)}
                    fixed = {ports.gcs_output, ports.sim_hil}
                    targets = sorted(vessel_ports - fixed) + [ports.sim_hil]
                if len(targets) < 4:  # not up yet (each vessel binds three ports)
                    time.sleep(0.2)
                    sent[0] += 1 if sent[0] % 200 else 0
                    continue
                data, _ = fuzz_frames(rng)
                if data:
                    sock.sendto(data, (ports.host, rng.choice(targets)))
                sent[0] += 1
                time.sleep(0.0005)
        finally:
            sock.close()

    thread = threading.Thread(target=fuzzer, name="fuzzer", daemon=True)
    time.sleep(3.0)  # the vessels' first heartbeats reach the simulator before any stranger's
    thread.start()
    try:
        output, _ = proc.communicate(timeout=240)
    finally:
        stop.set()
        thread.join(timeout=5)
        if proc.poll() is None:
            proc.kill()
    assert sent[0] > 1000, output
    assert proc.returncode == 0 and "COMPLETED" in output, output
