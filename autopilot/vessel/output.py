"""What the vessel core gives its adapter: the messages to send, by link and destination, the
planning jobs to run off the event loop and the lines for the process's log.

The core and its services never send: they append :class:`Transmit` records to a
:class:`CoreOutput`, which the adapter (:mod:`autopilot.vessel.process`, or an in-process
fleet) maps to sockets and addresses, encoding each message once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address

if TYPE_CHECKING:
    from autopilot.vessel.core import PlanJob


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


@dataclass(frozen=True, slots=True)
class Transmit:
    """One message (a pymavlink message object; the adapter encodes it) for a link's destination."""

    link: Link
    message: mavlink.MAVLink_message
    to: Destination


@dataclass(kw_only=True, slots=True)
class CoreOutput:
    """What one call of the core produced, in order."""

    transmits: list[Transmit] = field(default_factory=list)
    plan_jobs: list["PlanJob"] = field(default_factory=list)
    log_lines: list[str] = field(default_factory=list)

    def extend(self, other: "CoreOutput") -> None:
        self.transmits.extend(other.transmits)
        self.plan_jobs.extend(other.plan_jobs)
        self.log_lines.extend(other.log_lines)

    def send(self, link: Link, message: Any, to: Destination) -> None:
        self.transmits.append(Transmit(link, message, to))

    def log(self, line: str) -> None:
        self.log_lines.append(line)
