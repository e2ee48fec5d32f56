"""Reproducible runs: two ``fleetpilot run`` of one scenario and one seed at ``--speedup max``
give the same trajectory.csv, byte for byte, over a lossy, late, bursty radio and over the
ideal link. Every inter-vessel message rides the simulator's radio in simulation time, the
route services run on the vessels' clocks, planning holds the lockstep, and the simulator is
held at t = 0 until the start sequence is done and ends its run on a fixed step."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: long enough for the leader's plan, its route to every follower and the first avoidance episodes
TIME_LIMIT_S = 240.0
#: the issue's stated conditions, and a seed
RADIO = """
[radio]
range_m = 5000.0
loss = 0.3
latency_s = 0.5
jitter_s = 0.2
burst_mean_s = 2.0
burst_interval_s = 30.0
seed = 11
"""

pytestmark = pytest.mark.e2e


def scenario(tmp_path: Path, *, radio: bool, goal_xy_m: tuple[float, float] | None = None) -> Path:
    """paper-obstacles with the time limit TIME_LIMIT_S (or, with ``goal_xy_m``, a nearer goal
    and a time limit it is reached well within)."""
    text = (REPO / "missions" / "paper-obstacles.toml").read_text(encoding="utf-8")
    assert "time_limit_s = 2400.0" in text and "waypoints_xy_m = [[5000.0, 5000.0]]" in text
    if goal_xy_m is None:
        text = text.replace("time_limit_s = 2400.0", f"time_limit_s = {TIME_LIMIT_S}")
    else:
        text = text.replace("waypoints_xy_m = [[5000.0, 5000.0]]", f"waypoints_xy_m = [[{goal_xy_m[0]}, {goal_xy_m[1]}]]")
    path = tmp_path / "paper-obstacles-short.toml"
    path.write_text(text + (RADIO if radio else ""), encoding="utf-8")
    return path


def fly(path: Path, out: Path, port_base: int, *, ending: str = "time limit") -> tuple[bytes, dict]:
    proc = subprocess.run([sys.executable, "-m", "autopilot", "run", str(path), "--out", str(out), "--no-plots",
                           "--speedup", "max", "--port-base", str(port_base)],
                          capture_output=True, text=True, timeout=300, cwd=path.parent)
    assert ending in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((out / "sim-summary.json").read_text(encoding="utf-8"))
    return (out / "trajectory.csv").read_bytes(), summary


@pytest.mark.parametrize("radio", [True, False], ids=["radio", "ideal"])
def test_two_runs_give_the_same_trajectory_byte_for_byte(tmp_path, fleet_ports, radio):
    path = scenario(tmp_path, radio=radio)
    first, summary = fly(path, tmp_path / "run-1", fleet_ports.port_base)
    second, again = fly(path, tmp_path / "run-2", fleet_ports.port_base)
    rows = first.decode().splitlines()
    assert rows[-1].startswith(f"{TIME_LIMIT_S + 1.0:.3f},")  # the held end: the same last step
    assert first == second
    assert summary["radio"] == again["radio"]
    assert summary["counters"]["late_replies"] == {s: 0 for s in summary["counters"]["late_replies"]}
    losses = sum(n for row in summary["radio"]["losses"].values() for n in row.values())
    assert summary["radio"]["ideal"] is not radio and (losses > 0) is radio


def test_two_completed_runs_end_on_the_same_step(tmp_path, fleet_ports):
    """The simulator ends a held run on the step its leader holds at the goal, not when the
    launcher's signal comes: the trajectory's tail is the same too."""
    path = scenario(tmp_path, radio=True, goal_xy_m=(1500.0, 1500.0))
    first, summary = fly(path, tmp_path / "run-1", fleet_ports.port_base, ending="COMPLETED")
    second, _ = fly(path, tmp_path / "run-2", fleet_ports.port_base, ending="COMPLETED")
    assert summary["sim_time_s"] < 600.0
    assert first == second
