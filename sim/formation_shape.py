"""The formation's shape as the simulator overhears it: the leader commands its followers' shape
(issue 13) with two NAMED_VALUE_FLOATs on the air, ``FORM_SCL`` (the scale, in (0, 1]) and
``FORM_COL`` (the blend from the V to the column, in [0, 1]); the simulator's ground truth takes
the same two from the frames the leader puts on the radio and holds them in the world
(:meth:`sim.world.World.set_shape`), so that the slot errors of ``trajectory.csv`` are to the
slots the followers were told to keep.

Both simulators call :func:`overhear_shape` for every vessel message they put on the air: the UDP
lockstep (:mod:`sim.lockstep`, a decoded frame) and the in-process fleet (:mod:`sim.inprocess`,
the message its sender encodes). Only the leader's own messages count (its sysid, as sender and
in the frame's header); a relayed copy (a follower's TUNNEL) is the same command heard again.
No shape heard yet: the open-water V (:data:`autopilot.formation.slots.OPEN_WATER`). The shape's
rates are not kept: the ground truth needs where the slots are, not how fast they move.
"""

from __future__ import annotations

import dataclasses

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.telemetry import FORM_COLUMN_NAME, FORM_SCALE_NAME
from sim.world import World

_FIELDS = {FORM_SCALE_NAME: "scale", FORM_COLUMN_NAME: "column"}


def overhear_shape(world: World, sender_sysid: int, msg: mavlink.MAVLink_message) -> bool:
    """Take the leader's FORM_SCL or FORM_COL from ``msg`` (a message ``sender_sysid`` put on the
    air) into ``world``'s shape; True if the world's shape changed. A value outside its range
    (or not finite) is refused and counted (``world.shape_refused``, in sim-summary.json's
    counters): the leader never sends one, so it is a fault to see, but not one to stop the
    simulator for."""
    if msg.get_type() != "NAMED_VALUE_FLOAT" or sender_sysid != world.scenario.leader.sysid:
        return False
    if msg.get_srcSystem() != sender_sysid:
        return False
    name = msg.name.decode("ascii", errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
    field = _FIELDS.get(name.rstrip("\x00"))
    if field is None:
        return False
    value = float(msg.value)
    if getattr(world.shape, field) == value:
        return False
    try:
        shape = dataclasses.replace(world.shape, **{field: value})  # FormationShape checks the range
    except ValueError:
        world.shape_refused += 1
        return False
    world.set_shape(shape)
    return True
