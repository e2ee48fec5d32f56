"""Beyond the leader's radio range, end to end (issue 12): ``fleetpilot run`` flies
missions/radio-relay.toml with the real processes (the simulator, whose radio carries every
vessel-to-vessel frame, and five autopilots) over loopback UDP at ``--speedup max``. The radio's
range (300 m) is shorter than the leader's distance to the rank-2 followers (4 and 5) and
longer than to the rank-1 ones (2 and 3): 4 and 5 never hear the leader, get its state and its
route relayed by 2 and 3, and hold their slots on that relayed state.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import pytest

from test_formation_e2e import RUN_TIMEOUT_S, SAFETY_DISTANCE_M, Run

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "missions" / "radio-relay.toml"
RANK_1, RANK_2 = (2, 3), (4, 5)
#: mid-mission (the leader reaches its goal at about 910 s), s
LATE_S = 400.0

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(RUN_TIMEOUT_S + 60.0)]


def test_the_rank_2_followers_hold_their_slots_through_relayed_state(tmp_path, fleet_ports):
    run = Run(SCENARIO, tmp_path / "out", port_base=fleet_ports.port_base)
    print(run.report())
    m = run.metrics
    range_m = run.scenario.radio.range_m
    tolerance_m = run.scenario.formation.tolerance_m
    assert run.status == 0, run.console[-3000:]
    assert m["completed"] and m["collisions"] == []
    assert m["min_vessel_separation_m"] > SAFETY_DISTANCE_M
    # the ground truth: 4 and 5 were never within the leader's range (nothing beyond range_m
    # reaches anyone), 2 and 3 always were
    rows: dict[int, list[dict]] = defaultdict(list)
    with open(run.out / "trajectory.csv", newline="") as f:
        for r in csv.DictReader(f):
            rows[int(r["sysid"])].append(r)
    leader_at = {r["t_s"]: (float(r["x_m"]), float(r["y_m"])) for r in rows[1]}

    def leader_distances_m(sysid: int) -> list[float]:
        return [math.dist(leader_at[r["t_s"]], (float(r["x_m"]), float(r["y_m"])))
                for r in rows[sysid] if r["t_s"] in leader_at]

    for sysid in RANK_2:
        assert min(leader_distances_m(sysid)) > range_m, sysid
    for sysid in RANK_1:
        assert max(leader_distances_m(sysid)) < range_m, sysid
    # what 4 and 5 know of the leader came relayed: its route (announced, asked for or pushed,
    # every frame of the transfer both ways through 2 or 3) and its state
    for sysid in RANK_2:
        assert run.texts(sysid, "Leader route accepted"), run.texts(sysid, "")
        log = (run.out / f"vessel-{sysid}.log").read_text(encoding="utf-8", errors="replace")
        assert "relay: the leader's traffic heard through" in log
    # ... and on it they hold their slots: converged, then within the tolerance to the end
    converged_s = m["formation_converged_s"]
    assert converged_s is not None
    for sysid in RANK_2:
        after = [float(r["slot_error_m"]) for r in rows[sysid]
                 if float(r["t_s"]) >= converged_s and r["slot_error_m"] not in ("", "nan")]
        assert after and max(after) <= tolerance_m, (sysid, max(after, default=None))
        # from mid-mission on, well inside it (measured in one process: at most 5.3 m, RMS 1.8 m)
        late = [float(r["slot_error_m"]) for r in rows[sysid]
                if float(r["t_s"]) >= LATE_S and r["slot_error_m"] not in ("", "nan")]
        assert late and max(late) <= tolerance_m / 2, (sysid, max(late, default=None))
    if "radio" in m:  # the simulator's radio summary (metrics.json "radio")
        losses = m["radio"]["losses"]
        assert sum(int(v.get("range", 0)) for v in losses.values()) > 0
