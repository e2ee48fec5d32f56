"""Who may change what a vessel does: the ground stations (issue 11), after ArduPilot's
``SYSID_MYGCS``.

A command that changes the vessel, a mission upload or clear and a PARAM_SET are taken only from
the parameter ``SYSID_MYGCS`` (default 255) or from the ground side's system ids
:data:`GROUND_SYSIDS` (245-255: 255 QGroundControl, MAVProxy, ``fleetpilot gcs`` and the
launcher's ground station; 245 the MQTT bridge). Requests that only ask for messages
(:data:`READ_ONLY_COMMANDS`) are answered for anyone. Without MAVLink 2 signing a system id is
only a claim: these rules keep a stray or curious sender off the vessel, not a forger.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: The ground side's MAVLink system ids (the bridge's 245 up to the usual GCS's 255).
GROUND_SYSIDS = range(245, 256)
#: Commands anyone may send: they only ask for messages.
READ_ONLY_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                mavlink.MAV_CMD_GET_HOME_POSITION, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})


def sender_may_command(src_sysid: int, *, mygcs_sysid: int) -> bool:
    """A command that changes the vessel is taken from ``src_sysid`` (see the module's docstring)."""
    return src_sysid == mygcs_sysid or src_sysid in GROUND_SYSIDS


class CommandSenders:
    """The systems that may command the vessel now (a live view of ``SYSID_MYGCS``): ``in`` and
    iteration, as the mission server's ``accept_from`` takes them."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core

    def __contains__(self, sysid: object) -> bool:
        return isinstance(sysid, int) and sender_may_command(sysid, mygcs_sysid=int(self.core.params["SYSID_MYGCS"]))

    def __iter__(self) -> Iterator[int]:
        return iter(sorted({*GROUND_SYSIDS, int(self.core.params["SYSID_MYGCS"])}))
