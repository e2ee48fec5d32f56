"""The ground station: an asyncio MAVLink client of the fleet over :class:`autopilot.mavlink.link.MavEndpoint`.

It discovers vessels by their HEARTBEAT (component 1, an autopilot), keeps each one's latest
telemetry (:class:`autopilot.ground.vessel_telemetry.VesselTelemetry`), records each one's traffic to ``vessel-<sysid>.tlog``, and
speaks the client side of the MAVLink services (MAVLink's mission and command protocols):

- the mission protocol's upload, download and clear (:mod:`autopilot.ground.mission_transfers`);
- commands: ``COMMAND_LONG`` sent again about every 0.5 s without an answer, 3 retries, with
  ``confirmation`` counting the attempts; ``COMMAND_ACK`` MAV_RESULT_ACCEPTED is success, any
  other final result raises :class:`Refused`, MAV_RESULT_IN_PROGRESS extends the wait.

Vessels speak as ArduPilot Rover boats: modes are Rover's ``custom_mode`` numbers
(:mod:`autopilot.mavlink.modes`), mission item 0 is home and ``time_boot_ms`` of their telemetry is the
simulation's time. Who to send to: the address given for the sysid (the launcher knows each
vessel's port), else where that vessel's heartbeats come from (as QGroundControl does), else the
endpoint's remote (``udpout:``).

No blocking call in the event loop: replies are routed from ``datagram_received`` to the waiting
transaction through a queue subscribed *before* the request is sent; every wait is bounded by
``asyncio.timeout``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.errors import GcsError, NoResponse, Refused, VesselNotFound, enum_name
from autopilot.ground.mission_transfers import MissionTransfers
from autopilot.ground.vessel_telemetry import VESSEL_COMPID, StatusEvent, StatusTextJoiner, VesselTelemetry
from autopilot.mavlink.hil import SIM_SYSID
from autopilot.mavlink.link import Address, MavEndpoint
from autopilot.mavlink.modes import Mode, mode_number
from autopilot.mavlink.signing import wall_clock_setup
from autopilot.mavlink.tlog import TlogWriter

#: messages after which a watcher looks again (they change a mode or a mission's progress)
PROGRESS_MESSAGES = frozenset({"HEARTBEAT", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "STATUSTEXT"})


@dataclass(frozen=True, kw_only=True)
class GcsParams:
    """The ground station's identity, timeouts and retries."""

    sysid: int = 255  # the usual GCS system id (QGroundControl, MAVProxy)
    compid: int = mavlink.MAV_COMP_ID_MISSIONPLANNER
    heartbeat_period_s: float = 1.0  # our own HEARTBEAT, 1 Hz by convention
    vessel_lost_s: float = 5.0  # a vessel is lost after this long without its heartbeat (4-5 missed)
    mission_timeout_s: float = 1.5  # the mission protocol's default timeout
    mission_retries: int = 5  # the mission protocol's retry limit
    command_timeout_s: float = 0.5  # between COMMAND_LONG attempts (MAVSDK: about 0.5 s)
    command_retries: int = 3
    command_in_progress_s: float = 10.0  # how long MAV_RESULT_IN_PROGRESS may keep us waiting

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255 or not 0 <= self.compid <= 255:
            raise ValueError(f"sysid must be 1-255 and compid 0-255, got {self.sysid}, {self.compid}")
        for name in ("heartbeat_period_s", "vessel_lost_s", "mission_timeout_s", "command_timeout_s",
                     "command_in_progress_s"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        if self.mission_retries < 0 or self.command_retries < 0:
            raise ValueError("retries must be >= 0")


class GroundStation(MissionTransfers):
    """A MAVLink ground station on one UDP socket; open with :meth:`open`, close with
    :meth:`close` (or ``async with``). Run :meth:`heartbeat_loop` in the owner's TaskGroup so
    the vessels see a ground station (and, on ``udpout:``, know where to send)."""

    def __init__(self, *, params: GcsParams, vessel_addrs: dict[int, Address], tlog_dir: Path | None,
                 on_event: Callable[[StatusEvent], None] | None) -> None:
        self.params = params
        self.link: MavEndpoint | None = None
        self.vessels: dict[int, VesselTelemetry] = {}
        self.events: list[StatusEvent] = []
        self._vessel_addrs = dict(vessel_addrs)
        self._tlog_dir = tlog_dir
        self._tlogs: dict[int, TlogWriter] = {}
        self._on_event = on_event
        self._subscriptions: list[tuple[int, frozenset[str], asyncio.Queue]] = []
        self._seen = asyncio.Event()
        self._progress = asyncio.Event()
        self._texts = StatusTextJoiner()

    # -- life cycle ---------------------------------------------------------------------------
    @classmethod
    async def open(
        cls,
        *,
        local_addr: Address | None = None,
        remote_addr: Address | None = None,
        vessel_addrs: dict[int, Address] | None = None,
        tlog_dir: Path | None = None,
        on_event: Callable[[StatusEvent], None] | None = None,
        params: GcsParams = GcsParams(),
        wake_interval_s: float = 0.0,
        signing_key: bytes | None = None,
    ) -> "GroundStation":
        """Bind ``local_addr`` (``udpin:``; an ephemeral loopback port if None) and, for
        ``udpout:``, send to ``remote_addr``. ``vessel_addrs`` fixes where commands to a sysid
        go; ``tlog_dir`` gets ``vessel-<sysid>.tlog`` per vessel; ``on_event`` is called with
        every STATUSTEXT as it arrives. ``wake_interval_s`` > 0 reads the vessels' traffic in
        batches, at most one wake of this process per interval (wall s;
        :meth:`autopilot.mavlink.link.MavEndpoint.open`): for a fleet stepping many times faster than
        real time, whose telemetry would otherwise wake the ground station thousands of times a
        second. ``signing_key``: sign with it and take only what is signed with it (the
        fleet's key; timestamps from the wall clock). Raises OSError if the port cannot be bound."""
        gcs = cls(params=params, vessel_addrs=vessel_addrs or {}, tlog_dir=tlog_dir, on_event=on_event)
        gcs.link = await MavEndpoint.open(sysid=params.sysid, compid=params.compid, local_addr=local_addr,
                                          remote_addr=remote_addr, on_message=gcs._handle, name="gcs",
                                          wake_interval_s=wake_interval_s, signing=wall_clock_setup(signing_key))
        return gcs

    async def close(self) -> None:
        if self.link is not None:
            self.link.close()
            await self.link.wait_closed()
        for tlog in self._tlogs.values():
            tlog.close()
        self._tlogs.clear()

    async def __aenter__(self) -> "GroundStation":
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def heartbeat_loop(self) -> None:
        """Send our HEARTBEAT (MAV_TYPE_GCS) at 1 Hz to every vessel heard or given an address
        (and to the ``udpout:`` remote): they answer whoever sends, so this is also how a vessel
        learns where to stream."""
        while True:
            if self.link is not None:
                self.send_heartbeat()
            await asyncio.sleep(self.params.heartbeat_period_s)

    def send_heartbeat(self) -> None:
        """One HEARTBEAT (MAV_TYPE_GCS), encoded once, to every address; recorded in each
        vessel's tlog."""
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE, 3)
        targets = {s: self._address_of(s) for s in set(self.vessels) | set(self._vessel_addrs)}
        addrs = {a for a in targets.values() if a is not None}
        if self.link.default_remote is not None:
            addrs.add(self.link.default_remote)
        if not addrs:
            return
        self.link.send_to_all(hb, sorted(addrs))
        for sysid, addr in targets.items():
            if addr is not None:
                self._tlog(sysid, hb.get_msgbuf())

    # -- discovery ----------------------------------------------------------------------------
    def alive(self, now_monotonic_s: float | None = None) -> list[int]:
        """Sysids whose heartbeat is fresh, in order."""
        now = time.monotonic() if now_monotonic_s is None else now_monotonic_s
        return sorted(s for s, v in self.vessels.items() if v.age_s(now) <= self.params.vessel_lost_s)

    async def wait_for_vessels(self, sysids: Collection[int], *, timeout_s: float) -> None:
        """Wait until every sysid in ``sysids`` has sent a heartbeat; raises
        :class:`VesselNotFound` naming the missing ones."""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    self._seen.clear()  # before the check: a heartbeat in between is not lost
                    if set(sysids) <= set(self.alive()):
                        break
                    await self._seen.wait()
        except TimeoutError:
            missing = sorted(set(sysids) - set(self.alive()))
            raise VesselNotFound(f"no heartbeat from vessel(s) {', '.join(map(str, missing))} "
                                 f"within {timeout_s:g} s") from None

    async def discover(self, *, timeout_s: float, settle_s: float = 2.2) -> list[int]:
        """Wait for the first vessel, then ``settle_s`` more (two heartbeat periods) for the
        rest; returns the sysids seen. Raises :class:`VesselNotFound` if none in ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    self._seen.clear()
                    if self.alive():
                        break
                    await self._seen.wait()
        except TimeoutError:
            raise VesselNotFound(f"no vessel heartbeat within {timeout_s:g} s") from None
        await asyncio.sleep(settle_s)
        return self.alive()

    async def wait_for_progress(self, *, timeout_s: float) -> None:
        """Until a message that may end or advance a mission arrives (HEARTBEAT, MISSION_CURRENT,
        MISSION_ITEM_REACHED, STATUSTEXT), or ``timeout_s`` passes."""
        self._progress.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._progress.wait()

    # -- receiving ----------------------------------------------------------------------------
    def _handle(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        sysid = msg.get_srcSystem()
        if sysid == SIM_SYSID:  # the simulator's answer to release_simulator: no vessel
            for want_sysid, types, queue in self._subscriptions:
                if want_sysid == sysid and msg.get_type() in types:
                    queue.put_nowait(msg)
            return
        if msg.get_srcComponent() != VESSEL_COMPID or sysid == self.params.sysid:
            return  # another ground station, a camera, ourselves: not a vessel
        mtype = msg.get_type()
        vessel = self.vessels.get(sysid)
        if vessel is None:
            if mtype != "HEARTBEAT" or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return  # vessels are discovered by an autopilot's heartbeat
            vessel = self.vessels[sysid] = VesselTelemetry(sysid=sysid)
        self._tlog(sysid, msg.get_msgbuf())
        self._update(vessel, msg, addr)
        for want_sysid, types, queue in self._subscriptions:
            if want_sysid == sysid and mtype in types:
                queue.put_nowait(msg)

    def _update(self, v: VesselTelemetry, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        if mtype in PROGRESS_MESSAGES:
            self._progress.set()
        if mtype == "STATUSTEXT":
            text = self._texts.text(v.sysid, msg)
            if text is None:
                return  # a chunk of a longer text: wait for the rest
            event = StatusEvent(sysid=v.sysid, time_s=v.time_s, wall_s=time.time(), severity=msg.severity,
                                text=text)
            v.events.append(event)
            self.events.append(event)
            if self._on_event is not None:
                self._on_event(event)
            return
        v.update(msg, addr, now_monotonic_s=time.monotonic())
        if mtype == "HEARTBEAT":
            self._seen.set()

    @contextlib.contextmanager
    def _subscribe(self, sysid: int, types: Collection[str]) -> Iterator[asyncio.Queue]:
        """A queue of the vessel's messages of these types, from now until the block ends."""
        entry = (sysid, frozenset(types), asyncio.Queue())
        self._subscriptions.append(entry)
        try:
            yield entry[2]
        finally:
            self._subscriptions.remove(entry)

    async def _next_for_us(self, queue: asyncio.Queue, *, timeout_s: float, mission_type: int | None = None,
                           accept: Callable[[mavlink.MAVLink_message], bool] = lambda m: True,
                           ) -> mavlink.MAVLink_message:
        """The next message addressed to us (or broadcast) that ``accept`` takes, within
        ``timeout_s``; raises TimeoutError."""
        async with asyncio.timeout(timeout_s):
            while True:
                msg = await queue.get()
                target_sys = getattr(msg, "target_system", 0)
                target_comp = getattr(msg, "target_component", 0)
                if target_sys not in (0, self.params.sysid) or target_comp not in (0, self.params.compid):
                    continue  # another ground station's transaction
                if mission_type is not None and getattr(msg, "mission_type", 0) != mission_type:
                    continue
                if accept(msg):
                    return msg

    # -- sending ------------------------------------------------------------------------------
    def _address_of(self, sysid: int) -> Address | None:
        if sysid in self._vessel_addrs:
            return self._vessel_addrs[sysid]
        vessel = self.vessels.get(sysid)
        if vessel is not None and vessel.address is not None:
            return vessel.address
        return self.link.default_remote if self.link is not None else None

    def send(self, sysid: int, msg: mavlink.MAVLink_message, addr: Address | None = None) -> None:
        """Send to a vessel (and record it in that vessel's tlog); with ``addr``, to a system
        there that is not a vessel (the simulator; no tlog)."""
        if self.link is None:
            raise GcsError("the ground station is closed")
        if addr is not None:
            self.link.send(msg, addr)
            return
        addr = self._address_of(sysid)
        if addr is None:
            raise VesselNotFound(f"no address for vessel {sysid}: no heartbeat seen from it")
        self.link.send(msg, addr)
        self._tlog(sysid, msg.get_msgbuf())

    def _tlog(self, sysid: int, frame: bytes) -> None:
        if self._tlog_dir is None:
            return
        writer = self._tlogs.get(sysid)
        if writer is None:
            writer = self._tlogs[sysid] = TlogWriter(self._tlog_dir / f"vessel-{sysid}.tlog")
        writer.write(frame)

    def flush_tlogs(self) -> None:
        for tlog in self._tlogs.values():
            tlog.flush()

    # -- command protocol ---------------------------------------------------------------------
    async def command(self, sysid: int, command: int, *params: float, addr: Address | None = None) -> None:
        """COMMAND_LONG ``command`` with up to 7 params; returns on MAV_RESULT_ACCEPTED, raises
        :class:`Refused` on another result and :class:`NoResponse` without any answer. ``addr``:
        to a system there that is not a vessel (see :meth:`send`)."""
        p = self.params
        values = [float(v) for v in params] + [0.0] * (7 - len(params))
        name = enum_name("MAV_CMD", command)
        with self._subscribe(sysid, ("COMMAND_ACK",)) as queue:
            for confirmation in range(p.command_retries + 1):
                self.send(sysid, mavlink.MAVLink_command_long_message(
                    sysid, VESSEL_COMPID, command, confirmation, *values), addr)
                wait_s = p.command_timeout_s
                try:
                    while True:
                        ack = await self._next_for_us(queue, timeout_s=wait_s, accept=lambda m: m.command == command)
                        if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                            return
                        if ack.result != mavlink.MAV_RESULT_IN_PROGRESS:
                            raise Refused(sysid, name, enum_name("MAV_RESULT", ack.result))
                        wait_s = p.command_in_progress_s  # the vessel is working on it: wait, do not resend
                except TimeoutError:
                    continue
        raise NoResponse(f"vessel {sysid}: no COMMAND_ACK for {name} after {p.command_retries} retries")

    async def request_message(self, sysid: int, message_id: int, reply_type: str, *,
                              timeout_s: float) -> mavlink.MAVLink_message:
        """REQUEST_MESSAGE ``message_id`` (MAV_CMD 512) and the ``reply_type`` message that
        follows its COMMAND_ACK; raises :class:`NoResponse` if it does not come in ``timeout_s``."""
        with self._subscribe(sysid, (reply_type,)) as queue:
            await self.command(sysid, mavlink.MAV_CMD_REQUEST_MESSAGE, message_id)
            try:
                return await self._next_for_us(queue, timeout_s=timeout_s)
            except TimeoutError:
                raise NoResponse(f"vessel {sysid}: no {reply_type} within {timeout_s:g} s") from None

    async def release_simulator(self, sim_addr: Address) -> None:
        """End the hold at t = 0 of a simulator started with ``--hold`` (sysid 250, compid 1, its
        HIL port ``sim_addr``): COMMAND_LONG MAV_CMD_DO_PAUSE_CONTINUE param1 = 1, retried as
        :meth:`command` does; raises :class:`GcsError` (one line) unless it is ACCEPTED."""
        try:
            await self.command(SIM_SYSID, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0, addr=sim_addr)
        except (NoResponse, Refused) as exc:
            raise GcsError(f"the simulator at {sim_addr[0]}:{sim_addr[1]} was not released: {exc}") from None

    async def arm(self, sysid: int, *, arm: bool = True) -> None:
        await self.command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    async def set_mode(self, sysid: int, mode: str | int) -> None:
        """DO_SET_MODE with Rover's custom mode: its number (e.g. a :class:`Mode`) or its name
        (:data:`autopilot.mavlink.modes.ROVER_MODE_NAMES`; ValueError for one Rover does not have)."""
        number = mode_number(mode) if isinstance(mode, str) else int(mode)
        await self.command(sysid, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    async def start_mission(self, sysid: int) -> None:
        """MISSION_START from the first item."""
        await self.command(sysid, mavlink.MAV_CMD_MISSION_START)


# ------------------------------------------------------------------------------------------------
# The fleet's mission, as both ``fleetpilot gcs`` and the launcher fly it
# ------------------------------------------------------------------------------------------------
@contextlib.asynccontextmanager
async def _first_failure():
    """A task group whose first GcsError is raised as itself (not in an ExceptionGroup), so
    callers catch it as they catch one vessel's refusal."""
    try:
        async with asyncio.TaskGroup() as tg:
            yield tg
    except ExceptionGroup as group:
        first = group.exceptions[0]
        if isinstance(first, GcsError):
            raise first from None
        raise


async def arm_all(gcs: GroundStation, sysids: Sequence[int], *, arm: bool = True) -> None:
    """Arm (or disarm) every vessel (concurrently); the first failure is raised."""
    async with _first_failure() as tg:
        for s in sysids:
            tg.create_task(gcs.arm(s, arm=arm), name=f"{'arm' if arm else 'disarm'}-{s}")


async def start_fleet(gcs: GroundStation, *, leader: int, followers: Sequence[int]) -> None:
    """Start the formation: the leader DO_SET_MODE AUTO then MISSION_START (as MAVSDK's
    ``start_mission`` does), every follower DO_SET_MODE FOLLOW; the first failure is raised."""
    async with _first_failure() as tg:
        for s in followers:
            tg.create_task(gcs.set_mode(s, Mode.FOLLOW), name=f"follow-{s}")
        await gcs.set_mode(leader, Mode.AUTO)
        await gcs.start_mission(leader)


async def hold_all(gcs: GroundStation, sysids: Sequence[int]) -> None:
    async with _first_failure() as tg:
        for s in sysids:
            tg.create_task(gcs.set_mode(s, Mode.HOLD), name=f"hold-{s}")


def mission_complete(leader: VesselTelemetry | None, *, last_seq: int) -> bool:
    """The mission has ended: the leader reached its last item (MISSION_ITEM_REACHED, or
    MISSION_CURRENT's state MISSION_STATE_COMPLETE) and holds (Rover's HOLD)."""
    if leader is None or leader.custom_mode != Mode.HOLD:
        return False
    return last_seq in leader.reached_seqs or leader.mission_state == mavlink.MISSION_STATE_COMPLETE
