"""The fleet's identity: a random 64-bit id per launch that the launcher gives every vessel it
starts (``fleetpilot vessel --fleet-id HEX``) and that each vessel reports in AUTOPILOT_VERSION's
``uid``. Before it uploads, arms or starts anything, the launcher's ground station asks every
vessel for its AUTOPILOT_VERSION (REQUEST_MESSAGE) and talks only to a fleet whose every vessel
answers with the launch's id (:func:`check_fleet`): a vessel of another fleet on the same ports
is never flown by this launcher.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.errors import GcsError

#: how long a vessel has to answer the identity request, wall s
IDENTITY_TIMEOUT_S = 5.0
FLEET_ID_HEX_DIGITS = 16


class ForeignFleet(GcsError):
    """A vessel answered with another fleet's id (or none)."""


def new_fleet_id() -> int:
    """A random non-zero 64-bit fleet id (0 means "no fleet id")."""
    return secrets.randbits(64) or 1


def format_fleet_id(fleet_id: int) -> str:
    return f"{fleet_id:0{FLEET_ID_HEX_DIGITS}x}"


def parse_fleet_id(text: str) -> int:
    """A fleet id from 1-16 hex digits; ValueError otherwise."""
    if not 1 <= len(text) <= FLEET_ID_HEX_DIGITS or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise ValueError(f"must be 1-{FLEET_ID_HEX_DIGITS} hex digits, got {text!r}")
    return int(text, 16)


async def check_fleet(gcs, sysids: Sequence[int], *, fleet_id: int, timeout_s: float = IDENTITY_TIMEOUT_S) -> None:
    """Every vessel of ``sysids`` reports ``fleet_id`` in AUTOPILOT_VERSION's uid; raises
    :class:`ForeignFleet` naming the first that does not (or :class:`NoResponse`)."""

    for sysid in sysids:  # one at a time: the first stranger is the error (a few ms per vessel)
        msg = await gcs.request_message(sysid, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION",
                                        timeout_s=timeout_s)
        if int(msg.uid) != fleet_id:
            raise ForeignFleet(f"vessel {sysid} belongs to another fleet (fleet id {format_fleet_id(int(msg.uid))}, "
                               f"this launch's {format_fleet_id(fleet_id)}): nothing sent to it")
