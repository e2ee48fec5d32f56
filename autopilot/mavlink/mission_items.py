"""The mission item as the wire carries it: one definition for the vehicle's mission server,
the upload client (ground station and the leader's route to its followers) and the state
directory.

:class:`MissionItemInt` is MISSION_ITEM_INT's content: ``x`` latitude and ``y`` longitude in
degE7 integers, ``z`` altitude in metres (ignored on the water), params 1-4 as the command
defines them. The deprecated float MISSION_ITEM is converted at this boundary, both ways.
Mission *files* (QGroundControl plans, ``.waypoints``) have their own, SI item,
:class:`autopilot.ground.missionfile.MissionFileItem`, which converts to and from this one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

#: Raised (by the vehicle's mission server) for an item it cannot take: see
#: :class:`autopilot.mavlink.mission_server.MissionRefusal`.


def degE7(angle_deg: float) -> int:
    """Degrees to MAVLink's degE7 integer (rounded)."""
    return int(round(angle_deg * 1e7))


@dataclass(frozen=True, kw_only=True)
class MissionItemInt:
    """One mission item as the _INT messages carry it (x = latitude degE7, y = longitude degE7,
    z = altitude m, ignored on the water)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> "MissionItemInt":
        """From MISSION_ITEM_INT or (legacy, float degrees) MISSION_ITEM; raises
        :class:`NonFiniteField` for NaN or infinity in any of params 1-4, x, y, z."""
        for index, name in enumerate(FLOAT_FIELDS, start=1):
            if not math.isfinite(getattr(msg, name)):
                raise NonFiniteField(index, f"item {msg.seq}: {name} is not a finite number")
        if msg.get_type() == "MISSION_ITEM":
            x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), current=int(msg.current),
                   autocontinue=int(msg.autocontinue), param1=float(msg.param1), param2=float(msg.param2),
                   param3=float(msg.param3), param4=float(msg.param4), x=x, y=y, z=float(msg.z))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "MissionItemInt":
        return cls(**{k: data[k] for k in cls.__dataclass_fields__})


    def to_message(self, *, target_system: int, target_component: int, as_int: bool = True,
                   mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> mavlink.MAVLink_message:
        """MISSION_ITEM_INT (``as_int``) or the deprecated float MISSION_ITEM of this item."""
        if as_int:
            return mavlink.MAVLink_mission_item_int_message(
                target_system, target_component, self.seq, self.frame, self.command, self.current,
                self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
                self.z, mission_type)
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.lat_deg,
            self.lon_deg, self.z, mission_type)


#: A mission item's fields in MAV_MISSION_INVALID_PARAM1..7's order (x, y: the _INT's integers
#: are always finite; the legacy MISSION_ITEM's floats may not be).
FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "x", "y", "z")


class NonFiniteField(ValueError):
    """A mission item with NaN or infinity in a field: ``index`` 1-7 is its place in
    :data:`FLOAT_FIELDS` (MAV_MISSION_INVALID_PARAM<index>)."""

    def __init__(self, index: int, reason: str) -> None:
        super().__init__(reason)
        self.index = index


def home_item(*, lat_deg: float, lon_deg: float) -> MissionItemInt:
    """Item 0 as the vehicle reports it: its home."""
    return MissionItemInt(seq=0, frame=mavlink.MAV_FRAME_GLOBAL, command=mavlink.MAV_CMD_NAV_WAYPOINT,
                          x=degE7(lat_deg), y=degE7(lon_deg))
