"""The lost-leader failsafe end to end, as a user meets it: ``fleetpilot run`` of a shortened
paper-formation with the real processes over loopback UDP at 10x real time, FS_LDR_ACTION = 1
(HOLD); mid-mission the leader's process is killed (SIGKILL). Every follower, as the ground
station sees it in its tlog, says "Leader lost: holding" within FS_LDR_TIMEOUT (+ one step) of
the leader's last report and is in HOLD; when the launcher has restarted the leader and it is
heard again, each says "Leader regained" and is back in FOLLOW; the mission completes.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot.mavlink.modes import Mode
from autopilot.scenario import load_scenario
from test_supervision import fly_and_kill

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(360)]

#: short, so that the leader is lost before the launcher's restart of it is back (which takes a
#: few seconds of simulation time at 10x, overlapping the simulator's wait for its replies);
#: false alarms need ten steps without the leader's reports, which the lockstep does not allow
FS_LDR_TIMEOUT_S = 2.0
MISSIONS = Path(__file__).resolve().parent.parent / "missions"


def shortened_paper_formation() -> str:
    """paper-formation with a goal at (2.5, 2.5) km and the failsafe set to HOLD."""
    text = (MISSIONS / "paper-formation.toml").read_text(encoding="utf-8")
    text = text.replace("waypoints_xy_m = [[5000.0, 5000.0]]", "waypoints_xy_m = [[2500.0, 2500.0]]")
    assert "[[2500.0, 2500.0]]" in text
    return text + f"\n[params]\nFS_LDR_ACTION = 1\nFS_LDR_TIMEOUT = {FS_LDR_TIMEOUT_S}\n"


def tlog_view(path: Path, sysid: int) -> list[tuple[str, float | int | str]]:
    """What the ground station recorded from ``sysid``, in order: ("t", time_boot_ms s) of each
    GLOBAL_POSITION_INT, ("mode", custom_mode) of each HEARTBEAT, ("text", text) of each STATUSTEXT."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out: list[tuple[str, float | int | str]] = []
    try:
        while (msg := log.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT", "STATUSTEXT"])) is not None:
            if msg.get_srcSystem() != sysid:
                continue
            if msg.get_type() == "GLOBAL_POSITION_INT":
                out.append(("t", msg.time_boot_ms / 1000.0))
            elif msg.get_type() == "HEARTBEAT":
                out.append(("mode", msg.custom_mode))
            else:
                out.append(("text", msg.text))
    finally:
        log.close()
    return out


def test_every_follower_holds_when_the_leader_is_killed_and_follows_again_when_it_is_back(
        write_scenario, tmp_path, fleet_ports):
    text = shortened_paper_formation()
    scenario = load_scenario(write_scenario(text))
    step_s = scenario.sim.step_s
    # about a minute of the mission at 10x, then SIGKILL the leader
    status, console, metrics, _ = fly_and_kill(write_scenario, tmp_path, fleet_ports, text=text, sysid=1,
                                               when="started: leader 1 AUTO", delay_s=6.0)
    out = tmp_path / "out"
    assert "vessel 1 exited with status -9" in console, console[-3000:]
    assert status == 0 and "COMPLETED: mission complete" in console, console[-3000:]
    assert metrics["collisions"] == []

    # the leader's last report before the gap the kill made, as the ground station saw it
    leader_t = [v for k, v in tlog_view(out / "vessel-1.tlog", 1) if k == "t"]
    gaps = [(b - a, a) for a, b in zip(leader_t, leader_t[1:])]
    gap_s, killed_at_s = max(gaps)
    assert gap_s > FS_LDR_TIMEOUT_S + 2 * step_s, sorted(gaps)[-5:]  # the restart took longer than the timeout

    for follower in (v.sysid for v in scenario.followers):
        view = tlog_view(out / f"vessel-{follower}.tlog", follower)
        texts = [(i, v) for i, (k, v) in enumerate(view) if k == "text" and str(v).startswith(("Leader lost", "Leader regained"))]
        assert [re.sub(r" t=.*", "", str(v)) for _, v in texts] == ["Leader lost: holding", "Leader regained"], \
            (follower, texts)
        (lost_i, lost_text), (back_i, back_text) = texts
        lost_t = float(re.search(r"t=([\d.]+)", lost_text).group(1))
        # fired once the leader's last report was older than the timeout: within one step of it
        assert FS_LDR_TIMEOUT_S - step_s <= lost_t - killed_at_s <= FS_LDR_TIMEOUT_S + step_s + 1e-6, \
            (follower, lost_t, killed_at_s)
        modes_after_lost = [v for k, v in view[lost_i:back_i] if k == "mode"]
        assert modes_after_lost and modes_after_lost[0] == Mode.HOLD and set(modes_after_lost) == {Mode.HOLD}, \
            (follower, modes_after_lost)
        modes_after_back = [v for k, v in view[back_i:] if k == "mode"]
        assert modes_after_back[0] == Mode.FOLLOW, (follower, modes_after_back[:5])
        regained_t = float(re.search(r"t=([\d.]+)", back_text).group(1))
        assert regained_t > lost_t
        print(f"follower {follower}: leader's last report {killed_at_s:.1f} s, lost {lost_t:.1f} s "
              f"(+{lost_t - killed_at_s:.1f} s), regained {regained_t:.1f} s; leader silent {gap_s:.1f} s")
