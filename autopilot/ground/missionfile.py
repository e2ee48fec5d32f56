"""Mission files: QGroundControl ``.plan`` JSON and ``QGC WPL 110`` ``.waypoints`` text, read
into (and written from) one typed list of :class:`MissionFileItem`, plus the mission of a scenario.

The items are what the MAVLink mission protocol carries (MISSION_ITEM_INT): ``seq``, ``frame``
(MAV_FRAME), ``command`` (MAV_CMD), ``params`` 1-4, the position and ``autocontinue``. Item 0 is
home, as ArduPilot's mission protocol has it (item 0 is the home position; items 1..n the mission):

- a ``.waypoints`` file lists home as its line of index 0 (MAVProxy's and Mission Planner's
  files, read by pymavlink's ``mavwp``);
- a ``.plan`` file keeps home apart, in ``mission.plannedHomePosition`` ``[lat, lon, alt]``, and
  its ``mission.items`` (QGC "SimpleItem"s with ``params[7]`` = p1-p4, lat, lon, alt; ``null``
  meaning NaN) become items 1..n, as QGroundControl uploads them to ArduPilot.

Positions are WGS84 degrees and metres of altitude (SI here; the ``degE7`` of MISSION_ITEM_INT
appear only in :func:`to_wire` and :func:`from_wire`, with :class:`autopilot.mavlink.mission_items.MissionItemInt`, the wire's item). Only global
frames and MAV_FRAME_MISSION are accepted: a surface vessel's mission is on the chart.

A file that cannot be used raises :class:`MissionFileError`, whose ``str()`` is one line naming
the file, the line (``.waypoints``) or key (``.plan``) and the problem; the CLI prints it and
exits 2.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_items import MissionItemInt, degE7
from autopilot.scenario import Scenario, ScenarioError

WPL_HEADER = "QGC WPL 110"
WPL_FIELD_COUNT = 12
PLAN_FILE_TYPE = "Plan"

#: frames whose x / y are latitude / longitude (degrees; degE7 in the ``_INT`` messages)
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
#: frames a mission file may use: the global ones, and MAV_FRAME_MISSION for items with no position
MISSION_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
#: the frame of the scenario mission's waypoints, as ArduPilot and QGroundControl write them
WAYPOINT_FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
HOME_FRAME = mavlink.MAV_FRAME_GLOBAL


class MissionFileError(ScenarioError):
    """A mission file that cannot be used; ``str()`` is one line: ``FILE: WHERE: problem``
    (``where`` is ``line N`` or a ``.plan`` key). A kind of :class:`ScenarioError`, so the CLI
    prints it as one line and exits 2 like any other bad input file."""

    @property
    def where(self) -> str:
        return self.key


@dataclass(frozen=True, kw_only=True)
class MissionFileItem:
    """One mission item (MAVLink MISSION_ITEM_INT, in SI).

    ``params`` are param1-param4 (their meaning is the command's: for MAV_CMD_NAV_WAYPOINT,
    param1 hold time s, param2 acceptance radius m, param3 pass radius m, param4 yaw deg; NaN
    means "the vehicle's default"). ``lat_deg`` / ``lon_deg`` are WGS84 degrees (0 for an item
    without a position), ``alt_m`` metres in the item's frame (relative to home for
    MAV_FRAME_GLOBAL_RELATIVE_ALT)."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    autocontinue: bool = True
    current: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.seq < 65536:
            raise ValueError(f"seq must be in 0..65535, got {self.seq}")
        if self.frame not in MISSION_FRAMES:
            raise ValueError(f"frame {self.frame} is not a global frame or MAV_FRAME_MISSION")
        if self.command not in mavlink.enums["MAV_CMD"]:
            raise ValueError(f"command {self.command} is not a MAV_CMD")
        if len(self.params) != 4:
            raise ValueError(f"params must be param1-param4, got {len(self.params)} values")
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"position ({self.lat_deg}, {self.lon_deg}) deg is not a latitude/longitude")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"altitude must be finite, got {self.alt_m}")

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def is_nav_waypoint(self) -> bool:
        return self.command == mavlink.MAV_CMD_NAV_WAYPOINT and self.has_position

    @property
    def command_name(self) -> str:
        return mavlink.enums["MAV_CMD"][self.command].name


