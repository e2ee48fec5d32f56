"""The leader's route to the followers, over the peer link with the mission protocol.

**Leader** (:class:`RouteDelivery`): whenever it plans or re-plans, the route becomes a new
version of mission items (item 0 the leader's home, then the route's points) which every
follower is to get, each with its own upload machine
(:class:`autopilot.mavlink.mission_client.MissionUpload`, the ground station's too): the
protocol's timeout :data:`ROUTE_TIMEOUT_S` and :data:`ROUTE_RETRIES`. A route that comes while a
follower's upload runs is uploaded to it when that one ends. A follower that never answers is
tried again :data:`ROUTE_RETRY_S` after the failed attempt (sooner if a newer route comes); a
refusal waits for the next route. Every ``now`` here is the vessel's clock (simulation time
while the simulator runs), so the retries fall on the same simulation steps in every run. Each failure is a log line; the first failure of each version
for each follower also a STATUSTEXT warning.

**Follower** (:class:`RouteReceiver`): a mission server on the peer link that takes a route
only from the leader's sysid (anyone else gets MAV_MISSION_DENIED) and gives it to the
follower's law as the leader's route, not its own mission.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_client import UPLOAD_REPLIES, MissionUpload, TransferRefused
from autopilot.mavlink.mission_items import MissionItemInt, degE7
from autopilot.mavlink.mission_server import MissionServer
from autopilot.navigation.mission import ChartRules, Mission
from autopilot.vessel.missions import client_of, emit
from autopilot.vessel.output import CoreOutput, Link, PeerId

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: The route upload to one follower: the mission protocol's timeout (vessel s: simulation time
#: while the simulator runs, see :meth:`autopilot.vessel.core.VesselCore.vessel_clock_services`) and retries ...
ROUTE_TIMEOUT_S = 1.5
ROUTE_RETRIES = 5
#: ... then another try this long after a failed one (vessel s).
ROUTE_RETRY_S = 5.0


@dataclass(kw_only=True)
class _Follower:
    sysid: int
    delivered: int = 0  # the route version it has
    upload: MissionUpload | None = None
    uploading: int = 0  # the version in flight
    retry_at_s: float | None = None
    warned: int = 0  # the last version whose failure was announced


def why_failed(error: Exception) -> str:
    if isinstance(error, TransferRefused):
        entry = mavlink.enums["MAV_MISSION_RESULT"].get(error.result)
        return entry.name if entry is not None else f"MAV_MISSION_RESULT {error.result}"
    return "no answer"


class RouteDelivery:
    """The leader's side: the route's versions and one upload machine per follower."""

    def __init__(self, core: "VesselCore", *, followers: tuple[int, ...]) -> None:
        self.core = core
        self.followers = {f: _Follower(sysid=f) for f in followers}
        self.items: tuple[MissionItemInt, ...] = ()
        self.version = 0

    def delivered(self, follower: int) -> int:
        """The route version ``follower`` has (0: none yet)."""
        return self.followers[follower].delivered

    def new_route(self, out: CoreOutput, route_xy_m: list[tuple[float, float]], now: float) -> None:
        """A new route of the leader's (local metres): every follower is to get it."""
        chart = self.core.chart
        items = [replace(self.core.home_item(), current=1)]
        for xy in route_xy_m:
            lat, lon = chart.latlon_of(xy)
            items.append(MissionItemInt(seq=len(items), frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                        command=mavlink.MAV_CMD_NAV_WAYPOINT, x=degE7(lat), y=degE7(lon)))
        self.items = tuple(items)
        self.version += 1
        for f in self.followers.values():
            if f.upload is None:
                self._start(out, f, now)

    def receive(self, out: CoreOutput, msg: mavlink.MAVLink_message, src: int, now: float) -> None:
        """A follower's answer on the peer link (MISSION_REQUEST(_INT) or MISSION_ACK to us)."""
        f = self.followers.get(src)
        if (f is None or f.upload is None or msg.get_type() not in UPLOAD_REPLIES
                or msg.target_system not in (0, self.core.sysid)
                or msg.target_component not in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)):
            return
        self._send(out, f, f.upload.receive(msg, now))
        self._after(out, f, now)

    def next_timer(self) -> float | None:
        times = [t for f in self.followers.values()
                 for t in (f.retry_at_s, f.upload.next_timer() if f.upload is not None else None) if t is not None]
        return min(times, default=None)

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        for f in self.followers.values():
            if f.upload is not None:
                self._send(out, f, f.upload.handle_timer(now))
                self._after(out, f, now)
            elif f.retry_at_s is not None and now >= f.retry_at_s:
                self._start(out, f, now)

    def _start(self, out: CoreOutput, f: _Follower, now: float) -> None:
        f.retry_at_s = None
        f.uploading = self.version
        f.upload = MissionUpload(self.items, target_system=f.sysid, target_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
                                 timeout_s=ROUTE_TIMEOUT_S, retries=ROUTE_RETRIES)
        self._send(out, f, f.upload.start(now))

    @staticmethod
    def _send(out: CoreOutput, f: _Follower, msgs: list[mavlink.MAVLink_message]) -> None:
        for msg in msgs:
            out.send(Link.PEER, msg, PeerId(f.sysid))

    def _after(self, out: CoreOutput, f: _Follower, now: float) -> None:
        """An upload that ended: note it, and start the next one if a newer route waits."""
        upload = f.upload
        if upload is None or not upload.done:
            return
        f.upload = None
        if upload.error is None:
            f.delivered = f.uploading
            out.log(f"route {f.uploading} ({len(upload.items) - 1} points) delivered to {f.sysid}")
        else:
            why = why_failed(upload.error)
            out.log(f"route {f.uploading} not delivered to {f.sysid}: {why}")
            if f.warned != f.uploading:
                f.warned = f.uploading
                self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Route not delivered to {f.sysid}: {why}"[:50])
            if not isinstance(upload.error, TransferRefused):
                f.retry_at_s = now + ROUTE_RETRY_S
        if self.version != f.uploading:
            self._start(out, f, now)


class RouteReceiver:
    """A follower's side: the leader's route by the mission protocol, from the leader only."""

    def __init__(self, core: "VesselCore", *, leader: int) -> None:
        self.core = core
        self.server = MissionServer(sysid=core.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, rules=ChartRules(core.chart),
                                    mission=Mission(), commit=self._commit, home=core.home_item,
                                    accept_from=frozenset({leader}), name="Leader route")

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        emit(self.core, out, Link.PEER, self.server.handle(msg, client_of(msg, addr), now))

    def next_timer(self) -> float | None:
        return self.server.next_timer()

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        emit(self.core, out, Link.PEER, self.server.tick(now))

    def _commit(self, mission: Mission) -> None:
        follower = self.core.pilot.follower
        if follower is not None:
            follower.set_leader_route(mission.waypoints_xy_m)
