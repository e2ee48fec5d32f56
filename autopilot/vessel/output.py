"""What the vessel core gives its adapter: the messages to send, by link and destination, the
planning jobs to run off the event loop and the lines for the process's log.

The core and its services never send: they append :class:`Transmit` records to a
:class:`CoreOutput`, which the adapter (:mod:`autopilot.vessel.process`, or an in-process
fleet) maps to sockets and addresses, encoding each message once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address

if TYPE_CHECKING:
    from autopilot.vessel.core import PlanJob
    from autopilot.vessel.link_signing import SigningChange


class Link(enum.Enum):
    """The vessel's three links."""

    SIM = "sim"    # the simulator (HIL)
    GCS = "gcs"    # ground stations
    PEER = "peer"  # the other vessels of the fleet


class To(enum.Enum):
    """Destinations the adapter resolves (besides a plain Address, "reply to it", and PeerId)."""

    SIMULATOR = "simulator"        # the SIM link's remote (the adapter knows the address)
    GROUND_STATIONS = "gcs-all"    # every ground station the core sends telemetry to (VesselCore.ground_stations)
    FLEET = "fleet"                # every other vessel of the scenario (the peer broadcast)


@dataclass(frozen=True, slots=True)
class PeerId:
    """One other vessel of the fleet, by its MAVLink system id (its peer port)."""

    sysid: int


Destination = Address | To | PeerId


class Transmit(NamedTuple):
    """One message (a pymavlink message object; the adapter encodes it) for a link's
    destination. Immutable; a named tuple because the lockstep's hot path makes several per
    step (a frozen dataclass costs ten times as much to build)."""

    link: Link
    message: mavlink.MAVLink_message
    to: Destination


class CoreOutput:
    """What one call of the core produced, in order: ``transmits``, ``plan_jobs``, ``log_lines``,
    and ``signing``: a new signing key (or none) for every link, applied before the transmits
    (keyword-only; a plain slotted class: one is built per message the core takes)."""

    __slots__ = ("transmits", "plan_jobs", "log_lines", "signing")

    def __init__(self, *, transmits: list[Transmit] | None = None, plan_jobs: list["PlanJob"] | None = None,
                 log_lines: list[str] | None = None, signing: "SigningChange | None" = None) -> None:
        self.transmits: list[Transmit] = [] if transmits is None else transmits
        self.plan_jobs: list["PlanJob"] = [] if plan_jobs is None else plan_jobs
        self.log_lines: list[str] = [] if log_lines is None else log_lines
        self.signing = signing

    def __repr__(self) -> str:
        return f"CoreOutput(transmits={self.transmits!r}, plan_jobs={self.plan_jobs!r}, log_lines={self.log_lines!r}, signing={self.signing!r})"

    def extend(self, other: "CoreOutput") -> None:
        self.transmits.extend(other.transmits)
        self.plan_jobs.extend(other.plan_jobs)
        self.log_lines.extend(other.log_lines)
        if other.signing is not None:
            self.signing = other.signing

    def send(self, link: Link, message: Any, to: Destination) -> None:
        self.transmits.append(Transmit(link, message, to))

    def log(self, line: str) -> None:
        self.log_lines.append(line)
