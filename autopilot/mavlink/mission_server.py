"""The vehicle side of the MAVLink mission protocol (upload, download, clear); item 0 is home,
as ArduPilot has it. What the vehicle can fly is not this module's judgement: it asks the
:class:`MissionRules` it is given (a vessel's are its chart's,
:class:`autopilot.navigation.mission.ChartRules`).

Protocol (MAVLink developer guide, "Mission Protocol"):

- Upload: ``MISSION_COUNT`` -> we request each item with ``MISSION_REQUEST_INT(seq)`` (or the
  legacy ``MISSION_REQUEST`` once the client has sent legacy ``MISSION_ITEM``) -> the client's
  ``MISSION_ITEM_INT`` -> ... -> our ``MISSION_ACK``. An item out of order is re-requested; no
  answer for :data:`ITEM_TIMEOUT_S` re-sends the request, at most :data:`MAX_RETRIES` times,
  then the transfer is cancelled (``MAV_MISSION_OPERATION_CANCELLED``).
- **Atomic**: items collect in a buffer; only when the last one has arrived and the whole
  mission is valid is it committed (persisted first, then put in force) and acknowledged. A
  refusal, a cancel or a broken-off transfer leaves the old mission untouched.
- Download: ``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> each ``MISSION_REQUEST_INT`` /
  ``MISSION_REQUEST`` answered with ``MISSION_ITEM_INT`` / ``MISSION_ITEM`` (stateless: any
  item may be asked for at any time). Item 0 is the vehicle's home, whatever was uploaded.
- Clear: ``MISSION_CLEAR_ALL`` -> commit an empty mission -> ``MISSION_ACK``.
- Only ``MAV_MISSION_TYPE_MISSION``: a fence or rally download gets a count of 0, an upload of
  them ``MAV_MISSION_UNSUPPORTED``.

Refusals, each with a STATUSTEXT saying why:

| problem | MAV_MISSION_RESULT |
|---|---|
| more than :data:`MAX_ITEMS` items | NO_SPACE |
| a command other than NAV_WAYPOINT (16) | UNSUPPORTED |
| a frame other than GLOBAL(_INT) / GLOBAL_RELATIVE_ALT(_INT) | UNSUPPORTED_FRAME |
| latitude off the chart, or any waypoint on land | INVALID_PARAM5_X (x is latitude) |
| longitude off the chart | INVALID_PARAM6_Y (y is longitude) |
| NaN or infinity in param1-4, x, y or z | INVALID_PARAM1..4, INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 |
| an item out of sequence that cannot be re-requested | INVALID_SEQUENCE |
| an upload from a second client while one runs and its client spoke within ITEM_TIMEOUT_S | DENIED |

A client silent for :data:`ITEM_TIMEOUT_S` (the protocol's own item timeout) no longer holds
the upload: another client's MISSION_COUNT then takes it over, and the silent one is told
``MAV_MISSION_OPERATION_CANCELLED``.

Positions: ``x``/``y`` as degE7 integers (the _INT convention) inside; the legacy float
messages are converted at this boundary.

The server does no I/O (the manner of h11): :meth:`MissionServer.handle` and
:meth:`MissionServer.tick` return what to send, in order, as :class:`Reply` (a message to one
address) and :class:`Notice` (a STATUSTEXT for every ground station); :meth:`MissionServer.next_timer`
says when ``tick`` next has work.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.mavlink.mission_items import MissionItemInt, NonFiniteField

#: Items a mission may hold, home included.
MAX_ITEMS = 500
#: Re-send a request after this long without the item (MAVLink default 1500 ms).
ITEM_TIMEOUT_S = 1.5
#: Re-sends before giving up (MAVLink: at most 5 retries).
MAX_RETRIES = 5
#: The messages of the mission protocol (what :meth:`MissionServer.handle` takes).
#: MAV_MISSION_INVALID_PARAM1..7 (param1-4, x, y, z), by the field's place.
INVALID_PARAM_RESULTS = (mavlink.MAV_MISSION_INVALID_PARAM1, mavlink.MAV_MISSION_INVALID_PARAM2,
                         mavlink.MAV_MISSION_INVALID_PARAM3, mavlink.MAV_MISSION_INVALID_PARAM4,
                         mavlink.MAV_MISSION_INVALID_PARAM5_X, mavlink.MAV_MISSION_INVALID_PARAM6_Y,
                         mavlink.MAV_MISSION_INVALID_PARAM7)
PROTOCOL_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                               "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK"})

class MissionRefusal(ValueError):
    """An item or mission refused: ``result`` is the MAV_MISSION_RESULT, ``str()`` the reason."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result


