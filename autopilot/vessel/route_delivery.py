"""The leader's route to the followers, over the peer link (the radio) with the mission protocol,
in versions.

**Leader** (:class:`RouteDelivery`): whenever it plans or re-plans, the route becomes a new
version (1, 2, ...) of mission items (item 0 the leader's home, then the route's points) which
every follower is to get, each with its own upload machine
(:class:`autopilot.mavlink.mission_client.MissionUpload`, the ground station's too): the
protocol's timeout :data:`ROUTE_TIMEOUT_S` and :data:`ROUTE_RETRIES`. The leader announces the
version in force to the fleet, NAMED_VALUE_INT ``ROUTE`` (value = version, ``time_boot_ms`` the
service's clock), at once on a new route and every :data:`ANNOUNCE_PERIOD_S`. A route that comes
while a follower's upload runs is uploaded to it when that one ends. A follower that never
answers is pushed again with exponential backoff (:mod:`autopilot.vessel.backoff`: parameters
``RTE_RETRY_S``, doubling per failure in a row up to ``RTE_RETRY_MAX_S``) until it has
acknowledged the current version (a newer route starts at once); a refusal waits for the
follower's request or the next route. A follower's MISSION_REQUEST_LIST to the leader (re)starts
its transfer at once unless one runs (the flow after MISSION_COUNT is the same as a download's:
the follower asks for each item and acknowledges). Each failure is a log line; the first
failure of each version for each follower also a STATUSTEXT warning. Every ``now`` here is the
vessel's clock (simulation time while the simulator runs), so the retries fall on the same
simulation steps in every run.

**Follower** (:class:`RouteReceiver`): a mission server on the peer link that takes a route
only from the leader's sysid (anyone else gets MAV_MISSION_DENIED) and gives it to the
follower's law as the leader's route, not its own mission. Its route version is the announced
version in force when the completed transfer's MISSION_COUNT came; on a second announcement in a
row of another version (the first of a new version comes with its push) it asks the leader
(MISSION_REQUEST_LIST), unless a transfer runs or it refused that version's route. Replies to the leader go to the leader (``PeerId``), whichever vessel relayed
what it answers.

Clock: ``now`` is the clock the services are given (the vessel's clock), seconds; every timer is
in :meth:`next_timer` / :meth:`handle_timer`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_client import UPLOAD_REPLIES, MissionUpload, TransferRefused
from autopilot.mavlink.mission_items import MissionItemInt, degE7
from autopilot.mavlink.mission_server import Client, MissionServer, Notice
from autopilot.navigation.mission import ChartRules, Mission
from autopilot.vessel.backoff import Backoff
from autopilot.vessel.missions import client_of, emit
from autopilot.vessel.output import CoreOutput, Link, PeerId, To
from autopilot.vessel.relay import ROUTE_VERSION_NAME

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: The route upload to one follower: the mission protocol's timeout (vessel s: simulation time
#: while the simulator runs, see :attr:`autopilot.vessel.core.VesselCore.clock_services`) and
#: retries; then the next push after the backoff (parameters RTE_RETRY_S, RTE_RETRY_MAX_S).
ROUTE_TIMEOUT_S = 1.5
ROUTE_RETRIES = 5
#: The leader announces its route version this often (s of the service's clock).
ANNOUNCE_PERIOD_S = 1.0
#: The client address of the leader at a follower's route server: a label, not a socket (the
#: leader's frames may come relayed by any vessel; replies go to PeerId(leader)).
LEADER_CLIENT_ADDR: Address = ("leader", 0)


@dataclass(kw_only=True)
class _Follower:
    sysid: int
    delivered: int = 0  # the route version it has
    upload: MissionUpload | None = None
    uploading: int = 0  # the version in flight
    retry_at_s: float | None = None
    failures: int = 0  # failed pushes in a row
    warned: int = 0  # the last version whose failure was announced


def why_failed(error: Exception) -> str:
    if isinstance(error, TransferRefused):
        entry = mavlink.enums["MAV_MISSION_RESULT"].get(error.result)
        return entry.name if entry is not None else f"MAV_MISSION_RESULT {error.result}"
    return "no answer"


class RouteDelivery:
    """The leader's side: the route's versions, their announcement and one upload machine per
    follower."""

    def __init__(self, core: "VesselCore", *, followers: tuple[int, ...]) -> None:
        self.core = core
        self.followers = {f: _Follower(sysid=f) for f in followers}
        self.items: tuple[MissionItemInt, ...] = ()
        self.version = 0
        self._announce_at_s: float | None = None
        self._backoff_of: object = None
        self._backoff = Backoff()

    def delivered(self, follower: int) -> int:
        """The route version ``follower`` has (0: none yet)."""
        return self.followers[follower].delivered

    def new_route(self, out: CoreOutput, route_xy_m: list[tuple[float, float]], now: float) -> None:
        """A new route of the leader's (local metres): announced, and every follower is to get it."""
        chart = self.core.chart
        items = [replace(self.core.home_item(), current=1)]
        for xy in route_xy_m:
            lat, lon = chart.latlon_of(xy)
            items.append(MissionItemInt(seq=len(items), frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                        command=mavlink.MAV_CMD_NAV_WAYPOINT, x=degE7(lat), y=degE7(lon)))
        self.items = tuple(items)
        self.version += 1
        self._announce(out, now)  # before the transfers: the followers learn the version first
        for f in self.followers.values():
            f.failures = 0
            if f.upload is None:
                self._start(out, f, now)

    def receive(self, out: CoreOutput, msg: mavlink.MAVLink_message, src: int, now: float) -> None:
        """A follower's message on the peer link to us: MISSION_REQUEST_LIST (it asks for the
        route), MISSION_REQUEST(_INT) or MISSION_ACK (its answers to an upload)."""
        f = self.followers.get(src)
        mtype = msg.get_type()
        if (f is None or msg.target_system not in (0, self.core.sysid)
                or msg.target_component not in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)):
            return
        if mtype == "MISSION_REQUEST_LIST":
            if f.upload is None and self.version > 0 and msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                out.log(f"route {self.version} asked for by {f.sysid}")
                self._start(out, f, now)
            return
        if f.upload is None or mtype not in UPLOAD_REPLIES:
            return
        self._send(out, f, f.upload.receive(msg, now))
        self._after(out, f, now)

    def next_timer(self) -> float | None:
        times = [t for f in self.followers.values()
                 for t in (f.retry_at_s, f.upload.next_timer() if f.upload is not None else None) if t is not None]
        if self._announce_at_s is not None:
            times.append(self._announce_at_s)
        return min(times, default=None)

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        nxt = self._announce_at_s
        # (a clock that went back more than a period: announce now and restart the schedule)
        if nxt is not None and (now >= nxt or now < nxt - 2 * ANNOUNCE_PERIOD_S):
            self._announce(out, now)
        for f in self.followers.values():
            if f.upload is not None:
                self._send(out, f, f.upload.handle_timer(now))
                self._after(out, f, now)
            elif f.retry_at_s is not None and now >= f.retry_at_s:
                self._start(out, f, now)

    def _announce(self, out: CoreOutput, now: float) -> None:
        """NAMED_VALUE_INT ROUTE = version to the fleet; the next one ANNOUNCE_PERIOD_S later."""
        self._announce_at_s = now + ANNOUNCE_PERIOD_S
        out.send(Link.PEER, mavlink.MAVLink_named_value_int_message(
            int(now * 1000.0) & 0xFFFFFFFF, ROUTE_VERSION_NAME.encode("ascii"), self.version), To.FLEET)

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

    def backoff(self) -> Backoff:
        """The push's backoff of the parameters in force (rebuilt when they change)."""
        params = self.core.params
        if params is not self._backoff_of:
            self._backoff_of, self._backoff = params, Backoff.from_params(params.values)
        return self._backoff

    def _after(self, out: CoreOutput, f: _Follower, now: float) -> None:
        """An upload that ended: note it, and start the next one if a newer route waits."""
        upload = f.upload
        if upload is None or not upload.done:
            return
        f.upload = None
        if upload.error is None:
            f.delivered, f.failures = f.uploading, 0
            out.log(f"route {f.uploading} ({len(upload.items) - 1} points) delivered to {f.sysid}")
        else:
            why = why_failed(upload.error)
            out.log(f"route {f.uploading} not delivered to {f.sysid}: {why}")
            if f.warned != f.uploading:
                f.warned = f.uploading
                self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Route not delivered to {f.sysid}: {why}"[:50])
            if not isinstance(upload.error, TransferRefused):
                f.failures += 1
                f.retry_at_s = now + self.backoff().delay_s(f.failures)
        if self.version != f.uploading:
            self._start(out, f, now)


