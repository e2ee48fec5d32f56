"""The formation over a radio, flown end to end in the fleet in one process (the vessels' real
cores, the simulator's world and radio): the conditions the formation must hold through.

- **The stated conditions** (loss 30 %, latency 0.5 s, jitter 0.2 s, bursts of mean 2 s every
  30 s, range 5 km): paper-obstacles and paper-formation complete with no collision, keep the
  least separation at or above PEER_SAFE_DIST, converge within 1.25 times the ideal link's time,
  and hold their slots as tightly as over the ideal link (``formation_rms_error_m`` within 1 m of
  the ideal link's: that figure is the consensus law's own tail after the V first comes within
  tolerance, the same with or without the radio; README "The radio").
- Loss 50 % with latency 1 s: still no collision.
- Loss 70 %, and 6-s outages every 30 s: no avoidance episode caused by a fleet-mate.

Each flight is a whole mission (about 15-25 min of simulation time, 10-20 s of wall time); the
UDP processes fly the same radio in tests/test_reproducible.py and tests/test_relay_e2e.py.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from autopilot.formation.apf import PeerRepulsionParams
from autopilot.scenario import RadioSpec, Scenario, load_scenario
from sim.inprocess import fly

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
STATED = RadioSpec(range_m=5000.0, loss=0.3, latency_s=0.5, jitter_s=0.2, burst_mean_s=2.0, burst_interval_s=30.0,
                   seed=1)
PEER_SAFE_DIST_M = PeerRepulsionParams().safety_distance_m

pytestmark = pytest.mark.e2e


def _scenario(name: str, radio: RadioSpec | None) -> Scenario:
    return dataclasses.replace(load_scenario(MISSIONS / f"{name}.toml"), radio=radio)


def _metrics(name: str, radio: RadioSpec | None, out: Path) -> dict:
    run = fly(_scenario(name, radio), out_dir=out)
    assert run.metrics is not None
    return run.metrics


@pytest.mark.parametrize("name", ["paper-obstacles", "paper-formation"])
def test_the_formation_holds_through_the_stated_radio(name, tmp_path):
    ideal = _metrics(name, None, tmp_path / "ideal")
    radio = _metrics(name, STATED, tmp_path / "radio")
    assert radio["radio"]["ideal"] is False and ideal["radio"]["ideal"] is True
    assert sum(radio["radio"]["losses"]["2"][k] for k in ("random", "burst")) > 0  # the radio did lose frames
    assert radio["completed"] and radio["collisions"] == []
    assert radio["min_vessel_separation_m"] >= PEER_SAFE_DIST_M
    assert ideal["formation_converged_s"] is not None and radio["formation_converged_s"] is not None
    assert radio["formation_converged_s"] <= 1.25 * ideal["formation_converged_s"]
    assert radio["formation_rms_error_m"] <= ideal["formation_rms_error_m"] + 1.0
    assert radio["avoidance_fleet_mate"] == 0


def test_half_the_frames_lost_a_second_late_and_no_collision(tmp_path):
    spec = dataclasses.replace(STATED, loss=0.5, latency_s=1.0, jitter_s=0.4, burst_mean_s=0.0)
    m = _metrics("paper-obstacles", spec, tmp_path)
    assert m["completed"] and m["collisions"] == []
    assert m["min_vessel_separation_m"] >= PEER_SAFE_DIST_M


@pytest.mark.parametrize("spec", [dataclasses.replace(STATED, loss=0.7, latency_s=0.0, jitter_s=0.0, burst_mean_s=0.0),
                                  dataclasses.replace(STATED, loss=0.0, latency_s=0.0, jitter_s=0.0, burst_mean_s=6.0)],
                         ids=["loss-70", "outages-6s-every-30s"])
def test_a_fleet_mate_is_never_taken_for_an_obstacle(spec, tmp_path):
    m = _metrics("paper-obstacles", spec, tmp_path)
    assert m["avoidance_fleet_mate"] == 0, m["avoidance"]
    assert m["collisions"] == []