# ------------------------------------------------------------------------------------------------
# The protocol server
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Client:
    """Who talks to us: its UDP address and MAVLink identity."""

    addr: Address
    sysid: int
    compid: int


@dataclass(kw_only=True)
class _Upload:
    client: Client
    count: int
    items: list[MissionItemInt] = field(default_factory=list)
    legacy: bool = False
    last_activity_s: float = 0.0
    #: when the client last sent us something of this upload (host s)
    heard_s: float = 0.0
    retries: int = 0


@dataclass(frozen=True, slots=True)
class Reply:
    """A message for one client, at its address."""

    message: mavlink.MAVLink_message
    client: Client


@dataclass(frozen=True, slots=True)
class Notice:
    """A STATUSTEXT of ``severity`` (MAV_SEVERITY) for every ground station."""

    severity: int
    text: str


Output = list[Reply | Notice]


class StoredMission(Protocol):
    """What the server needs of a mission: its items (item 0 the uploaded home), its version
    (increases with every commit) and its waypoints (for the STATUSTEXT of an accepted one)."""

    items: tuple[MissionItemInt, ...]
    version: int
    waypoints_xy_m: tuple[tuple[float, float], ...]


class MissionRules(Protocol):
    """The vehicle's judgement of what it can fly (:class:`autopilot.navigation.mission.ChartRules`
    for a vessel on its chart): both raise :class:`MissionRefusal` with the MAV_MISSION_RESULT."""

    def check_item(self, item: MissionItemInt) -> object:
        """One item as it arrives (refused at once, before the rest are asked for)."""

    def build(self, items: list[MissionItemInt], *, version: int) -> StoredMission:
        """The whole mission, once every item has come."""


Commit = Callable[[StoredMission], None]


