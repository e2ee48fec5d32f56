"""The client side of the MAVLink mission protocol's upload, shared by the ground station
(:meth:`autopilot.ground.station.GroundStation.upload_mission`) and the leader sending its route to the
followers over the peer link (:mod:`autopilot.vessel.route_delivery`).

Upload (MAVLink developer guide, "Mission Protocol"): ``MISSION_COUNT`` -> answer every
``MISSION_REQUEST_INT`` (or the deprecated ``MISSION_REQUEST``, with the float ``MISSION_ITEM``)
for any ``seq``, in any order -> ``MISSION_ACK``. The last message is sent again after each
silent ``timeout_s`` (the specification's 1500 ms), at most ``retries`` times in a row; then the
transfer is cancelled (``MISSION_ACK`` MAV_MISSION_OPERATION_CANCELLED to the vehicle) and ends
with :class:`TransferTimeout`. An error ``MISSION_ACK`` ends it with :class:`TransferRefused`
and its MAV_MISSION_RESULT.

:class:`MissionUpload` is the protocol without I/O (the manner of h11): it is given the
vehicle's replies and the time, and returns the messages to send; it says when it next needs
the clock (:meth:`MissionUpload.next_timer`). :func:`upload_items` runs one on asyncio for a
caller that has a ``send(msg)`` and a ``receive(timeout_s)`` (the vehicle's next mission message
addressed to it, raising TimeoutError), so each caller keeps its own routing of replies (the
ground station's subscriptions) and nothing blocks the event loop.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_items import MissionItemInt

#: The messages of the vehicle an upload waits for.
UPLOAD_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")

Send = Callable[[mavlink.MAVLink_message], None]
Receive = Callable[[float], Awaitable[mavlink.MAVLink_message]]


class TransferRefused(Exception):
    """The vehicle answered with an error MISSION_ACK; ``result`` is its MAV_MISSION_RESULT."""

    def __init__(self, result: int) -> None:
        self.result = result
        super().__init__(f"MAV_MISSION_RESULT {result}")


class TransferTimeout(Exception):
    """No answer after the retries; ``last_type`` names the message sent last."""

    def __init__(self, last_type: str) -> None:
        self.last_type = last_type
        super().__init__(f"no answer to {last_type}")


class MissionUpload:
    """One upload of ``items`` (seq 0..n-1, item 0 home) to one vehicle, as a state machine.

    ``now`` is any monotonic clock in seconds (the caller's). :meth:`start` gives the
    MISSION_COUNT; :meth:`receive` takes the vehicle's replies (messages of another mission type
    are ignored); :meth:`handle_timer` re-sends or gives up once :meth:`next_timer` has come.
    When :attr:`done`, :attr:`error` is None (accepted) or the TransferRefused /
    TransferTimeout that ended it."""

    def __init__(self, items: Sequence[MissionItemInt], *, target_system: int, target_component: int,
                 timeout_s: float, retries: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        if [it.seq for it in items] != list(range(len(items))):
            raise ValueError("mission items must be numbered 0, 1, 2, ...")
        self.items = tuple(items)
        self.target_system, self.target_component = target_system, target_component
        self.timeout_s, self.retries, self.mission_type = timeout_s, retries, mission_type
        self.done = False
        self.error: TransferRefused | TransferTimeout | None = None
        self._last: mavlink.MAVLink_message | None = None
        self._silent = 0
        self._deadline_s: float | None = None

    @property
    def accepted(self) -> bool:
        return self.done and self.error is None

    def start(self, now: float) -> list[mavlink.MAVLink_message]:
        if self._last is not None:
            raise RuntimeError("upload already started")
        return self._send(mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self.items), self.mission_type), now)

    def next_timer(self) -> float | None:
        """When :meth:`handle_timer` has work (a re-send or the give-up); None once done."""
        return None if self.done else self._deadline_s

    def receive(self, msg: mavlink.MAVLink_message, now: float) -> list[mavlink.MAVLink_message]:
        """A reply of the vehicle (MISSION_REQUEST_INT, MISSION_REQUEST or MISSION_ACK)."""
        mtype = msg.get_type()
        if self.done or self._last is None or mtype not in UPLOAD_REPLIES or msg.mission_type != self.mission_type:
            return []
        self._silent = 0
        if mtype == "MISSION_ACK":
            self._finish(None if msg.type == mavlink.MAV_MISSION_ACCEPTED else TransferRefused(int(msg.type)))
            return []
        self._deadline_s = now + self.timeout_s
        if not 0 <= msg.seq < len(self.items):
            return []  # a request for an item we never offered: the vehicle's own error
        return self._send(self.items[msg.seq].to_message(
            target_system=self.target_system, target_component=self.target_component,
            as_int=mtype == "MISSION_REQUEST_INT", mission_type=self.mission_type), now)

    def handle_timer(self, now: float) -> list[mavlink.MAVLink_message]:
        if self.done or self._deadline_s is None or now < self._deadline_s:
            return []
        assert self._last is not None
        self._silent += 1
        if self._silent > self.retries:
            self._finish(TransferTimeout(self._last.get_type()))
            return [mavlink.MAVLink_mission_ack_message(self.target_system, self.target_component,
                                                        mavlink.MAV_MISSION_OPERATION_CANCELLED, self.mission_type)]
        return self._send(self._last, now)

    def _send(self, msg: mavlink.MAVLink_message, now: float) -> list[mavlink.MAVLink_message]:
        self._last = msg
        self._deadline_s = now + self.timeout_s
        return [msg]

    def _finish(self, error: TransferRefused | TransferTimeout | None) -> None:
        self.done, self.error, self._deadline_s = True, error, None


async def upload_items(
    items: Sequence[MissionItemInt],
    *,
    send: Send,
    receive: Receive,
    target_system: int,
    target_component: int,
    timeout_s: float,
    retries: int,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
) -> None:
    """Upload ``items`` (seq 0..n-1, item 0 home) to the vehicle; returns when it answers
    MAV_MISSION_ACCEPTED, raises TransferRefused or TransferTimeout (see the module's
    docstring), ValueError for items out of sequence."""
    upload = MissionUpload(items, target_system=target_system, target_component=target_component,
                           timeout_s=timeout_s, retries=retries, mission_type=mission_type)
    loop = asyncio.get_running_loop()
    for msg in upload.start(loop.time()):
        send(msg)
    while not upload.done:
        deadline_s = upload.next_timer()
        assert deadline_s is not None
        try:
            reply = await receive(max(0.0, deadline_s - loop.time()))
        except TimeoutError:
            # the wait ran to the deadline: the timer is due (whatever the clock's rounding)
            out = upload.handle_timer(max(loop.time(), deadline_s))
        else:
            out = upload.receive(reply, loop.time())
        for msg in out:
            send(msg)
    if upload.error is not None:
        raise upload.error
