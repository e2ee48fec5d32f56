"""The vessel's side of the lockstep beyond "one answer per state": repeats and the plan hold.

So that two runs of one scenario are the same step for step (:mod:`autopilot.vessel.core`):

- **a repeated HIL state** (the ``time_usec`` of the last one answered: the simulator's hold at
  t = 0 re-sends its frame) is answered with the controls already sent for it and nothing else;
- **planning costs no simulation time**: while a :class:`~autopilot.vessel.core.PlanJob` is
  outstanding a new HIL state is held: the vessel answers it only with a hold notice
  (:func:`autopilot.mavlink.hil.encode_hold_notice`), repeated every
  :data:`HOLD_NOTICE_PERIOD_S` host s, and the simulator, waiting for us, counts as live
  (the SIM_TIMEOUT_S failsafe does not fire while notices go);
- **a finished plan takes effect at the next HIL state the vessel handles**, before that
  state's pilot step (the held one, answered in :meth:`VesselCore.plan_finished`'s output, or
  the next to come), whatever host time it finished at; with no simulator live, at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import encode_hold_notice
from autopilot.vessel.output import CoreOutput, Link, To

if TYPE_CHECKING:
    from autopilot.vessel.core import PlanJob, VesselCore

#: A HIL state held while planning: its hold notice to the simulator is repeated this often, host s.
HOLD_NOTICE_PERIOD_S = 0.25

FinishedPlan = tuple["PlanJob", "list[tuple[float, float]] | None", "BaseException | None", float]


class LockstepAnswers:
    """One vessel's repeats, held state and finished plans (see the module's docstring)."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core
        #: the last HIL state answered: its time_usec and the controls sent
        self.last_answer: tuple[int, mavlink.MAVLink_message] | None = None
        #: plan jobs handed out and not finished
        self.plans_outstanding = 0
        #: the HIL state held while planning, and when its next hold notice is due (host s)
        self.held: mavlink.MAVLink_message | None = None
        self.next_notice_s: float | None = None
        #: finished plans (job, route, error, host s it finished) for the next HIL state
        self.finished: list[FinishedPlan] = []

    def answered(self, time_usec: int, controls: mavlink.MAVLink_message) -> None:
        self.last_answer = (time_usec, controls)

    def repeat_or_hold(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float) -> bool:
        """A repeated state answered again, or a new one held while planning: True (handled)."""
        time_usec = int(msg.time_usec)
        last = self.last_answer
        if last is not None and last[0] == time_usec:
            out.send(Link.SIM, last[1], To.SIMULATOR)
            return True
        if self.plans_outstanding:
            self.held = msg
            self._notice(out, now)
            return True
        return False

    def next_timer(self) -> float | None:
        return self.next_notice_s

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        if self.held is not None and self.next_notice_s is not None and now >= self.next_notice_s:
            self._notice(out, now)

    def _notice(self, out: CoreOutput, now: float) -> None:
        assert self.held is not None
        time_usec = int(self.held.time_usec)
        self.next_notice_s = now + HOLD_NOTICE_PERIOD_S
        self.core.failsafes.state_received(out, time_usec=time_usec, now=now)  # it waits for us: live
        out.send(Link.SIM, encode_hold_notice(time_usec=time_usec, armed=self.core.helm.armed), To.SIMULATOR)

    def plan_finished(self, out: CoreOutput, plan: FinishedPlan, now: float) -> mavlink.MAVLink_message | None:
        """Note a finished plan; returns the held state to handle now (None: nothing held, or
        other plans still outstanding)."""
        self.plans_outstanding = max(0, self.plans_outstanding - 1)
        self.finished.append(plan)
        held = self.held
        if held is None or self.plans_outstanding:
            return None
        self.held = self.next_notice_s = None
        return held

    def apply_finished(self, out: CoreOutput, *, now: float, vessel_s: float) -> None:
        """The finished plans, in order: the route to the helm (and the followers), or the
        planner's failure; ``vessel_s`` the vessel's clock for the route delivery."""
        core = self.core
        finished, self.finished = self.finished, []
        for job, route, error, finished_s in finished:
            if error is not None:
                if not isinstance(error, TimeoutError):
                    out.log(f"planner failed: {error!r}")
                core.helm.route_failed(job.generation, str(error) or type(error).__name__)
            elif route is not None and core.helm.accept_route(job.generation, route):
                core.announce(out, mavlink.MAV_SEVERITY_INFO, f"Route planned: {len(route)} points in "
                                                              f"{finished_s - job.requested_s:.1f} s")
                if core.route_delivery is not None:
                    core.route_delivery.new_route(out, route, vessel_s)
            core.handle_helm_events(out, core.helm.take_events(), now)
