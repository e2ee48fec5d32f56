"""The vessel's mission service: the ground stations' mission protocol
(:class:`autopilot.mavlink.mission_server.MissionServer`: upload, download, clear) on the
ground-station link, the mission kept in the state directory, and what a new mission changes
(the helm's waypoints, MISSION_CURRENT to every ground station).

A committed upload is persisted first (an OSError refuses it: MAV_MISSION_ERROR, the old
mission kept), then put in force. At start the stored mission is re-validated against today's
chart; a damaged or refused one is dropped with a warning for the ground stations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_server import Client, MissionRefusal, MissionServer, Notice, Output
from autopilot.navigation.mission import ChartRules, Mission, mission_from_json
from autopilot.vessel.output import CoreOutput, Destination, Link, To
from autopilot.vessel.persist import StateFileError
from autopilot.vessel.senders import CommandSenders

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore, VesselStore


def emit(core: "VesselCore", out: CoreOutput, link: Link, output: Output,
         to: Callable[[Client], Destination] | None = None) -> None:
    """A mission server's output into the core's: replies on ``link`` to ``to(client)`` (by
    default the address the client spoke from), notices as STATUSTEXT to every ground station."""
    for item in output:
        if isinstance(item, Notice):
            core.announce(out, item.severity, item.text)
        else:
            out.send(link, item.message, item.client.addr if to is None else to(item.client))


def client_of(msg: mavlink.MAVLink_message, addr: Address) -> Client:
    return Client(addr=addr, sysid=msg.get_srcSystem(), compid=msg.get_srcComponent())


class MissionService:
    """The vessel's own mission and its protocol on the ground-station link."""

    def __init__(self, core: "VesselCore", *, store: "VesselStore") -> None:
        self.core = core
        self.store = store
        self.warnings: list[str] = []
        self.server = MissionServer(sysid=core.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, rules=ChartRules(core.chart),
                                    mission=self._load(), commit=self._commit, home=core.home_item,
                                    accept_from=CommandSenders(core))
        core.helm.set_mission(self.server.mission.waypoints_xy_m)
        self._during: tuple[CoreOutput, float] | None = None  # the call a commit happens in

    @property
    def mission(self) -> Mission:
        return self.server.mission

    def _load(self) -> Mission:
        try:
            items = self.store.load_mission()
            if items is None:
                return Mission()
            return mission_from_json(items, self.core.chart, version=1)
        except MissionRefusal as exc:
            self.warnings.append(f"Stored mission refused: {exc}")
        except (StateFileError, KeyError, TypeError, ValueError) as exc:
            self.warnings.append(f"Stored mission unreadable: {exc}")
        return Mission()

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        self._during = (out, now)
        try:
            output = self.server.handle(msg, client_of(msg, addr), now)
        finally:
            self._during = None
        emit(self.core, out, Link.GCS, output)

    def next_timer(self) -> float | None:
        return self.server.next_timer()

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        emit(self.core, out, Link.GCS, self.server.tick(now))

    def _commit(self, mission: Mission) -> None:
        """Persist first (OSError refuses the upload), then put in force."""
        assert self._during is not None
        out, now = self._during
        self.store.save_mission(mission.to_items_json())
        core = self.core
        core.helm.set_mission(mission.waypoints_xy_m)
        core.handle_helm_events(out, core.helm.take_events(), now)
        out.send(Link.GCS, core.telemetry.mission_current(), To.GROUND_STATIONS)
