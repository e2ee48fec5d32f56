"""The ground station's side of the mission protocol (upload, download, clear), a part of
:class:`autopilot.ground.station.GroundStation`.

- upload (:func:`autopilot.mavlink.mission_client.upload_items`, which the leader uses for its
  route too): ``MISSION_COUNT`` -> answer every ``MISSION_REQUEST_INT`` (or the deprecated
  ``MISSION_REQUEST``) for any ``seq``, in any order -> ``MISSION_ACK``; the last message is sent
  again after each silent timeout (the specification's 1500 ms), at most 5 times in a row, then
  the transfer is cancelled (``MISSION_ACK`` MAV_MISSION_OPERATION_CANCELLED to the vehicle);
- download (``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` each ->
  ``MISSION_ITEM_INT`` -> our ``MISSION_ACK``) and clear (``MISSION_CLEAR_ALL``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Collection, Sequence
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.errors import GcsError, NoResponse, Refused, enum_name
from autopilot.ground.missionfile import Mission, MissionFileItem, from_wire, to_wire
from autopilot.mavlink.mission_client import UPLOAD_REPLIES, TransferRefused, TransferTimeout, upload_items
from autopilot.mavlink.mission_items import MissionItemInt

from autopilot.ground.vessel_telemetry import VESSEL_COMPID, VesselTelemetry

if TYPE_CHECKING:
    from autopilot.ground.station import GcsParams


class MissionTransfers:
    """The mission protocol's client side, mixed into the ground station, which provides the
    link: ``params``, ``vessels``, ``send``, ``_subscribe`` and ``_next_for_us``."""

    params: GcsParams
    vessels: dict[int, VesselTelemetry]
    send: Callable[[int, mavlink.MAVLink_message], None]
    _subscribe: Callable[[int, Collection[str]], AbstractContextManager[asyncio.Queue]]
    #: (queue, *, timeout_s, mission_type, accept) -> the next message for us; TimeoutError
    _next_for_us: Callable[..., Awaitable[mavlink.MAVLink_message]]

# -- mission protocol ---------------------------------------------------------------------
    async def upload_mission(self, sysid: int, items: Sequence[MissionFileItem],
                             *, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """Upload ``items`` (seq 0..n-1, item 0 home) to a vessel. Returns when it answers
        MAV_MISSION_ACCEPTED; raises :class:`Refused` (an error MISSION_ACK) or
        :class:`NoResponse` (after the retries; the transfer is then cancelled)."""
        p = self.params
        with self._subscribe(sysid, UPLOAD_REPLIES) as queue:
            try:
                await upload_items(
                    [to_wire(it) for it in items], send=lambda msg: self.send(sysid, msg),
                    receive=lambda timeout_s: self._next_for_us(queue, timeout_s=timeout_s, mission_type=mission_type),
                    target_system=sysid, target_component=VESSEL_COMPID, timeout_s=p.mission_timeout_s,
                    retries=p.mission_retries, mission_type=mission_type)
            except TransferTimeout as exc:
                raise NoResponse(f"vessel {sysid}: mission upload timed out after {p.mission_retries} "
                                 f"retries of {exc.last_type}") from None
            except TransferRefused as exc:
                raise Refused(sysid, "the mission", enum_name("MAV_MISSION_RESULT", exc.result)) from None
        vessel = self.vessels.get(sysid)
        if vessel is not None and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            vessel.reached_seqs.clear()  # a new mission: nothing of it reached yet
            vessel.mission_state = None

    async def download_mission(self, sysid: int,
                               *, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> Mission:
        """The vessel's mission (item 0 home); raises :class:`NoResponse` or :class:`Refused`."""
        p = self.params
        with self._subscribe(sysid, ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK")) as queue:
            request: mavlink.MAVLink_message = mavlink.MAVLink_mission_request_list_message(
                sysid, VESSEL_COMPID, mission_type)
            msg = await self._exchange(sysid, queue, request, lambda m: m.get_type() in ("MISSION_COUNT", "MISSION_ACK"),
                                       timeout_s=p.mission_timeout_s, retries=p.mission_retries,
                                       mission_type=mission_type, what="the mission count")
            if msg.get_type() == "MISSION_ACK":
                raise Refused(sysid, "the mission download", enum_name("MAV_MISSION_RESULT", msg.type))
            items: list[MissionFileItem] = []
            for seq in range(msg.count):
                request = mavlink.MAVLink_mission_request_int_message(sysid, VESSEL_COMPID, seq, mission_type)
                item_msg = await self._exchange(
                    sysid, queue, request, lambda m, seq=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq,
                    timeout_s=p.mission_timeout_s, retries=p.mission_retries, mission_type=mission_type,
                    what=f"mission item {seq}")
                try:
                    items.append(from_wire(MissionItemInt.from_message(item_msg)))
                except ValueError as exc:
                    self.send(sysid, mavlink.MAVLink_mission_ack_message(
                        sysid, VESSEL_COMPID, mavlink.MAV_MISSION_UNSUPPORTED, mission_type))
                    raise GcsError(f"vessel {sysid}: mission item {seq} cannot be read: {exc}") from None
            self.send(sysid, mavlink.MAVLink_mission_ack_message(
                sysid, VESSEL_COMPID, mavlink.MAV_MISSION_ACCEPTED, mission_type))
            return tuple(items)

    async def clear_mission(self, sysid: int, *, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """MISSION_CLEAR_ALL; raises :class:`NoResponse` or :class:`Refused`."""
        p = self.params
        with self._subscribe(sysid, ("MISSION_ACK",)) as queue:
            msg = await self._exchange(sysid, queue, mavlink.MAVLink_mission_clear_all_message(
                sysid, VESSEL_COMPID, mission_type), lambda m: True, timeout_s=p.mission_timeout_s,
                retries=p.mission_retries, mission_type=mission_type, what="the mission clear")
        if msg.type != mavlink.MAV_MISSION_ACCEPTED:
            raise Refused(sysid, "clearing the mission", enum_name("MAV_MISSION_RESULT", msg.type))

    async def _exchange(self, sysid: int, queue: asyncio.Queue, request: mavlink.MAVLink_message,
                        accept: Callable[[mavlink.MAVLink_message], bool], *, timeout_s: float, retries: int,
                        mission_type: int | None, what: str) -> mavlink.MAVLink_message:
        """Send ``request`` until a message ``accept`` takes arrives (at most ``retries`` resends)."""
        for _ in range(retries + 1):
            self.send(sysid, request)
            try:
                return await self._next_for_us(queue, timeout_s=timeout_s, mission_type=mission_type, accept=accept)
            except TimeoutError:
                continue
        raise NoResponse(f"vessel {sysid}: no answer for {what} after {retries} retries")
