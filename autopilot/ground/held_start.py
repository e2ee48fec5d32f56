"""A held simulator for ``fleetpilot run``: the run starts and ends on the same simulation steps
in every run (so that two runs of one scenario and seed give the same ``trajectory.csv``).

The launcher starts ``fleetpilot sim`` with :func:`held_sim_args`: ``--hold`` keeps it at t = 0
(re-sending the t = 0 frames) until the launcher's ground station releases it after the start
sequence (upload, arm, modes, MISSION_START: every vessel has taken them before the first step),
and ``--hold-at-end --duration-s`` ends its run :data:`HELD_END_MARGIN_S` after the scenario's
time limit, or at the step the leader holds at its last waypoint, on its own, rather than when
the launcher's SIGTERM comes: it records the final instant, writes an ``end`` event to
``sim-events.jsonl`` and holds there; the launcher ends a run on the time limit or the mission's
completion only once that event is written (:func:`held_end_reached`). ``fleetpilot up``
does not hold.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autopilot.ground.report import SIM_EVENTS_FILE, read_jsonl
from autopilot.scenario import Scenario

if TYPE_CHECKING:
    from autopilot.ground.launcher import FleetProcesses

#: The held simulator stops stepping this long after the scenario's time limit, simulation s:
#: the vessels' clocks pass the limit (so the launcher sees it), and no step comes after.
HELD_END_MARGIN_S = 1.0


def held_sim_args(scenario: Scenario) -> list[str]:
    """The ``fleetpilot sim`` options of a held run of ``scenario``."""
    return ["--hold", "--hold-at-end", "--duration-s", f"{scenario.mission.time_limit_s + HELD_END_MARGIN_S:g}"]


def held_end_reached(processes: "FleetProcesses | None") -> bool:
    """Whether the fleet's held simulator has written its ``end`` event (True for a simulator
    that is not held: its run ends when it is stopped)."""
    if processes is None or not processes.hold:
        return True
    return any(e.get("kind") == "end" for e in read_jsonl(processes.out_dir / SIM_EVENTS_FILE))
