"""The Rover mode table: flight modes with ArduPilot Rover's custom_mode numbers, their names,
and the HEARTBEAT flags a ground station reads. The one definition used by the vessel, the
ground station, the MQTT bridge and the simulator; the station-keeping law that HOLD uses is
:func:`autopilot.navigation.setpoint.station_keeping_setpoint`.

| mode | custom_mode | what the vessel does |
|---|---|---|
| HOLD | 4 | keeps station where it entered HOLD (see :func:`station_keeping_setpoint`) |
| LOITER | 5 | the same station keeping (ArduPilot's boats loiter to hold position) |
| FOLLOW | 6 | keeps its formation slot (issue 5); with no leader data it keeps station and says so |
| AUTO | 10 | plans the route through the mission's waypoints, then follows it; HOLD at the end |
| RTL | 11 | plans a route home (mission item 0) and follows it; HOLD there |
| GUIDED | 15 | accepted; keeps station (no guided target source yet) |

Every other Rover mode is in :data:`ROVER_MODE_NAMES` for display only (a vessel refuses it).

HEARTBEAT (ArduPilot Rover's convention, GCS_Mavlink.cpp): ``base_mode`` always has
CUSTOM_MODE_ENABLED, plus GUIDED_ENABLED in the autopilot modes (all of the above), plus
SAFETY_ARMED when armed; ``system_status`` STANDBY disarmed, ACTIVE armed, CRITICAL during a
failsafe.
"""

from __future__ import annotations

import enum
import types
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink


class Mode(enum.IntEnum):
    """The modes this vessel flies, by their Rover ``custom_mode`` numbers (ArduPilot Rover, mode.h)."""

    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    AUTO = 10
    RTL = 11
    GUIDED = 15


#: Every ArduPilot Rover mode's ``custom_mode`` number and name (Rover's mode.h ``Mode::Number``),
#: for display and for selecting a mode by name; the vessel flies only :class:`Mode`.
ROVER_MODE_NAMES: Mapping[int, str] = types.MappingProxyType({
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE", 8: "DOCK",
    9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING",
})
#: The inverse of :data:`ROVER_MODE_NAMES`: a Rover mode's ``custom_mode`` number by its name.
ROVER_MODE_NUMBERS: Mapping[str, int] = types.MappingProxyType({n: k for k, n in ROVER_MODE_NAMES.items()})

#: Modes that ground stations may select with DO_SET_MODE / SET_MODE.
SELECTABLE_MODES = frozenset(Mode)
#: Modes in which the autopilot steers (GUIDED_ENABLED in base_mode): all of ours.
AUTOPILOT_MODES = frozenset(Mode)


def base_mode_flags(*, mode: Mode, armed: bool) -> int:
    """HEARTBEAT ``base_mode`` as ArduPilot sets it."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in AUTOPILOT_MODES:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def system_status(*, armed: bool, failsafe: bool) -> int:
    """HEARTBEAT ``system_status``."""
    if failsafe:
        return mavlink.MAV_STATE_CRITICAL
    return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY


def mode_name(custom_mode: int | None) -> str:
    """Rover's name of a ``custom_mode``: "MODE(n)" for a number Rover does not have, "-" for
    none (nothing heard yet)."""
    if custom_mode is None:
        return "-"
    return ROVER_MODE_NAMES.get(custom_mode, f"MODE({custom_mode})")


def mode_number(name: str) -> int:
    """Rover's ``custom_mode`` number of a mode name (e.g. "FOLLOW" -> 6); raises ValueError
    for a name Rover does not have."""
    try:
        return ROVER_MODE_NUMBERS[name]
    except KeyError:
        raise ValueError(f"unknown Rover mode {name!r} (one of {', '.join(ROVER_MODE_NUMBERS)})") from None
