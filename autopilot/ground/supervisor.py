"""The launcher's supervision of the fleet's processes: a vessel process that ends is started
again (at most :data:`MAX_RESTARTS` times per vessel) and the fleet goes on; the restarted vessel
resumes what it was doing from its state directory (:mod:`autopilot.vessel.flight_record`).
A simulator that ends still ends the fleet, and so does a vessel out of restarts; a dead MQTT
bridge is never restarted and never ends it (the shore loses its feed, the boats go on).

Each restart is one line on stderr and in the progress view, and a :class:`Restart` with the
simulation time it happened at (the fleet's latest ``time_boot_ms``), for ``metrics.json``'s
``restarts``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from autopilot.ground.launcher import FleetProcesses

#: restarts of one vessel's process before its death ends the fleet
MAX_RESTARTS = 3
#: a restarted vessel has this long (wall s) to send heartbeats again before it counts as lost
RESTART_GRACE_S = 30.0


@dataclass(frozen=True, kw_only=True)
class Restart:
    """A vessel process started again: ``t_s`` simulation time (None before any telemetry),
    ``status`` the exit status of the process that ended (negative: killed by that signal)."""

    sysid: int
    t_s: float | None
    status: int
    attempt: int
    wall_s: float

    def as_json(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "t_s": self.t_s}


@dataclass(frozen=True, kw_only=True)
class Death:
    """A process whose end ends the fleet, and why, in words."""

    name: str
    status: int
    reason: str


def vessel_sysid(name: str) -> int | None:
    """The sysid of a process named ``vessel-<sysid>``; None for the others."""
    return int(name.removeprefix("vessel-")) if name.startswith("vessel-") else None


@dataclass(kw_only=True)
class Supervisor:
    """Restarts the vessel processes of ``processes`` that end; see the module's docstring."""

    processes: "FleetProcesses"
    max_restarts: int = MAX_RESTARTS
    on_note: Callable[[str], None] = lambda text: None
    restarts: list[Restart] = field(default_factory=list)

    def check(self, *, time_s: float | None) -> Death | None:
        """Restart every vessel process that has ended; the first death that ends the fleet
        (the simulator's, or a vessel's out of restarts), None while the fleet goes on."""
        for child in list(self.processes.children):
            status = child.popen.poll()
            if status is None or not child.critical:
                continue
            sysid = vessel_sysid(child.name)
            tail = self.processes.log_tail(child.name)
            if sysid is None:
                return Death(name=child.name, status=status, reason=f"{child.name} exited with status {status}: {tail}")
            done = sum(r.sysid == sysid for r in self.restarts)
            if done >= self.max_restarts:
                return Death(name=child.name, status=status,
                             reason=f"{child.name} exited with status {status} after {done} restarts: {tail}")
            self.processes.respawn(child)
            restart = Restart(sysid=sysid, t_s=None if time_s is None else round(time_s, 3), status=status,
                              attempt=done + 1, wall_s=time.monotonic())
            self.restarts.append(restart)
            when = "" if time_s is None else f" at t={time_s:.1f} s"
            text = (f"vessel {sysid} exited with status {status}{when}: restarted "
                    f"({restart.attempt} of {self.max_restarts})")
            print(f"fleetpilot: {text}", file=sys.stderr, flush=True)
            self.on_note(text)
        return None

    def restarting(self, sysid: int, *, now_s: float | None = None) -> bool:
        """Whether ``sysid`` was restarted less than :data:`RESTART_GRACE_S` ago (wall)."""
        now = time.monotonic() if now_s is None else now_s
        return any(r.sysid == sysid and now - r.wall_s < RESTART_GRACE_S for r in self.restarts)