class RouteReceiver:
    """A follower's side: the leader's route by the mission protocol, from the leader only, and
    its version (the module's docstring)."""

    def __init__(self, core: "VesselCore", *, leader: int) -> None:
        self.core = core
        self.leader = leader
        self.server = MissionServer(sysid=core.sysid, compid=mavlink.MAV_COMP_ID_AUTOPILOT1, rules=ChartRules(core.chart),
                                    mission=Mission(), commit=self._commit, home=core.home_item,
                                    accept_from=frozenset({leader}), name="Leader route")
        #: the route version in force here (0: none), the last one announced, the one of the
        #: transfer under way (announced at its MISSION_COUNT) and the last one refused
        self.version = 0
        self.announced = 0
        self._pending = 0
        self._refused = 0

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        client = client_of(msg, addr)
        from_leader = client.sysid == self.leader
        if from_leader:
            client = Client(addr=LEADER_CLIENT_ADDR, sysid=client.sysid, compid=client.compid)
            if msg.get_type() == "MISSION_COUNT":
                self._pending = self.announced
        output = self.server.handle(msg, client, now)
        if from_leader and any(not isinstance(item, Notice) and item.message.get_type() == "MISSION_ACK"
                               and item.message.type not in (mavlink.MAV_MISSION_ACCEPTED,
                                                             mavlink.MAV_MISSION_OPERATION_CANCELLED)
                               for item in output):
            self._refused = self._pending
        self._emit(out, output)

    def announcement(self, out: CoreOutput, msg: mavlink.MAVLink_message, now: float) -> None:
        """The leader's NAMED_VALUE_INT ROUTE: ask for the route if ours is another version and
        this one was announced before (a new version is pushed at once: no need to ask)."""
        before, self.announced = self.announced, int(msg.value)
        if (self.announced == before and self.announced not in (self.version, self._refused)
                and not self.server.uploading):
            out.log(f"route {self.announced} announced, ours is {self.version}: asking the leader")
            out.send(Link.PEER, mavlink.MAVLink_mission_request_list_message(
                self.leader, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_MISSION_TYPE_MISSION), PeerId(self.leader))

    def next_timer(self) -> float | None:
        return self.server.next_timer()

    def handle_timer(self, out: CoreOutput, now: float) -> None:
        self._emit(out, self.server.tick(now))

    def _emit(self, out: CoreOutput, output: list) -> None:
        """The server's output: replies on the peer link (to the leader: PeerId), notices."""
        emit(self.core, out, Link.PEER, output, to=self._destination)

    def _destination(self, client: Client) -> Address | PeerId:
        return PeerId(self.leader) if client.addr == LEADER_CLIENT_ADDR else client.addr

    def _commit(self, mission: Mission) -> None:
        self.version = self._pending
        follower = self.core.pilot.follower
        if follower is not None:
            follower.set_leader_route(mission.waypoints_xy_m)