class MissionServer:
    """The vehicle side of the mission protocol for one vehicle.

    ``commit(m)`` persists and puts a new mission in force (raising OSError if it cannot be
    persisted); ``home()`` gives item 0 for downloads. ``now_s`` is a monotonic wall clock (the
    protocol's timeouts are the ground station's, in real time). What to send comes back from
    :meth:`handle` and :meth:`tick` (see the module's docstring)."""

    def __init__(self, *, sysid: int, compid: int, rules: MissionRules, mission: StoredMission, commit: Commit,
                 home: Callable[[], MissionItemInt], accept_from: Collection[int] | None = None,
                 name: str = "Mission") -> None:
        self.sysid, self.compid = sysid, compid
        self.rules = rules
        self.mission = mission
        self._commit, self._home = commit, home
        self._out: Output = []
        #: the system ids that may upload or clear (None: anyone); others get MAV_MISSION_DENIED
        self.accept_from = accept_from
        #: what is uploaded, in the STATUSTEXTs ("Mission", "Leader route")
        self.name = name
        self._upload: _Upload | None = None
        self._last_accepted: tuple[Client, int] | None = None

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # -- dispatch ----------------------------------------------------------------------------
    def handle(self, msg: mavlink.MAVLink_message, client: Client, now_s: float) -> Output:
        """Handle a mission-protocol message (:data:`PROTOCOL_MESSAGES`; anything else, or one
        addressed to another system, is ignored); what to send, in order."""
        mtype = msg.get_type()
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_ACK": self._on_ack,
        }.get(mtype)
        if handler is None or msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return []  # not the protocol's, or for another system: not ours to answer
        handler(msg, client, now_s)
        return self._take()

    def next_timer(self) -> float | None:
        """When :meth:`tick` next has work (None: no upload in progress)."""
        up = self._upload
        return None if up is None else up.last_activity_s + ITEM_TIMEOUT_S

    def tick(self, now_s: float) -> Output:
        """Timeouts: re-request the awaited item, or give up after MAX_RETRIES."""
        up = self._upload
        if up is None or now_s < up.last_activity_s + ITEM_TIMEOUT_S:
            return []
        if up.retries >= MAX_RETRIES:
            self._upload = None
            self._ack(up.client, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            self._announce(mavlink.MAV_SEVERITY_WARNING,
                           f"{self.name} upload timed out at item {len(up.items)}: old {self.name.lower()} kept")
            return self._take()
        up.retries += 1
        up.last_activity_s = now_s
        self._request(up)
        return self._take()

    def _take(self) -> Output:
        out, self._out = self._out, []
        return out

    def _send(self, msg: mavlink.MAVLink_message, client: Client) -> None:
        self._out.append(Reply(msg, client))

    def _announce(self, severity: int, text: str) -> None:
        self._out.append(Notice(severity, text))

    # -- upload ------------------------------------------------------------------------------
    def _refused_sender(self, client: Client) -> bool:
        """True (and MAV_MISSION_DENIED sent, with a STATUSTEXT) if the client may not write."""
        if self.accept_from is None or client.sysid in self.accept_from:
            return False
        self._ack(client, mavlink.MAV_MISSION_DENIED)
        self._announce(mavlink.MAV_SEVERITY_WARNING,
                       f"{self.name} refused from system {client.sysid}: only {_ids(self.accept_from)}")
        return True

    def _on_count(self, msg, client: Client, now_s: float) -> None:
        if self._refused_sender(client):
            return
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(client, mavlink.MAV_MISSION_UNSUPPORTED, mission_type=msg.mission_type)
            self._announce(mavlink.MAV_SEVERITY_WARNING, f"Mission type {msg.mission_type} unsupported")
            return
        up = self._upload
        if up is not None and up.client != client:
            if now_s < up.heard_s + ITEM_TIMEOUT_S:
                self._ack(client, mavlink.MAV_MISSION_DENIED)
                self._announce(mavlink.MAV_SEVERITY_WARNING, f"{self.name} upload refused: another upload in progress")
                return
            # the other client has been silent for the item timeout: it no longer holds the upload
            self._upload = None
            self._ack(up.client, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            self._announce(mavlink.MAV_SEVERITY_WARNING,
                           f"{self.name} upload from system {up.client.sysid} silent for {ITEM_TIMEOUT_S:g} s: "
                           f"taken over by system {client.sysid}")
        if msg.count > MAX_ITEMS:
            self._upload = None
            self._ack(client, mavlink.MAV_MISSION_NO_SPACE)
            self._announce(mavlink.MAV_SEVERITY_WARNING,
                           f"{self.name} refused: {msg.count} items, at most {MAX_ITEMS} fit")
            return
        if msg.count == 0:
            self._upload = None
            self._finish(client, [])
            return
        self._upload = _Upload(client=client, count=int(msg.count), last_activity_s=now_s, heard_s=now_s)
        self._request(self._upload)

    def _on_item(self, msg, client: Client, now_s: float) -> None:
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        up = self._upload
        if up is None or up.client != client:
            last = self._last_accepted
            if last is not None and last[0] == client and msg.seq == last[1] - 1:
                self._ack(client, mavlink.MAV_MISSION_ACCEPTED)  # our ACK was lost: say it again
            return
        up.legacy = msg.get_type() == "MISSION_ITEM"
        up.heard_s = now_s
        if msg.seq != len(up.items):
            if msg.seq >= up.count:
                self._upload = None
                self._ack(client, mavlink.MAV_MISSION_INVALID_SEQUENCE)
                self._announce(mavlink.MAV_SEVERITY_WARNING,
                               f"{self.name} refused: item {msg.seq} of a {up.count}-item upload")
                return
            up.last_activity_s = now_s
            self._request(up)  # out of order (or a duplicate): ask again for the one we need
            return
        try:
            try:
                item = MissionItemInt.from_message(msg)
            except NonFiniteField as exc:
                raise MissionRefusal(INVALID_PARAM_RESULTS[exc.index - 1], str(exc)) from None
            self.rules.check_item(item)
        except MissionRefusal as refusal:
            self._upload = None
            self._ack(client, refusal.result)
            self._announce(mavlink.MAV_SEVERITY_WARNING, f"{self.name} refused: {refusal}")
            return
        up.items.append(item)
        up.last_activity_s, up.retries = now_s, 0
        if len(up.items) < up.count:
            self._request(up)
            return
        self._upload = None
        self._finish(client, up.items)

    def _finish(self, client: Client, items: list[MissionItemInt]) -> None:
        try:
            mission = self.rules.build(items, version=self.mission.version + 1)
        except MissionRefusal as refusal:
            self._ack(client, refusal.result)
            self._announce(mavlink.MAV_SEVERITY_WARNING, f"{self.name} refused: {refusal}")
            return
        try:
            self._commit(mission)
        except OSError as exc:
            self._ack(client, mavlink.MAV_MISSION_ERROR)
            self._announce(mavlink.MAV_SEVERITY_ERROR, f"{self.name} not saved ({exc.strerror}): old {self.name.lower()} kept")
            return
        self.mission = mission
        self._last_accepted = (client, len(items))
        self._ack(client, mavlink.MAV_MISSION_ACCEPTED)
        if items:
            self._announce(mavlink.MAV_SEVERITY_INFO, f"{self.name} accepted: {len(mission.waypoints_xy_m)} waypoints")
        else:
            self._announce(mavlink.MAV_SEVERITY_INFO, f"{self.name} cleared")

    def _request(self, up: _Upload) -> None:
        seq = len(up.items)
        cls = mavlink.MAVLink_mission_request_message if up.legacy else mavlink.MAVLink_mission_request_int_message
        self._send(cls(up.client.sysid, up.client.compid, seq, mavlink.MAV_MISSION_TYPE_MISSION), up.client)

    # -- download, clear ---------------------------------------------------------------------
    def _items_for_download(self) -> list[MissionItemInt]:
        if not self.mission.items:
            return []
        return [self._home()] + list(self.mission.items[1:])

    def _on_request_list(self, msg, client: Client, now_s: float) -> None:
        count = len(self._items_for_download()) if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        self._send(mavlink.MAVLink_mission_count_message(client.sysid, client.compid, count, msg.mission_type),
                   client)

    def _on_request(self, msg, client: Client, now_s: float) -> None:
        items = self._items_for_download() if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else []
        if not 0 <= msg.seq < len(items):
            self._ack(client, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type=msg.mission_type)
            return
        item = items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":
            reply = item.to_message(target_system=client.sysid, target_component=client.compid, as_int=False)
        else:
            reply = item.to_message(target_system=client.sysid, target_component=client.compid)
        self._send(reply, client)

    def _on_clear(self, msg, client: Client, now_s: float) -> None:
        if self._refused_sender(client):
            return
        if msg.mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._ack(client, mavlink.MAV_MISSION_ACCEPTED, mission_type=msg.mission_type)  # nothing to clear
            return
        if self._upload is not None and self._upload.client == client:
            self._upload = None
        self._finish(client, [])

    def _on_ack(self, msg, client: Client, now_s: float) -> None:
        up = self._upload
        if up is not None and up.client == client and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None  # the client cancelled: the old mission stands
            self._announce(mavlink.MAV_SEVERITY_WARNING, f"{self.name} upload cancelled: old {self.name.lower()} kept")

    def _ack(self, client: Client, result: int, *, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(client.sysid, client.compid, result, mission_type), client)


def _ids(sysids: Collection[int]) -> str:
    return ",".join(str(s) for s in sorted(sysids))
