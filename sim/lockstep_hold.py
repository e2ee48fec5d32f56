"""The lockstep's holds: a vessel's hold notices while it plans, and the ground station's release
of the start hold (``fleetpilot sim --hold``).

- *Hold notices* (:mod:`autopilot.mavlink.hil`): a vessel that gets a new state while it plans
  answers with a HIL_ACTUATOR_CONTROLS flagged HOLD for that state's ``time_usec``, repeated
  every 0.25 s of host time, then with its controls once the plan is done. The simulator does
  not count it late while its notices for the awaited step keep coming (each within
  ``reply_timeout_s`` of the last), for at most ``hold_max_s`` of wall time from the first;
  the notice's controls are never applied (:class:`HoldNotices`).
- *The mission's end* (:func:`mission_over`, for ``hold_at_end``): the leader, having reported
  AUTO, reports HOLD (its mode-change HEARTBEAT comes with its answer to a step, so on the same
  step in every run) within the mission's acceptance radius of its last waypoint (the world's
  ground truth).
- *The release* (:func:`release_answer`): COMMAND_LONG MAV_CMD_DO_PAUSE_CONTINUE with
  ``param1`` = 1 (continue) addressed to the simulator (sysid 250 or 0) ends a hold at t = 0
  kept with ``hold_until_released``; it is answered COMMAND_ACK ACCEPTED (also when nothing is
  held: the simulator runs). Any other command: UNSUPPORTED (pausing a running simulation is not
  offered).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import SIM_SYSID

if TYPE_CHECKING:
    from sim.lockstep_links import VesselLink
    from sim.world import World


@dataclass(kw_only=True)
class HoldNotices:
    """One vessel's hold notices (times in wall s, ``time.monotonic``)."""

    #: the step (time_usec) the notices are for, and the first and last notice for it
    time_usec: int = -1
    first_wall_s: float = 0.0
    last_wall_s: float = 0.0
    #: notices over the run, and steps held
    notices: int = 0
    held_steps: int = 0

    def notice(self, time_usec: int, now_s: float) -> None:
        if time_usec != self.time_usec:
            self.time_usec, self.first_wall_s = time_usec, now_s
            self.held_steps += 1
        self.last_wall_s = now_s
        self.notices += 1

    def holding(self, time_usec: int, now_s: float, *, quiet_max_s: float, hold_max_s: float) -> bool:
        """Holding step ``time_usec`` now: its last notice within ``quiet_max_s``, its first within
        ``hold_max_s``."""
        return (time_usec == self.time_usec and now_s - self.last_wall_s <= quiet_max_s
                and now_s - self.first_wall_s <= hold_max_s)


def release_answer(msg: mavlink.MAVLink_command_long_message
                   ) -> tuple[bool, mavlink.MAVLink_command_ack_message] | None:
    """A ground station's COMMAND_LONG: (it releases the hold, its COMMAND_ACK); None when it is
    addressed to another system."""
    if msg.target_system not in (0, SIM_SYSID):
        return None
    release = msg.command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE and round(msg.param1) == 1
    result = mavlink.MAV_RESULT_ACCEPTED if release else mavlink.MAV_RESULT_UNSUPPORTED
    return release, mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                        msg.get_srcComponent())


def mission_over(world: "World", links: Mapping[int, "VesselLink"]) -> bool:
    """The leader holds at its mission's last waypoint (see the module's docstring)."""
    scenario = world.scenario
    link = links[scenario.leader.sysid]
    if not (link.was_auto and link.mode == "HOLD"):
        return False
    i = world.sysids.index(link.sysid)
    goal_x_m, goal_y_m = scenario.mission.waypoints_xy_m[-1]
    return math.hypot(float(world.state.x_m[i]) - goal_x_m,
                      float(world.state.y_m[i]) - goal_y_m) <= scenario.mission.acceptance_radius_m
