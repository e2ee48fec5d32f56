"""The formation's shape over the peer link (issue 13): the leader's command to its followers.

**The message.** NAMED_VALUE_FLOAT ``FORM_SCL`` (value = the scale, (0, 1]) and NAMED_VALUE_FLOAT
``FORM_COL`` (value = the blend to the column, [0, 1]), both with ``time_boot_ms`` = the
leader's vessel clock (simulation time in SITL), to the fleet (Link.PEER, To.FLEET) on the same
link as the leader's route, so that they also travel by radio and by relay
(:mod:`autopilot.vessel.relay` relays them as it relays the route's announcement).

**Leader** (:class:`ShapeBroadcast`, a service on the vessel's clock): both every
:data:`SHAPE_PERIOD_S` of vessel time, and at once when the shape's name changes ("V",
"V to column", "column").

**Follower** (:func:`take_shape`): the two values from the leader's sysid only (directly or
relayed), into its :class:`autopilot.formation.shape_track.ShapeTrack` (rates by differencing
over the leader's stamps); nothing heard: the open-water V.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.shape_track import ShapeTrack
from autopilot.mavlink import telemetry
from autopilot.mavlink.telemetry import FORM_COLUMN_NAME, FORM_SCALE_NAME, SHAPE_NAMES
from autopilot.vessel.output import CoreOutput, Link, To

if TYPE_CHECKING:
    from autopilot.formation.follower import Follower
    from autopilot.vessel.core import VesselCore

#: The leader sends the shape this often, s of its vessel clock.
SHAPE_PERIOD_S = 1.0


class ShapeBroadcast:
    """The leader's shape to the fleet (see the module's docstring); ``next_timer`` /
    ``handle_timer(out, now)`` on the vessel's clock (:attr:`VesselCore.clock_services`)."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core
        self._next_s: float | None = None
        self._sent_name: str | None = None

    def next_timer(self) -> float:
        """Due at once on a change of the shape's name, else on the 1 s grid."""
        if self._next_s is None or self.core.pilot.leader.shape.name != self._sent_name:
            return float("-inf")
        return self._next_s

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        """Send the shape if due at ``now`` (the vessel's clock, s)."""
        if now < self.next_timer():
            return
        shape = self.core.pilot.leader.shape
        self._sent_name = shape.name
        self._next_s = now + SHAPE_PERIOD_S
        out.send(Link.PEER, telemetry.named_value_float(name=FORM_SCALE_NAME, value=shape.scale, time_s=now), To.FLEET)
        out.send(Link.PEER, telemetry.named_value_float(name=FORM_COLUMN_NAME, value=shape.column, time_s=now),
                 To.FLEET)


def take_shape(follower: "Follower | None", msg: mavlink.MAVLink_message, from_leader: bool) -> bool:
    """A NAMED_VALUE_FLOAT heard on the peer link: the leader's (``from_leader``) shape values into
    a follower's :attr:`Follower.shape_track`; anything else ignored. False for a shape value
    out of its range (the caller counts it as an invalid peer message)."""
    name = msg.name
    if follower is None or not from_leader or name not in SHAPE_NAMES:
        return True
    track: ShapeTrack = follower.shape_track
    time_s = msg.time_boot_ms * 1e-3
    if name == FORM_SCALE_NAME:
        return track.heard(scale=float(msg.value), time_s=time_s)
    return track.heard(column=float(msg.value), time_s=time_s)
