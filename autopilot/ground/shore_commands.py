"""Shore commands from ``fleetpilot/<fleet>/cmd``: JSON ``{"id": any, "cmd": "hold"|"start",
"sysid": N}`` read and checked (:func:`parse_command`), and the COMMAND_LONGs that carry one
out (:func:`command_plan`). Pure functions; the bridge sends them and acknowledges.
"""

from __future__ import annotations

import json
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Mode

COMMANDS = ("hold", "start")
_COMMAND_KEYS = frozenset({"id", "cmd", "sysid"})

class CommandError(ValueError):
    """A shore command that cannot be carried out; ``str()`` says what is wrong; ``command_id``
    is the command's ``id`` if one could be read."""

    def __init__(self, problem: str, *, command_id: Any = None) -> None:
        super().__init__(problem)
        self.command_id = command_id


@dataclass(frozen=True, kw_only=True)
class ShoreCommand:
    """A valid command from ``fleetpilot/<fleet>/cmd``; ``id`` is echoed in the ack."""

    id: Any
    cmd: str
    sysid: int


def parse_command(payload: bytes, *, sysids: Collection[int]) -> ShoreCommand:
    """Read ``{"id": any, "cmd": "hold"|"start", "sysid": N}``; ``sysids`` are the fleet's
    vessels. Raises :class:`CommandError` naming the problem (not JSON, not an object, an
    unknown key, a missing or unknown ``cmd``, a missing, non-integer or unknown ``sysid``)."""
    try:
        data = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CommandError(f"must be a JSON object {{\"id\", \"cmd\", \"sysid\"}}, got {type(data).__name__}")
    command_id = data.get("id")
    unknown = sorted(set(data) - _COMMAND_KEYS)
    if unknown:
        raise CommandError(f"unknown key {unknown[0]!r} (known: cmd, id, sysid)", command_id=command_id)
    cmd = data.get("cmd")
    if cmd is None:
        raise CommandError("missing \"cmd\" (one of: hold, start)", command_id=command_id)
    if not isinstance(cmd, str) or cmd not in COMMANDS:
        raise CommandError(f"unknown cmd {cmd!r} (one of: hold, start)", command_id=command_id)
    sysid = data.get("sysid")
    if sysid is None:
        raise CommandError("missing \"sysid\" (the target vessel)", command_id=command_id)
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise CommandError(f"sysid must be an integer, got {json.dumps(sysid)}", command_id=command_id)
    if sysid not in sysids:
        known = ", ".join(map(str, sorted(sysids))) or "none yet"
        raise CommandError(f"sysid {sysid} is not a vessel of this fleet (known: {known})", command_id=command_id)
    return ShoreCommand(id=command_id, cmd=cmd, sysid=sysid)


def command_plan(command: ShoreCommand, *, leader_sysid: int | None) -> tuple[tuple[int, tuple[float, ...]], ...]:
    """The COMMAND_LONGs (command, params) that carry out a shore command, in order. ``hold``:
    DO_SET_MODE HOLD. ``start``: the leader (or any vessel when the leader is unknown, i.e.
    without a scenario) DO_SET_MODE AUTO then MISSION_START, as MAVSDK's ``start_mission``
    does; a follower DO_SET_MODE FOLLOW. DO_SET_MODE's param1 1 is MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    param2 Rover's ``custom_mode``."""
    custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if command.cmd == "hold":
        return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.HOLD))),)
    if leader_sysid is None or command.sysid == leader_sysid:
        return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.AUTO))), (mavlink.MAV_CMD_MISSION_START, ()))
    return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.FOLLOW))),)
