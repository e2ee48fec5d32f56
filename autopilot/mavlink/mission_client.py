"""The client side of the MAVLink mission protocol's upload, shared by the ground station
(:meth:`autopilot.ground.station.GroundStation.upload_mission`) and the leader sending its route to the
followers over the peer link (:mod:`autopilot.vessel.process`).

Upload (MAVLink developer guide, "Mission Protocol"; shared/REFERENCE.md): ``MISSION_COUNT`` ->
answer every ``MISSION_REQUEST_INT`` (or the deprecated ``MISSION_REQUEST``, with the float
``MISSION_ITEM``) for any ``seq``, in any order -> ``MISSION_ACK``. The last message is sent
again after each silent ``timeout_s`` (the specification's 1500 ms), at most ``retries`` times
in a row; then the transfer is cancelled (``MISSION_ACK`` MAV_MISSION_OPERATION_CANCELLED to
the vehicle) and :class:`TransferTimeout` raised. An error ``MISSION_ACK`` raises
:class:`TransferRefused` with its MAV_MISSION_RESULT.

The transfer owns no socket: ``send(msg)`` sends to the vehicle, and ``receive(timeout_s)`` is
the caller's wait for the vehicle's next mission message addressed to it (MISSION_REQUEST_INT,
MISSION_REQUEST or MISSION_ACK of this mission type), raising TimeoutError; so each caller keeps
its own routing of replies (the ground station's subscriptions, the leader's per-follower
queues) and nothing blocks the event loop.
"""

from __future__ import annotations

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
    MAV_MISSION_ACCEPTED (see the module's docstring for the protocol and the exceptions)."""
    if [it.seq for it in items] != list(range(len(items))):
        raise ValueError("mission items must be numbered 0, 1, 2, ...")
    last: mavlink.MAVLink_message = mavlink.MAVLink_mission_count_message(
        target_system, target_component, len(items), mission_type)
    send(last)
    silent = 0
    while True:
        try:
            msg = await receive(timeout_s)
        except TimeoutError:
            silent += 1
            if silent > retries:
                send(mavlink.MAVLink_mission_ack_message(
                    target_system, target_component, mavlink.MAV_MISSION_OPERATION_CANCELLED, mission_type))
                raise TransferTimeout(last.get_type()) from None
            send(last)
            continue
        silent = 0
        if msg.get_type() == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                return
            raise TransferRefused(int(msg.type))
        if not 0 <= msg.seq < len(items):
            continue  # a request for an item we never offered: the vehicle's own error
        last = items[msg.seq].to_message(target_system=target_system, target_component=target_component,
                                         as_int=msg.get_type() == "MISSION_REQUEST_INT", mission_type=mission_type)
        send(last)
