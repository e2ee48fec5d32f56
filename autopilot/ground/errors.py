"""What the ground station's operations raise: :class:`GcsError` (one line), :class:`Refused`
(the vessel answered no), :class:`NoResponse` (no answer within the timeouts and retries),
:class:`VesselNotFound` (no heartbeat)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink


class GcsError(Exception):
    """A ground-station operation that did not succeed; ``str()`` is one line."""


class Refused(GcsError):
    """The vessel answered no (a MISSION_ACK error or a COMMAND_ACK other than ACCEPTED)."""

    def __init__(self, sysid: int, what: str, result: str) -> None:
        self.sysid, self.what, self.result = sysid, what, result
        super().__init__(f"vessel {sysid} refused {what}: {result}")


class NoResponse(GcsError):
    """The vessel did not answer within the timeouts and retries."""


class VesselNotFound(GcsError):
    """No heartbeat from the vessel (or from any vessel) in time."""


def enum_name(enum: str, value: int) -> str:
    """The name of a MAVLink enum's value (``enum_name("MAV_RESULT", 4)`` is
    ``MAV_RESULT_FAILED``), or ``"<enum> <value>"`` for a value the dialect does not name."""
    entry = mavlink.enums[enum].get(value)
    return entry.name if entry is not None else f"{enum} {value}"
