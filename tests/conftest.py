"""Shared fixtures: free loopback port ranges, the missions folder, scenario writers, and the
paper's experiments flown once per session by ``fleetpilot run`` (``flights``)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.ground.report import GCS_EVENTS_FILE, METRICS_FILE, TRAJECTORY_FILE, Track, read_jsonl, read_trajectory
from autopilot.ports import FleetPorts, free_fleet_ports
from autopilot.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parent.parent
MISSIONS = REPO / "missions"
RUN_TIMEOUT_S = 900.0  # one scenario's wall time at the most, on a loaded machine
STOP_WAIT_S = 30.0


@pytest.fixture
def fleet_ports() -> FleetPorts:
    """A ``FleetPorts`` whose every port (sysids 1-60) is free on loopback now (below the
    ephemeral range: :func:`autopilot.ports.free_fleet_ports`)."""
    return free_fleet_ports(sysids=range(1, 61))


@pytest.fixture
def missions_dir() -> Path:
    return MISSIONS


@pytest.fixture
def write_scenario(tmp_path: Path):
    """Write a scenario TOML (dedented) into a temporary folder and return its path."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write


# ------------------------------------------------------------------------------------------------
# The paper's experiments, flown by `fleetpilot run` once per session (e2e tests only)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Flight:
    """One ``fleetpilot run`` of a scenario: its exit status, output and results (``events``:
    gcs-events.jsonl, the STATUSTEXTs the launcher's ground station saw)."""

    scenario: Scenario
    exit_code: int
    output: str
    metrics: dict[str, Any]
    tracks: dict[int, Track]
    events: list[dict[str, Any]]
    out_dir: Path

    @property
    def start_s(self) -> float | None:
        """When the leader's mission started (its "Planning" STATUSTEXT), s."""
        from sim.inprocess import mission_start_s

        return mission_start_s(self.events, leader=self.scenario.leader.sysid)

    def episodes(self) -> list[dict[str, Any]]:
        """The avoidance episodes ``{sysid, start_s, end_s}`` in order of their start."""
        return sorted(self.metrics["avoidance"], key=lambda e: e["start_s"])

    def xy_at_m(self, sysid: int, t_s: float) -> np.ndarray:
        """Where ``sysid`` was at ``t_s`` (the trajectory sample nearest in time), local frame, m."""
        track = self.tracks[sysid]
        return track.xy_m[int(np.argmin(np.abs(track.t_s - t_s)))]

    def nearest_obstacle(self, sysid: int, t_s: float) -> int:
        """The 1-based number (the scenario's order) of the obstacle nearest ``sysid`` at ``t_s``."""
        xy = self.xy_at_m(sysid, t_s)
        gaps = [math.dist(xy, o.xy_m) - o.collision_radius_m for o in self.scenario.obstacles]
        return int(np.argmin(gaps)) + 1


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM the launcher (it stops every process it started, as its contract says), then kill."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=STOP_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=STOP_WAIT_S)


def _pids_mentioning(marker: str) -> list[int]:
    """Live processes whose command line holds ``marker`` (a run's own output folder)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if marker in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _fly_run(name: str, out_dir: Path) -> Flight:
    """``fleetpilot run missions/<name>.toml --out out_dir`` on a free port base, to its end."""
    scenario = load_scenario(MISSIONS / f"{name}.toml")
    ports = free_fleet_ports(sysids=range(1, len(scenario.vessels) + 1))
    argv = [sys.executable, "-m", "autopilot", "run", str(MISSIONS / f"{name}.toml"), "--out", str(out_dir),
            "--port-base", str(ports.port_base), "--speedup", "max"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        _stop(proc)
        output, _ = proc.communicate()
        pytest.fail(f"{name}: fleetpilot run still going after {RUN_TIMEOUT_S:.0f} s wall:\n{output[-3000:]}")
    finally:
        _stop(proc)
        for pid in _pids_mentioning(str(out_dir)):  # nothing of this run may outlive it
            os.kill(pid, signal.SIGKILL)
    return _read_flight(scenario, out_dir, exit_code=proc.returncode, output=output)


def _read_flight(scenario: Scenario, out_dir: Path, *, exit_code: int, output: str) -> Flight:
    """A run's outputs in ``out_dir`` (``fleetpilot run``'s or the in-process fleet's: the same files)."""
    assert (out_dir / METRICS_FILE).exists(), output[-3000:]
    metrics = json.loads((out_dir / METRICS_FILE).read_text(encoding="utf-8"))
    return Flight(scenario=scenario, exit_code=exit_code, output=output, metrics=metrics,
                  tracks=read_trajectory(out_dir / TRAJECTORY_FILE), events=read_jsonl(out_dir / GCS_EVENTS_FILE),
                  out_dir=out_dir)


@pytest.fixture(scope="session")
def flights(tmp_path_factory):
    """``flights(name)``: that scenario's one ``fleetpilot run`` in this test session (the e2e
    tests of the paper's experiments and of the in-process fleet share it), flown when first
    asked for."""
    done: dict[str, Flight] = {}

    def get(name: str) -> Flight:
        if name not in done:
            done[name] = _fly_run(name, tmp_path_factory.mktemp(name) / "out")
        return done[name]

    return get


@pytest.fixture(scope="session")
def flights_in_process(tmp_path_factory):
    """``flights_in_process(name)``: that scenario flown once in this session by the in-process
    fleet (:func:`sim.inprocess.fly`), its outputs read back as ``flights``' are."""
    from sim.inprocess import fly

    done: dict[str, Flight] = {}

    def get(name: str) -> Flight:
        if name not in done:
            scenario = load_scenario(MISSIONS / f"{name}.toml")
            out_dir = tmp_path_factory.mktemp(f"{name}-in-process") / "out"
            run = fly(scenario, out_dir=out_dir)
            done[name] = _read_flight(scenario, out_dir, exit_code=0 if run.completed else 1, output=run.summary())
        return done[name]

    return get
