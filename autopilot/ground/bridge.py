"""The MQTT bridge (issue 7): the fleet's MAVLink telemetry out to an MQTT broker, shore
commands back in, never in the way of an autopilot.

**Two sides, one process.** The *MAVLink side* is a ground station
(:class:`autopilot.ground.station.GroundStation`, system id 245 by default, so it coexists with
QGroundControl or ``fleetpilot gcs`` as 255): with a scenario it talks to each vessel's own GCS
port, ``127.0.0.1:FleetPorts(port_base).vessel_gcs(sysid)``, heartbeating there at 1 Hz so the
vessel streams its telemetry back (ArduPilot style); without one it listens on ``--connect``
like any ground station. The *MQTT side* is aiomqtt (:mod:`autopilot.ground.mqtt_sessions`, which
alone imports it: the rest of fleetpilot never needs a broker). Between them: an :class:`autopilot.ground.outbox.Outbox` (bounded, drop
oldest, drops counted), a table of vessel statuses and a bounded command inbox. The MAVLink
side never awaits the broker; the MQTT side reconnects on its own with exponential backoff and
full jitter (:func:`autopilot.ground.mqtt_sessions.reconnect_delay_s`).

**Topics** (``<fleet>`` is ``--fleet``, else the scenario's ``name``, else ``fleet``):

- ``fleetpilot/<fleet>/vessel/<sysid>/state``, QoS 0, every ``state_period_s`` (2 Hz) while the
  vessel is online, the latest values (not every GLOBAL_POSITION_INT): JSON ``{t_s, lat_deg,
  lon_deg, x_m, y_m, course_deg, speed_mps, mode, armed, slot_error_m}`` — see
  :func:`autopilot.ground.mqtt_topics.state_payload`;
- ``fleetpilot/<fleet>/vessel/<sysid>/status``, QoS 1, retained: ``online`` / ``offline``
  (offline before the first heartbeat, after ``vessel_lost_s`` without one, when the bridge
  stops, and when the bridge dies: see below);
- ``fleetpilot/<fleet>/bridge/status``, QoS 1, retained: ``online`` / ``offline``;
- ``fleetpilot/<fleet>/bridge/dropped``, QoS 1, retained: JSON ``{state_dropped_total,
  events_dropped_total, text}`` after the first drop (what a bounded queue lost while the broker
  was away or slow; each report is also a ``bridge_dropped`` event);
- ``fleetpilot/<fleet>/events``, QoS 1: JSON ``{t_s, sysid, kind, text}`` (+ fields per kind),
  kinds :data:`autopilot.ground.mqtt_topics.EVENT_KINDS`;
- ``fleetpilot/<fleet>/cmd`` (subscribed, QoS 1): JSON ``{"id": any, "cmd": "hold"|"start",
  "sysid": N}``, answered on ``fleetpilot/<fleet>/cmd/ack`` (QoS 1) with JSON ``{id, ok,
  result, error}`` — see :func:`autopilot.ground.shore_commands.parse_command` and :func:`autopilot.ground.shore_commands.command_plan`.

**The last will, per vessel.** MQTT gives one will per connection, and a status must read
``offline`` when the bridge dies however it dies. So every status topic has its own
connection whose will it is: one *bridge session* (will ``bridge/status`` = ``offline``; it
publishes state, events and acks and receives commands) and one small *presence session* per
vessel (will ``vessel/<sysid>/status`` = ``offline``; it publishes only that retained status).
A killed bridge closes every TCP connection at once, so the broker publishes every will; a
stopped bridge publishes ``offline`` itself before its clean DISCONNECT (which discards the
will). A consumer reads one topic per vessel and needs no other rule.

Times: ``t_s`` is the vessel's simulation time (``time_boot_ms``); every rate and timeout of the
bridge itself is wall-clock (monotonic) seconds.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import sys
import time
import urllib.parse
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.slots import formation_slots_fwd_stbd_m
from autopilot.ground.errors import GcsError, Refused
from autopilot.ground.mqtt_sessions import MqttSessions
from autopilot.ground.mqtt_topics import (
    OFFLINE, ONLINE, Topics, ack_payload, event_payload, state_payload, statustext_event, to_json,
)
from autopilot.ground.outbox import Outbox, Publication
from autopilot.ground.progress import slot_error_m
from autopilot.ground.shore_commands import CommandError, ShoreCommand, command_plan, parse_command
from autopilot.ground.sim_events import JsonlTail, collision_event
from autopilot.ground.station import GcsParams, GroundStation
from autopilot.ground.vessel_telemetry import SLOT_ERROR_VALUE_NAME, StatusEvent, VesselTelemetry
from autopilot.mavlink.link import Address, parse_udp_url
from autopilot.ports import FleetPorts
from autopilot.scenario import Scenario

LOG = logging.getLogger("fleetpilot.bridge")

DEFAULT_FLEET = "fleet"
DEFAULT_MQTT_PORT = 1883


# ------------------------------------------------------------------------------------------------
# Parameters and set-up
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class BridgeParams:
    """The bridge's identity, rates, bounds and timeouts (wall-clock seconds)."""

    #: our MAVLink system id: not 255 (QGroundControl, ``fleetpilot gcs``), so both coexist
    gcs_sysid: int = 245
    #: how often the latest state of each vessel is published (2 Hz: the issue asks >= 1 Hz)
    state_period_s: float = 0.5
    #: our own HEARTBEAT to the vessels (1 Hz by convention)
    heartbeat_period_s: float = 1.0
    #: a vessel reads offline after this long without its heartbeat (4-5 missed, as MAVSDK's heartbeat watchdog)
    vessel_lost_s: float = 5.0
    #: bound of the state queue while the broker is away or slow (drop oldest), messages
    state_queue_max: int = 600
    #: bound of the event/ack queue (drop oldest, only after this many), messages
    event_queue_max: int = 10_000
    #: bound of commands waiting for the MAVLink side; beyond it a command is refused at once
    command_queue_max: int = 32
    #: reconnection backoff: first ceiling and cap, seconds (full jitter below the ceiling)
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 10.0
    #: MQTT keepalive (the broker fires a will after 1.5 x this without traffic), seconds
    mqtt_keepalive_s: int = 10
    #: bound of every MQTT operation (connect, subscribe, publish), seconds
    mqtt_timeout_s: float = 5.0
    #: how long a clean stop may take to publish offline statuses and disconnect, seconds
    shutdown_timeout_s: float = 3.0
    #: how often the loops look at their inputs (new queue items, stop, the sim-events file), s
    poll_s: float = 0.25
    #: shore command retries (MAVLink's command protocol as MAVSDK runs it: about 0.5 s apart, 3 retries)
    command_timeout_s: float = 0.5
    command_retries: int = 3

    def __post_init__(self) -> None:
        if not 1 <= self.gcs_sysid <= 255:
            raise ValueError(f"gcs_sysid must be 1-255, got {self.gcs_sysid}")
        for name in ("state_period_s", "heartbeat_period_s", "vessel_lost_s", "reconnect_min_s",
                     "reconnect_max_s", "mqtt_timeout_s", "shutdown_timeout_s", "poll_s", "command_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be >= reconnect_min_s")
        for name in ("state_queue_max", "event_queue_max", "command_queue_max", "mqtt_keepalive_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.command_retries < 0:
            raise ValueError(f"command_retries must be >= 0, got {self.command_retries}")


@dataclass(frozen=True, kw_only=True)
class BridgeSetup:
    """What one bridge connects: the broker, the fleet (a scenario, or a MAVLink URL to listen
    on), the fleet's name for topics and the simulator's events file to tail."""

    mqtt_host: str
    mqtt_port: int = DEFAULT_MQTT_PORT
    fleet: str = DEFAULT_FLEET
    scenario: Scenario | None = None
    ports: FleetPorts = FleetPorts()
    #: without a scenario: a pymavlink-style UDP URL (autopilot.mavlink.link.parse_udp_url)
    connect_url: str | None = None
    sim_events_path: Path | None = None
    #: the fleet's MAVLink signing key (None: unsigned)
    signing_key: bytes | None = field(default=None, repr=False)


def parse_mqtt_url(url: str) -> tuple[str, int]:
    """``mqtt://HOST[:PORT]`` to (host, port); the port defaults to 1883. Raises ValueError with
    a one-line message on anything else (TLS, credentials and paths are not supported)."""
    parts = urllib.parse.urlsplit(url)
    example = "such as mqtt://127.0.0.1:1883"
    if parts.scheme != "mqtt":
        raise ValueError(f"{url!r} is not an MQTT URL {example}")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{url!r}: the port must be a number in 1-65535") from None
    if not parts.hostname or parts.username or parts.password or parts.path not in ("", "/") \
            or parts.query or parts.fragment:
        raise ValueError(f"{url!r}: give only a host and a port, {example}")
    if port is not None and not 0 < port < 65536:
        raise ValueError(f"{url!r}: the port must be in 1-65535")
    return parts.hostname, DEFAULT_MQTT_PORT if port is None else port


def check_fleet_name(name: str) -> str:
    """A fleet name usable as one MQTT topic level; raises ValueError otherwise."""
    if not name or any(c in name for c in "/+#\x00"):
        raise ValueError(f"fleet name {name!r} must be non-empty, without '/', '+', '#'")
    return name


def bridge_command(*, mqtt_url: str, scenario_path: Path | str | None = None, port_base: int = 0,
                   sim_events_path: Path | str | None = None, fleet: str | None = None) -> list[str]:
    """The argv that runs a bridge as a subprocess (``sys.executable -m autopilot bridge ...``),
    for the launcher (``fleetpilot run/up --mqtt URL``). Raises ValueError on a bad URL, so a
    launcher can refuse it before it starts anything."""
    parse_mqtt_url(mqtt_url)
    argv = [sys.executable, "-m", "autopilot", "bridge", "--mqtt", mqtt_url, "--port-base", str(int(port_base))]
    if fleet is not None:
        argv += ["--fleet", check_fleet_name(fleet)]
    if sim_events_path is not None:
        argv += ["--sim-events", str(sim_events_path)]
    if scenario_path is not None:
        argv.append(str(scenario_path))
    return argv


# ------------------------------------------------------------------------------------------------
# The bridge
# ------------------------------------------------------------------------------------------------
class _ObservedStation(GroundStation):
    """A :class:`GroundStation` that also hands every message of a known vessel to ``observer``
    (after its own bookkeeping): the bridge needs MISSION_ITEM_REACHED as it arrives and the
    time of each SLOT_ERR, which :class:`VesselTelemetry` does not keep."""

    observer: Callable[[VesselTelemetry, mavlink.MAVLink_message], None] | None = None

    def _update(self, v: VesselTelemetry, msg: mavlink.MAVLink_message, addr: Address) -> None:
        super()._update(v, msg, addr)
        if self.observer is not None:
            self.observer(v, msg)


@dataclass(kw_only=True)
class _SlotReport:
    """A vessel's own slot error (NAMED_VALUE_FLOAT SLOT_ERR), m, and when it came (monotonic s)."""

    slot_error_m: float
    monotonic_s: float


class Bridge:
    """One bridge process; :meth:`run` until ``stop`` is set."""

    def __init__(self, *, setup: BridgeSetup, params: BridgeParams = BridgeParams()) -> None:
        self.setup = setup
        self.params = params
        self.topics = Topics(fleet=check_fleet_name(setup.fleet))
        self.outbox = Outbox(state_max=params.state_queue_max, event_max=params.event_queue_max)
        #: sysid -> "online"/"offline", written by the MAVLink side, published by the presence sessions
        self.statuses: dict[int, str] = {}
        self.station: _ObservedStation | None = None
        self._inbox: asyncio.Queue[bytes] = asyncio.Queue(maxsize=params.command_queue_max)
        self._slot_reports: dict[int, _SlotReport] = {}
        self._command_locks: dict[int, asyncio.Lock] = {}
        self._stopping = asyncio.Event()
        self.mqtt = MqttSessions(host=setup.mqtt_host, port=setup.mqtt_port, params=params, topics=self.topics,
                                 outbox=self.outbox, statuses=self.statuses, inbox=self._inbox,
                                 stopping=self._stopping, ack=self._ack)
        scenario = setup.scenario
        self._vessel_addrs: dict[int, Address] = {}
        self._slots: dict[int, tuple[float, float]] = {}
        if scenario is not None:
            self._vessel_addrs = {v.sysid: (setup.ports.host, setup.ports.vessel_gcs(v.sysid))
                                  for v in scenario.vessels}
            self._slots = formation_slots_fwd_stbd_m(scenario.formation, [f.sysid for f in scenario.followers])
            for sysid in self._vessel_addrs:
                self.statuses[sysid] = OFFLINE

    # -- life cycle ---------------------------------------------------------------------------
    async def open_mavlink(self) -> None:
        """Open the MAVLink side's socket; raises OSError if it cannot be bound, ValueError on
        a bad ``connect_url``."""
        gcs_params = GcsParams(sysid=self.params.gcs_sysid, heartbeat_period_s=self.params.heartbeat_period_s,
                               vessel_lost_s=self.params.vessel_lost_s,
                               command_timeout_s=self.params.command_timeout_s,
                               command_retries=self.params.command_retries)
        local: Address | None = (self.setup.ports.host, 0)
        remote: Address | None = None
        if self.setup.scenario is None:
            mode, addr = parse_udp_url(self.setup.connect_url or f"udpin:0.0.0.0:{self.setup.ports.gcs_output}")
            local, remote = (addr, None) if mode == "udpin" else ((self.setup.ports.host, 0), addr)
        station = await _ObservedStation.open(local_addr=local, remote_addr=remote, vessel_addrs=self._vessel_addrs,
                                              params=gcs_params, on_event=self._on_status_event,
                                              signing_key=self.setup.signing_key)
        station.observer = self._on_vessel_message
        self.station = station

    async def run(self, *, stop: asyncio.Event) -> None:
        """Run both sides until ``stop`` is set, then publish offline statuses, disconnect and
        close the UDP socket (within ``shutdown_timeout_s``)."""
        if self.station is None:
            await self.open_mavlink()
        assert self.station is not None
        try:
            async with asyncio.TaskGroup() as tg:
                mavlink_side = [
                    tg.create_task(self._heartbeat_loop(), name="mavlink-heartbeat"),
                    tg.create_task(self._sample_loop(), name="mavlink-sample"),
                    tg.create_task(self._command_loop(), name="mavlink-commands"),
                ]
                if self.setup.sim_events_path is not None:
                    mavlink_side.append(tg.create_task(self._sim_events_loop(self.setup.sim_events_path),
                                                       name="sim-events"))
                mqtt_side = tg.create_task(self.mqtt.run(), name="mqtt")
                await stop.wait()  # the process's lifetime: until SIGINT/SIGTERM
                LOG.info("stopping: publishing offline statuses")
                for task in mavlink_side:  # nothing new comes in; what is queued is still sent
                    task.cancel()
                for sysid in self.statuses:
                    self.statuses[sysid] = OFFLINE
                self._stopping.set()
                try:
                    async with asyncio.timeout(self.params.shutdown_timeout_s):
                        await mqtt_side
                except TimeoutError:
                    LOG.warning("the broker did not take the offline statuses within %g s",
                                self.params.shutdown_timeout_s)
        finally:
            await self.station.close()

    # -- MAVLink side ---------------------------------------------------------------------------
    def known_sysids(self) -> list[int]:
        """The fleet: the scenario's vessels, else every vessel heard so far."""
        if self.setup.scenario is not None:
            return sorted(self._vessel_addrs)
        return sorted(self.station.vessels) if self.station is not None else []

    def _on_vessel_message(self, v: VesselTelemetry, msg: mavlink.MAVLink_message) -> None:
        mtype = msg.get_type()
        if mtype == "NAMED_VALUE_FLOAT":
            if msg.name.rstrip("\x00") == SLOT_ERROR_VALUE_NAME and math.isfinite(msg.value):
                self._slot_reports[v.sysid] = _SlotReport(slot_error_m=float(msg.value), monotonic_s=time.monotonic())
        elif mtype == "MISSION_ITEM_REACHED":
            self._event(event_payload(t_s=v.time_s, sysid=v.sysid, kind="waypoint_reached",
                                      text=f"waypoint {msg.seq} reached", seq=msg.seq))

    def _on_status_event(self, status: StatusEvent) -> None:
        """A vessel's STATUSTEXT (whole: the ground station joins MAVLink 2 chunks) as an event."""
        kind, extra = statustext_event(status.text)
        self._event(event_payload(t_s=status.time_s, sysid=status.sysid, kind=kind, text=status.text, **extra))

    def _event(self, payload: Mapping[str, Any]) -> None:
        self.outbox.put_event(Publication(topic=self.topics.events, payload=to_json(payload), qos=1))

    def _ack(self, *, command_id: Any, ok: bool, result: str | None, error: str | None) -> None:
        LOG.info("command %s: %s", json.dumps(command_id), "ok" if ok else f"refused: {error}")
        self.outbox.put_event(Publication(topic=self.topics.cmd_ack, qos=1, payload=to_json(
            ack_payload(command_id=command_id, ok=ok, result=result, error=error))))

    async def _heartbeat_loop(self) -> None:
        """Our HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) to every vessel's GCS port of the
        scenario, every vessel heard and the ``udpout:`` remote, at 1 Hz: the vessels stream
        their telemetry to ground stations that talk to them."""
        assert self.station is not None and self.station.link is not None
        link = self.station.link
        while True:
            addrs = set(self._vessel_addrs.values())
            addrs.update(v.address for v in self.station.vessels.values() if v.address is not None)
            if link.default_remote is not None:
                addrs.add(link.default_remote)
            hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   mavlink.MAV_STATE_ACTIVE, 3)
            link.send_to_all(hb, sorted(addrs))
            await asyncio.sleep(self.params.heartbeat_period_s)

    async def _sample_loop(self) -> None:
        """Every ``state_period_s``: each vessel's status (online while its heartbeat is fresh)
        and, while online with a position, its latest state into the outbox."""
        assert self.station is not None
        while True:
            now = time.monotonic()
            self.station.events.clear()  # the ground station's STATUSTEXT history: not kept here
            for sysid in self.known_sysids():
                v = self.station.vessels.get(sysid)
                if v is not None:
                    v.events.clear()
                online = v is not None and v.age_s(now) <= self.params.vessel_lost_s
                status = ONLINE if online else OFFLINE
                if self.statuses.get(sysid) != status:
                    LOG.info("vessel %d %s", sysid, status)
                    self.statuses[sysid] = status
                if online and v is not None and v.lat_deg is not None:
                    self.outbox.put_state(Publication(topic=self.topics.state(sysid),
                                                      payload=to_json(self._state_of(v, now)), qos=0))
            await asyncio.sleep(self.params.state_period_s)

    def _state_of(self, v: VesselTelemetry, now_monotonic_s: float) -> dict[str, Any]:
        scenario = self.setup.scenario
        origin = scenario.world.origin if scenario is not None else None
        return state_payload(telemetry=v, origin=origin, slot_error_m=self._slot_error_m(v, now_monotonic_s))

    def _slot_error_m(self, v: VesselTelemetry, now_monotonic_s: float) -> float | None:
        """The vessel's own SLOT_ERR if fresh, else from the scenario's slot and the leader's
        fresh position and course over ground, else None."""
        report = self._slot_reports.get(v.sysid)
        if report is not None and now_monotonic_s - report.monotonic_s <= self.params.vessel_lost_s:
            return report.slot_error_m
        scenario = self.setup.scenario
        if scenario is None or v.sysid not in self._slots or self.station is None or v.lat_deg is None:
            return None
        leader = self.station.vessels.get(scenario.leader.sysid)
        if leader is None or leader.lat_deg is None or leader.lon_deg is None or leader.course_rad is None \
                or leader.age_s(now_monotonic_s) > self.params.vessel_lost_s:
            return None
        origin = scenario.world.origin
        return slot_error_m(leader_xy_m=origin.to_local_m(leader.lat_deg, leader.lon_deg),
                            leader_course_rad=leader.course_rad,
                            follower_xy_m=origin.to_local_m(v.lat_deg, v.lon_deg),
                            slot_fwd_stbd_m=self._slots[v.sysid])

    async def _command_loop(self) -> None:
        """Shore commands from the inbox: a malformed one is answered at once and changes
        nothing; a good one runs as its own task (one at a time per vessel)."""
        async with asyncio.TaskGroup() as tg:
            while True:
                payload = await self._inbox.get()  # an internal queue, fed by the MQTT side
                try:
                    command = parse_command(payload, sysids=self.known_sysids())
                except CommandError as exc:
                    self._ack(command_id=exc.command_id, ok=False, result=None, error=str(exc))
                    continue
                tg.create_task(self._execute(command), name=f"command-{command.cmd}-{command.sysid}")

    async def _execute(self, command: ShoreCommand) -> None:
        assert self.station is not None
        scenario = self.setup.scenario
        plan = command_plan(command, leader_sysid=scenario.leader.sysid if scenario is not None else None)
        lock = self._command_locks.setdefault(command.sysid, asyncio.Lock())
        async with lock:
            try:
                for number, params in plan:
                    await self.station.command(command.sysid, number, *params)
            except Refused as exc:
                self._ack(command_id=command.id, ok=False, result=exc.result, error=str(exc))
                return
            except GcsError as exc:  # NoResponse, VesselNotFound: no answer at all
                self._ack(command_id=command.id, ok=False, result=None, error=str(exc))
                return
        self._ack(command_id=command.id, ok=True, result="MAV_RESULT_ACCEPTED", error=None)

    async def _sim_events_loop(self, path: Path) -> None:
        tail = JsonlTail(path)
        while True:
            for line in tail.read_new():
                try:
                    event = collision_event(line)
                except ValueError as exc:
                    LOG.warning("%s: %s", path, exc)
                    continue
                if event is not None:
                    self._event(event)
            await asyncio.sleep(self.params.poll_s)

async def run_bridge(*, setup: BridgeSetup, params: BridgeParams = BridgeParams(),
                     stop: asyncio.Event) -> None:
    """Open the bridge's MAVLink socket and run it until ``stop`` (for a launcher that runs the
    bridge as a task rather than a subprocess). Raises OSError if the socket cannot be bound."""
    bridge = Bridge(setup=setup, params=params)
    await bridge.open_mavlink()
    await bridge.run(stop=stop)