Mission = tuple[MissionFileItem, ...]


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------
def read_mission_file(path: str | Path) -> Mission:
    """Read a ``.plan`` or ``.waypoints`` file (told apart by content, not by name): item 0 is
    home. Raises :class:`MissionFileError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionFileError(path, "", "file not found") from None
    except IsADirectoryError:
        raise MissionFileError(path, "", "is a directory, not a mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(path, "", f"cannot be read ({exc})") from None
    head = text.lstrip()
    if head.startswith("QGC WPL"):
        return parse_waypoints(text, path=path)
    if head.startswith("{"):
        return parse_plan(text, path=path)
    raise MissionFileError(path, "line 1", f"not a mission file: expected the header {WPL_HEADER!r} "
                                           "or a QGroundControl .plan (JSON)")


def parse_waypoints(text: str, *, path: Path) -> Mission:
    """A ``QGC WPL 110`` text: the header line, then one line per item of 12 tab (or space)
    separated fields ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``;
    ``#`` comments and blank lines are skipped, as pymavlink's ``mavwp`` does."""
    lines = text.splitlines()
    items: list[MissionFileItem] = []
    header_seen = False
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"line {number}"
        if not header_seen:
            if line != WPL_HEADER:
                raise MissionFileError(path, where, f"expected the header {WPL_HEADER!r}, got {line[:40]!r}")
            header_seen = True
            continue
        fields = line.split()
        if len(fields) != WPL_FIELD_COUNT:
            raise MissionFileError(path, where, f"expected {WPL_FIELD_COUNT} fields (INDEX CURRENT FRAME COMMAND "
                                                f"P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE), got {len(fields)}")
        seq, current, frame, command = (_wpl_int(path, where, name, v) for name, v in
                                        zip(("INDEX", "CURRENT", "FRAME", "COMMAND"), fields[:4]))
        p1, p2, p3, p4, lat, lon, alt = (_wpl_float(path, where, name, v) for name, v in
                                         zip(("P1", "P2", "P3", "P4", "LAT", "LON", "ALT"), fields[4:11]))
        autocontinue = _wpl_int(path, where, "AUTOCONTINUE", fields[11])
        if seq != len(items):
            raise MissionFileError(path, where, f"INDEX {seq} is out of sequence (expected {len(items)})")
        items.append(_make_item(
            path, where, seq=seq, frame=frame, command=command, params=(p1, p2, p3, p4),
            lat_deg=lat, lon_deg=lon, alt_m=alt, autocontinue=autocontinue, current=current,
        ))
    if not header_seen:
        raise MissionFileError(path, "line 1", f"expected the header {WPL_HEADER!r}, the file is empty")
    if not items:
        raise MissionFileError(path, f"line {len(lines) + 1}", "no mission items: item 0 (home) is needed")
    return tuple(items)


