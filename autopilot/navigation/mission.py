"""The vessel's mission as the helm flies it: the items of the mission protocol (item 0 home,
as ArduPilot has it) judged against the chart, and their waypoints in local metres (x east,
y north, from the chart's origin).

:class:`ChartRules` is what the mission server (:mod:`autopilot.mavlink.mission_server`) asks:

| problem | MAV_MISSION_RESULT |
|---|---|
| more than MAX_ITEMS items | NO_SPACE |
| a command other than NAV_WAYPOINT (16) | UNSUPPORTED |
| a frame other than GLOBAL(_INT) / GLOBAL_RELATIVE_ALT(_INT) | UNSUPPORTED_FRAME |
| latitude off the chart, or any waypoint on land | INVALID_PARAM5_X (x is latitude) |
| longitude off the chart | INVALID_PARAM6_Y (y is longitude) |
| an item out of sequence | INVALID_SEQUENCE |
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_items import MissionItemInt
from autopilot.mavlink.mission_server import MAX_ITEMS, MissionRefusal
from autopilot.navigation.chart import Chart

GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
})
SUPPORTED_COMMANDS = frozenset({mavlink.MAV_CMD_NAV_WAYPOINT})
Point = tuple[float, float]


def check_item(item: MissionItemInt, chart: Chart) -> Point | None:
    """Validate one item; its local position (None for item 0, home, which the vehicle sets
    itself). Raises :class:`MissionRefusal` with the result code and the reason."""
    if item.frame not in GLOBAL_FRAMES:
        raise MissionRefusal(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                             f"item {item.seq}: frame {item.frame} unsupported (use GLOBAL_RELATIVE_ALT_INT)")
    if item.seq == 0:
        return None
    if item.command not in SUPPORTED_COMMANDS:
        raise MissionRefusal(mavlink.MAV_MISSION_UNSUPPORTED,
                             f"item {item.seq}: command {item.command} unsupported (only NAV_WAYPOINT)")
    xy = chart.local_of(item.lat_deg, item.lon_deg)
    x_min, x_max, y_min, y_max = chart.extent_xy_m
    if not y_min <= xy[1] < y_max:
        raise MissionRefusal(mavlink.MAV_MISSION_INVALID_PARAM5_X,
                             f"item {item.seq}: latitude {item.lat_deg:.6f} is off the chart")
    if not x_min <= xy[0] < x_max:
        raise MissionRefusal(mavlink.MAV_MISSION_INVALID_PARAM6_Y,
                             f"item {item.seq}: longitude {item.lon_deg:.6f} is off the chart")
    if chart.is_land(xy):
        raise MissionRefusal(mavlink.MAV_MISSION_INVALID_PARAM5_X,
                             f"item {item.seq}: waypoint ({xy[0]:.0f}, {xy[1]:.0f}) m is on land")
    return xy


@dataclass(frozen=True, kw_only=True)
class Mission:
    """A valid mission: the items as received (item 0 the uploaded home, ignored) and the
    waypoints of items 1.. in local metres. ``version`` increases with every commit."""

    items: tuple[MissionItemInt, ...] = ()
    waypoints_xy_m: tuple[Point, ...] = ()
    version: int = 0

    @property
    def count(self) -> int:
        """Items including home (what MISSION_COUNT reports); 0 for no mission at all."""
        return len(self.items)

    @property
    def has_waypoints(self) -> bool:
        return len(self.waypoints_xy_m) > 0

    def to_items_json(self) -> list[dict[str, Any]]:
        return [item.to_dict() for item in self.items]


def build_mission(items: list[MissionItemInt], chart: Chart, *, version: int) -> Mission:
    """Validate every item (in sequence) and make a :class:`Mission`; raises MissionRefusal."""
    if len(items) > MAX_ITEMS:
        raise MissionRefusal(mavlink.MAV_MISSION_NO_SPACE, f"{len(items)} items: at most {MAX_ITEMS} fit")
    waypoints = []
    for i, item in enumerate(items):
        if item.seq != i:
            raise MissionRefusal(mavlink.MAV_MISSION_INVALID_SEQUENCE, f"item {i} has seq {item.seq}")
        xy = check_item(item, chart)
        if xy is not None:
            waypoints.append(xy)
    return Mission(items=tuple(items), waypoints_xy_m=tuple(waypoints), version=version)


def mission_from_json(items_json: list[dict[str, Any]], chart: Chart, *, version: int) -> Mission:
    """A stored mission re-validated against today's chart; raises MissionRefusal or
    (malformed file) KeyError/TypeError/ValueError."""
    return build_mission([MissionItemInt.from_dict(d) for d in items_json], chart, version=version)


@dataclass(frozen=True)
class ChartRules:
    """The mission server's rules for a vessel on ``chart`` (see the module's table)."""

    chart: Chart

    def check_item(self, item: MissionItemInt) -> Point | None:
        return check_item(item, self.chart)

    def build(self, items: list[MissionItemInt], *, version: int) -> Mission:
        return build_mission(items, self.chart, version=version)
