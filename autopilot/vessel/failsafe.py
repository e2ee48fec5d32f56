"""The vessel's failsafes: a named timeout for each input, on the host's monotonic clock.

- **Simulator** (``SIM_TIMEOUT_S``): no valid HIL state for that long -> neutral controls (the
  helm's integrators cleared, a HIL_ACTUATOR_CONTROLS of zeros stamped with the last state's
  time) and a CRITICAL STATUSTEXT; the next valid state ends it ("Simulator state regained").
  While it lasts the vessel's clock is the host's and SYS_STATUS reports navigation unhealthy.
- **Ground station** (``GCS_TIMEOUT_S``, armed by the first message heard): silence for that
  long with ``FS_GCS_ACTION`` 1 -> HOLD (unless already holding or loitering), else a warning
  and the vessel carries on; the next message ends it ("Ground station regained").

Timeouts are deadlines (``last heard + timeout``): :meth:`Failsafes.next_timer` is exactly when
:meth:`Failsafes.handle_timer` next has work.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import encode_actuators
from autopilot.mavlink.modes import Mode
from autopilot.vessel.output import CoreOutput, Link, To

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore


class Failsafes:
    """The two failsafes of one vessel (see the module's docstring); ``now`` in host seconds."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core
        #: when the last valid HIL state came (None: never)
        self.last_state_s: float | None = None
        self.last_time_usec = 0
        self.sim_lost = False
        #: when a ground station last spoke (None: never)
        self.gcs_heard_s: float | None = None
        self.gcs_lost = False

    def _sim_deadline_s(self) -> float | None:
        return None if self.last_state_s is None else self.last_state_s + self.core.params["SIM_TIMEOUT_S"]

    def _gcs_deadline_s(self) -> float | None:
        return None if self.gcs_heard_s is None else self.gcs_heard_s + self.core.params["GCS_TIMEOUT_S"]

    def sim_live(self, now: float) -> bool:
        """A valid HIL state came within SIM_TIMEOUT_S."""
        deadline = self._sim_deadline_s()
        return deadline is not None and now < deadline

    def sim_dead_at_s(self) -> float:
        """From when the simulator counts as silent (-inf: it never spoke)."""
        deadline = self._sim_deadline_s()
        return float("-inf") if deadline is None else deadline

    def state_received(self, out: CoreOutput, *, time_usec: int, now: float) -> None:
        self.last_state_s, self.last_time_usec = now, time_usec
        if self.sim_lost:
            self.sim_lost = False
            self.core.announce(out, mavlink.MAV_SEVERITY_INFO, "Simulator state regained")

    def gcs_heard(self, out: CoreOutput, now: float) -> None:
        self.gcs_heard_s = now
        if self.gcs_lost:
            self.gcs_lost = False
            self.core.announce(out, mavlink.MAV_SEVERITY_INFO, "Ground station regained")

    def next_timer(self) -> float | None:
        deadlines = [d for d, lost in ((self._sim_deadline_s(), self.sim_lost), (self._gcs_deadline_s(), self.gcs_lost))
                     if d is not None and not lost]
        return min(deadlines, default=None)

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        core = self.core
        deadline = self._sim_deadline_s()
        if deadline is not None and not self.sim_lost and now >= deadline:
            self.sim_lost = True
            core.helm.neutral()
            core.throttle = 0.0
            out.send(Link.SIM, encode_actuators(time_usec=self.last_time_usec, rudder=0.0, throttle=0.0,
                                                armed=core.helm.armed), To.SIMULATOR)
            core.announce(out, mavlink.MAV_SEVERITY_CRITICAL,
                          f"Failsafe: no simulator state for {core.params['SIM_TIMEOUT_S']:g} s: neutral controls")
        deadline = self._gcs_deadline_s()
        if deadline is not None and not self.gcs_lost and now >= deadline:
            self.gcs_lost = True
            if int(core.params["FS_GCS_ACTION"]) == 1 and core.helm.mode not in (Mode.HOLD, Mode.LOITER):
                core.helm.set_mode(Mode.HOLD)
                core.announce(out, mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: ground station lost: HOLD")
                out.send(Link.GCS, core.telemetry.heartbeat(), To.GROUND_STATIONS)
            else:
                core.announce(out, mavlink.MAV_SEVERITY_WARNING, "Ground station lost: carrying on")