def parse_plan(text: str, *, path: Path) -> Mission:
    """A QGroundControl ``.plan`` (JSON, ``fileType`` "Plan"): home from
    ``mission.plannedHomePosition``, then each ``mission.items[]`` SimpleItem."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(path, f"line {exc.lineno}", f"not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise MissionFileError(path, "", "a .plan file must be a JSON object")
    if data.get("fileType") != PLAN_FILE_TYPE:
        raise MissionFileError(path, "fileType", f"must be {PLAN_FILE_TYPE!r}, got {data.get('fileType')!r}")
    mission = data.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(path, "mission", "is required and must be an object")
    home = mission.get("plannedHomePosition")
    if (not isinstance(home, list) or len(home) != 3
            or not all(_is_number(v) for v in home)):
        raise MissionFileError(path, "mission.plannedHomePosition",
                               f"must be [lat_deg, lon_deg, alt_m], got {home!r}")
    items = [_make_item(path, "mission.plannedHomePosition", seq=0, frame=HOME_FRAME,
                        command=mavlink.MAV_CMD_NAV_WAYPOINT, params=(0.0, 0.0, 0.0, 0.0),
                        lat_deg=float(home[0]), lon_deg=float(home[1]), alt_m=float(home[2]),
                        autocontinue=1, current=1)]
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(path, "mission.items", "is required and must be an array")
    for i, raw in enumerate(raw_items):
        key = f"mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionFileError(path, key, "must be an object")
        kind = raw.get("type", "SimpleItem")
        if kind != "SimpleItem":
            raise MissionFileError(path, f"{key}.type", f"{kind!r} items (surveys, patterns) are not supported; "
                                                        "only 'SimpleItem'")
        for name in ("command", "frame"):
            if not _is_int(raw.get(name)):
                raise MissionFileError(path, f"{key}.{name}", f"must be an integer, got {raw.get(name)!r}")
        params = raw.get("params")
        if (not isinstance(params, list) or len(params) != 7
                or not all(v is None or _is_number(v) for v in params)):
            raise MissionFileError(path, f"{key}.params", f"must be 7 numbers or null, got {params!r}")
        autocontinue = raw.get("autoContinue", True)
        if not isinstance(autocontinue, bool):
            raise MissionFileError(path, f"{key}.autoContinue", f"must be true or false, got {autocontinue!r}")
        p = [math.nan if v is None else float(v) for v in params]
        items.append(_make_item(
            path, key, seq=len(items), frame=raw["frame"], command=raw["command"],
            params=(p[0], p[1], p[2], p[3]),
            lat_deg=0.0 if math.isnan(p[4]) else p[4], lon_deg=0.0 if math.isnan(p[5]) else p[5],
            alt_m=0.0 if math.isnan(p[6]) else p[6], autocontinue=int(autocontinue), current=0,
        ))
    return tuple(items)


def _make_item(path: Path, where: str, *, seq: int, frame: int, command: int,
               params: tuple[float, float, float, float], lat_deg: float, lon_deg: float, alt_m: float,
               autocontinue: int, current: int) -> MissionFileItem:
    if autocontinue not in (0, 1):
        raise MissionFileError(path, where, f"AUTOCONTINUE must be 0 or 1, got {autocontinue}")
    if current not in (0, 1):
        raise MissionFileError(path, where, f"CURRENT must be 0 or 1, got {current}")
    if frame not in MISSION_FRAMES:
        name = mavlink.enums["MAV_FRAME"][frame].name if frame in mavlink.enums["MAV_FRAME"] else "unknown"
        raise MissionFileError(path, where, f"frame {frame} ({name}) is not supported: use a global frame "
                                            "(0, 3, 5, 6, 10, 11) or MAV_FRAME_MISSION (2)")
    if command not in mavlink.enums["MAV_CMD"]:
        raise MissionFileError(path, where, f"command {command} is not a MAV_CMD")
    if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m)):
        raise MissionFileError(path, where, "latitude, longitude and altitude must be finite numbers")
    if frame in GLOBAL_FRAMES and not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        raise MissionFileError(path, where, f"({lat_deg:g}, {lon_deg:g}) is not a latitude/longitude in degrees")
    if frame not in GLOBAL_FRAMES and (lat_deg or lon_deg):
        raise MissionFileError(path, where, f"an item in frame {frame} has no position, but LAT/LON are given")
    return MissionFileItem(seq=seq, frame=frame, command=command, params=params, lat_deg=lat_deg, lon_deg=lon_deg,
                       alt_m=alt_m, autocontinue=bool(autocontinue), current=bool(current))


def _wpl_int(path: Path, where: str, name: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise MissionFileError(path, where, f"{name} must be an integer, got {value!r}") from None


def _wpl_float(path: Path, where: str, name: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise MissionFileError(path, where, f"{name} must be a number, got {value!r}") from None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# ------------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------------
def format_waypoints(items: Sequence[MissionFileItem]) -> str:
    """The ``QGC WPL 110`` text of a mission (pymavlink ``mavwp.save``'s layout, positions with
    8 decimals: about a millimetre)."""
    out = [WPL_HEADER]
    for it in items:
        p1, p2, p3, p4 = (_wpl_number(v, 6) for v in it.params)
        out.append("\t".join([
            str(it.seq), str(int(it.current)), str(it.frame), str(it.command), p1, p2, p3, p4,
            _wpl_number(it.lat_deg, 8), _wpl_number(it.lon_deg, 8), _wpl_number(it.alt_m, 6),
            str(int(it.autocontinue)),
        ]))
    return "\n".join(out) + "\n"


def format_plan(items: Sequence[MissionFileItem], *, cruise_speed_mps: float = 7.7) -> str:
    """A QGroundControl ``.plan`` of a mission whose item 0 is home (ArduPilot Rover)."""
    if not items:
        raise ValueError("a .plan needs item 0 (home)")
    home, rest = items[0], items[1:]
    plan_items = []
    for jump_id, it in enumerate(rest, start=1):
        params = [None if math.isnan(v) else v for v in it.params]
        plan_items.append({
            "autoContinue": it.autocontinue, "command": it.command, "doJumpId": jump_id, "frame": it.frame,
            "params": params + [it.lat_deg, it.lon_deg, it.alt_m], "type": "SimpleItem",
        })
    plan = {
        "fileType": PLAN_FILE_TYPE, "groundStation": "fleetpilot", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "cruiseSpeed": cruise_speed_mps, "firmwareType": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            "hoverSpeed": 0, "vehicleType": mavlink.MAV_TYPE_SURFACE_BOAT, "version": 2,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_m], "items": plan_items,
        },
    }
    return json.dumps(plan, indent=4) + "\n"


def write_mission_file(path: str | Path, items: Sequence[MissionFileItem]) -> None:
    """Write ``.plan`` for a name ending in ``.plan``, else ``QGC WPL 110``."""
    path = Path(path)
    text = format_plan(items) if path.suffix == ".plan" else format_waypoints(items)
    path.write_text(text, encoding="utf-8")


def _wpl_number(value: float, decimals: int) -> str:
    return "nan" if math.isnan(value) else f"{value:.{decimals}f}"


# ------------------------------------------------------------------------------------------------
# A scenario's mission, and the link's MISSION_ITEM_INT
# ------------------------------------------------------------------------------------------------
def scenario_mission(scenario: Scenario) -> Mission:
    """The leader's mission of a scenario: item 0 home at the leader's start, then one
    MAV_CMD_NAV_WAYPOINT per ``mission.waypoints_xy_m`` (local metres converted to WGS84 with
    the scenario's ``world.origin``), acceptance radius ``mission.acceptance_radius_m`` in param2."""
    geo = scenario.world.origin
    lat0, lon0 = geo.to_latlon_deg(*scenario.leader.xy_m)
    items = [MissionFileItem(seq=0, frame=HOME_FRAME, command=mavlink.MAV_CMD_NAV_WAYPOINT,
                         lat_deg=lat0, lon_deg=lon0, current=True)]
    for x_m, y_m in scenario.mission.waypoints_xy_m:
        lat, lon = geo.to_latlon_deg(x_m, y_m)
        items.append(MissionFileItem(
            seq=len(items), frame=WAYPOINT_FRAME, command=mavlink.MAV_CMD_NAV_WAYPOINT,
            params=(0.0, scenario.mission.acceptance_radius_m, 0.0, 0.0), lat_deg=lat, lon_deg=lon,
        ))
    return tuple(items)


def renumbered(items: Iterable[MissionFileItem]) -> Mission:
    """The items with ``seq`` 0, 1, 2, ... in order."""
    return tuple(replace(it, seq=i) for i, it in enumerate(items))


def to_wire(item: MissionFileItem) -> MissionItemInt:
    """The item as the mission protocol carries it (latitude / longitude in degE7)."""
    return MissionItemInt(seq=item.seq, frame=item.frame, command=item.command, current=int(item.current),
                          autocontinue=int(item.autocontinue), param1=item.params[0], param2=item.params[1],
                          param3=item.params[2], param4=item.params[3], x=degE7(item.lat_deg),
                          y=degE7(item.lon_deg), z=float(item.alt_m))


def from_wire(item: MissionItemInt) -> MissionFileItem:
    """A wire item as a file item; raises ValueError for an item this module cannot represent
    (a local frame, an unknown command)."""
    return MissionFileItem(
        seq=item.seq, frame=item.frame, command=item.command,
        params=(float(item.param1), float(item.param2), float(item.param3), float(item.param4)),
        lat_deg=item.lat_deg, lon_deg=item.lon_deg, alt_m=float(item.z),
        autocontinue=bool(item.autocontinue), current=bool(item.current),
    )
