"""The MQTT bridge (issue 7): the fleet's MAVLink telemetry out to an MQTT broker, shore
commands back in, never in the way of an autopilot.

**Two sides, one process.** The *MAVLink side* is a ground station
(:class:`autopilot.ground.station.GroundStation`, system id 245 by default, so it coexists with
QGroundControl or ``fleetpilot gcs`` as 255): with a scenario it talks to each vessel's own GCS
port, ``127.0.0.1:FleetPorts(port_base).vessel_gcs(sysid)``, heartbeating there at 1 Hz so the
vessel streams its telemetry back (ArduPilot style); without one it listens on ``--connect``
like any ground station. The *MQTT side* is aiomqtt (imported only here, inside functions: the
rest of fleetpilot never needs a broker). Between them: an :class:`Outbox` (bounded, drop
oldest, drops counted), a table of vessel statuses and a bounded command inbox. The MAVLink
side never awaits the broker; the MQTT side reconnects on its own with exponential backoff and
full jitter (:func:`reconnect_delay_s`).

**Topics** (``<fleet>`` is ``--fleet``, else the scenario's ``name``, else ``fleet``):

- ``fleetpilot/<fleet>/vessel/<sysid>/state``, QoS 0, every ``state_period_s`` (2 Hz) while the
  vessel is online, the latest values (not every GLOBAL_POSITION_INT): JSON ``{t_s, lat_deg,
  lon_deg, x_m, y_m, course_deg, speed_mps, mode, armed, slot_error_m}`` — see
  :func:`state_payload`;
- ``fleetpilot/<fleet>/vessel/<sysid>/status``, QoS 1, retained: ``online`` / ``offline``
  (offline before the first heartbeat, after ``vessel_lost_s`` without one, when the bridge
  stops, and when the bridge dies: see below);
- ``fleetpilot/<fleet>/bridge/status``, QoS 1, retained: ``online`` / ``offline``;
- ``fleetpilot/<fleet>/bridge/dropped``, QoS 1, retained: JSON ``{state_dropped_total,
  events_dropped_total, text}`` after the first drop (what a bounded queue lost while the broker
  was away or slow; each report is also a ``bridge_dropped`` event);
- ``fleetpilot/<fleet>/events``, QoS 1: JSON ``{t_s, sysid, kind, text}`` (+ fields per kind),
  kinds :data:`EVENT_KINDS`;
- ``fleetpilot/<fleet>/cmd`` (subscribed, QoS 1): JSON ``{"id": any, "cmd": "hold"|"start",
  "sysid": N}``, answered on ``fleetpilot/<fleet>/cmd/ack`` (QoS 1) with JSON ``{id, ok,
  result, error}`` — see :func:`parse_command` and :func:`command_plan`.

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
import contextlib
import json
import logging
import math
import os
import random
import sys
import time
import urllib.parse
from collections import deque
from collections.abc import Awaitable, Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.slots import formation_slots_fwd_stbd_m
from autopilot.formation.events import EventKind
from autopilot.ground.errors import GcsError, Refused
from autopilot.ground.progress import slot_error_m
from autopilot.ground.station import GcsParams, GroundStation
from autopilot.ground.vessel_telemetry import SLOT_ERROR_VALUE_NAME, StatusEvent, VesselTelemetry
from autopilot.geo import GeoOrigin
from autopilot.mavlink.link import Address, parse_udp_url
from autopilot.mavlink.modes import Mode, mode_name
from autopilot.ports import FleetPorts
from autopilot.ground.report import parse_event_text
from autopilot.scenario import Scenario

if TYPE_CHECKING:
    import aiomqtt

LOG = logging.getLogger("fleetpilot.bridge")

TOPIC_ROOT = "fleetpilot"
DEFAULT_FLEET = "fleet"
DEFAULT_MQTT_PORT = 1883
ONLINE = "online"
OFFLINE = "offline"

EVENT_KINDS = ("mission_accepted", "waypoint_reached", "avoidance_entered", "avoidance_left",
               "virtual_obstacle", "failsafe", "collision", "statustext", "bridge_dropped")
COMMANDS = ("hold", "start")
_COMMAND_KEYS = frozenset({"id", "cmd", "sysid"})
#: The formation events published under their own kind (its value); the rest are "statustext".
_FORMATION_KINDS = frozenset({EventKind.AVOIDANCE_ENTERED, EventKind.AVOIDANCE_LEFT, EventKind.VIRTUAL_OBSTACLE})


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
    #: a vessel reads offline after this long without its heartbeat (4-5 missed, REFERENCE.md)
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
    #: shore command retries (REFERENCE.md "Commands": about 0.5 s apart, 3 retries)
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
# Topics and payloads (pure)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Topics:
    """The fleet's MQTT topics."""

    fleet: str

    @property
    def prefix(self) -> str:
        return f"{TOPIC_ROOT}/{self.fleet}"

    def state(self, sysid: int) -> str:
        return f"{self.prefix}/vessel/{sysid}/state"

    def status(self, sysid: int) -> str:
        return f"{self.prefix}/vessel/{sysid}/status"

    @property
    def bridge_status(self) -> str:
        return f"{self.prefix}/bridge/status"

    @property
    def bridge_dropped(self) -> str:
        return f"{self.prefix}/bridge/dropped"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def cmd(self) -> str:
        return f"{self.prefix}/cmd"

    @property
    def cmd_ack(self) -> str:
        return f"{self.prefix}/cmd/ack"


def to_json(obj: Mapping[str, Any]) -> bytes:
    """Compact JSON; a non-finite float is ``null`` (JSON has no NaN)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, Mapping):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    return json.dumps(clean(obj), separators=(",", ":"), allow_nan=False).encode()


def state_payload(*, telemetry: VesselTelemetry, origin: GeoOrigin | None,
                  slot_error_m: float | None) -> dict[str, Any]:
    """The ``state`` JSON of one vessel. ``t_s`` simulation time (s); ``lat_deg``/``lon_deg``
    WGS84; ``x_m``/``y_m`` local frame (x east, y north, m, from the scenario's ``world.origin``;
    null without a scenario); ``course_deg`` over ground (the heading when nearly stopped: the
    ground station's ``course_rad``), clockwise from north in [0, 360);
    ``speed_mps`` over ground; ``mode`` Rover's name of ``custom_mode``; ``armed``;
    ``slot_error_m`` distance to the formation slot (null when unknown)."""
    v = telemetry
    x_m = y_m = None
    if origin is not None and v.lat_deg is not None and v.lon_deg is not None:
        x_m, y_m = (round(c, 2) for c in origin.to_local_m(v.lat_deg, v.lon_deg))
    return {
        "t_s": None if v.time_s is None else round(v.time_s, 3),
        "lat_deg": None if v.lat_deg is None else round(v.lat_deg, 7),
        "lon_deg": None if v.lon_deg is None else round(v.lon_deg, 7),
        "x_m": x_m,
        "y_m": y_m,
        "course_deg": None if v.course_rad is None else round(math.degrees(v.course_rad) % 360.0, 2),
        "speed_mps": None if v.speed_mps is None else round(v.speed_mps, 3),
        "mode": mode_name(v.custom_mode),
        "armed": v.armed,
        "slot_error_m": None if slot_error_m is None or not math.isfinite(slot_error_m) else round(slot_error_m, 2),
    }


def event_payload(*, t_s: float | None, sysid: int | None, kind: str, text: str, **extra: Any) -> dict[str, Any]:
    """An ``events`` JSON: ``t_s`` simulation time (s; null when unknown, e.g. the bridge's own
    events), ``sysid`` the vessel (null for the bridge), ``kind`` one of :data:`EVENT_KINDS`."""
    assert kind in EVENT_KINDS, kind
    return {"t_s": None if t_s is None else round(t_s, 3), "sysid": sysid, "kind": kind, "text": text, **extra}


def statustext_event(text: str) -> tuple[str, dict[str, Any]]:
    """The event kind of a vessel's STATUSTEXT, and extra fields: formation events through
    :func:`autopilot.ground.report.parse_event_text` (``AVOID enter``/``AVOID leave``/``VOBST x= y=``
    and the older human texts; a virtual obstacle adds ``xy_m``), ``Mission accepted...`` (the
    vessel's mission server), any text containing "failsafe" (any case), else ``statustext``."""
    formation = parse_event_text(text)
    if formation is not None and formation.kind in _FORMATION_KINDS:
        extra: dict[str, Any] = {}
        if formation.xy_m is not None:
            extra["xy_m"] = list(formation.xy_m)
        return formation.kind.value, extra
    lowered = text.strip().lower()
    if lowered.startswith("mission accepted"):
        return "mission_accepted", {}
    if "failsafe" in lowered:
        return "failsafe", {}
    return "statustext", {}


def collision_event(line: Mapping[str, Any]) -> dict[str, Any] | None:
    """The ``collision`` event of a sim-events.jsonl line ``{"kind": "collision", "sysid",
    "with", "t_s"}``, or None for a line of another kind; raises ValueError on a malformed
    collision line."""
    if line.get("kind") != "collision":
        return None
    sysid, with_, t_s = line.get("sysid"), line.get("with"), line.get("t_s")
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not isinstance(with_, str) \
            or isinstance(t_s, bool) or not isinstance(t_s, (int, float)):
        raise ValueError(f"a collision line needs integer sysid, string with and number t_s: {dict(line)}")
    return event_payload(t_s=float(t_s), sysid=sysid, kind="collision", text=f"collision with {with_}",
                         **{"with": with_})


def reconnect_delay_s(attempt: int, *, min_s: float, max_s: float, rng: random.Random) -> float:
    """Exponential backoff with full jitter (M. Brooker, "Exponential Backoff And Jitter", AWS
    Architecture Blog, 2015): uniform in [0, min(max_s, min_s * 2**attempt)], seconds;
    ``attempt`` counts the failures since the last good connection, from 0."""
    ceiling_s = min(max_s, min_s * 2.0 ** min(attempt, 60))
    return rng.uniform(0.0, ceiling_s)


# ------------------------------------------------------------------------------------------------
# Shore commands (pure)
# ------------------------------------------------------------------------------------------------
class CommandError(ValueError):
    """A shore command that cannot be carried out; ``str()`` says what is wrong; ``command_id``
    is the command's ``id`` if one could be read."""

    def __init__(self, problem: str, *, command_id: Any = None) -> None:
        super().__init__(problem)
        self.command_id = command_id


@dataclass(frozen=True, kw_only=True)
class ShoreCommand:
    """A valid command from ``fleetpilot/<fleet>/cmd``; ``id`` is echoed in the ack."""

    id: Any
    cmd: str
    sysid: int


def parse_command(payload: bytes, *, sysids: Collection[int]) -> ShoreCommand:
    """Read ``{"id": any, "cmd": "hold"|"start", "sysid": N}``; ``sysids`` are the fleet's
    vessels. Raises :class:`CommandError` naming the problem (not JSON, not an object, an
    unknown key, a missing or unknown ``cmd``, a missing, non-integer or unknown ``sysid``)."""
    try:
        data = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CommandError(f"must be a JSON object {{\"id\", \"cmd\", \"sysid\"}}, got {type(data).__name__}")
    command_id = data.get("id")
    unknown = sorted(set(data) - _COMMAND_KEYS)
    if unknown:
        raise CommandError(f"unknown key {unknown[0]!r} (known: cmd, id, sysid)", command_id=command_id)
    cmd = data.get("cmd")
    if cmd is None:
        raise CommandError("missing \"cmd\" (one of: hold, start)", command_id=command_id)
    if not isinstance(cmd, str) or cmd not in COMMANDS:
        raise CommandError(f"unknown cmd {cmd!r} (one of: hold, start)", command_id=command_id)
    sysid = data.get("sysid")
    if sysid is None:
        raise CommandError("missing \"sysid\" (the target vessel)", command_id=command_id)
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise CommandError(f"sysid must be an integer, got {json.dumps(sysid)}", command_id=command_id)
    if sysid not in sysids:
        known = ", ".join(map(str, sorted(sysids))) or "none yet"
        raise CommandError(f"sysid {sysid} is not a vessel of this fleet (known: {known})", command_id=command_id)
    return ShoreCommand(id=command_id, cmd=cmd, sysid=sysid)


def command_plan(command: ShoreCommand, *, leader_sysid: int | None) -> tuple[tuple[int, tuple[float, ...]], ...]:
    """The COMMAND_LONGs (command, params) that carry out a shore command, in order. ``hold``:
    DO_SET_MODE HOLD. ``start``: the leader (or any vessel when the leader is unknown, i.e.
    without a scenario) DO_SET_MODE AUTO then MISSION_START, as MAVSDK's ``start_mission``
    does; a follower DO_SET_MODE FOLLOW. DO_SET_MODE's param1 1 is MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    param2 Rover's ``custom_mode``."""
    custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if command.cmd == "hold":
        return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.HOLD))),)
    if leader_sysid is None or command.sysid == leader_sysid:
        return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.AUTO))), (mavlink.MAV_CMD_MISSION_START, ()))
    return ((mavlink.MAV_CMD_DO_SET_MODE, (custom, float(Mode.FOLLOW))),)


def ack_payload(*, command_id: Any, ok: bool, result: str | None, error: str | None) -> dict[str, Any]:
    """The ``cmd/ack`` JSON: ``result`` the final MAV_RESULT name (null without an answer)."""
    return {"id": command_id, "ok": ok, "result": result, "error": error}


# ------------------------------------------------------------------------------------------------
# Between the two sides
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Publication:
    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False


@dataclass(kw_only=True)
class Outbox:
    """The bounded queues from the MAVLink side to the MQTT side. ``put_*`` never waits: when
    a queue is full its oldest message is dropped and counted. Events (and acks) are sent
    before states."""

    state_max: int
    event_max: int
    dropped_state: int = 0
    dropped_events: int = 0
    _state: deque[Publication] = field(default_factory=deque)
    _events: deque[Publication] = field(default_factory=deque)
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def put_state(self, pub: Publication) -> None:
        if len(self._state) >= self.state_max:
            self._state.popleft()
            self.dropped_state += 1
        self._state.append(pub)
        self.ready.set()

    def put_event(self, pub: Publication) -> None:
        if len(self._events) >= self.event_max:
            self._events.popleft()
            self.dropped_events += 1
        self._events.append(pub)
        self.ready.set()

    def peek(self) -> Publication | None:
        """The next message to send (it stays queued until :meth:`done`)."""
        if self._events:
            return self._events[0]
        return self._state[0] if self._state else None

    def done(self, pub: Publication) -> None:
        """``pub`` (from :meth:`peek`) reached the broker: remove it if it is still queued."""
        for queue in (self._events, self._state):
            if queue and queue[0] is pub:
                queue.popleft()
                return

    def __len__(self) -> int:
        return len(self._state) + len(self._events)


def dropped_text(*, state: int, events: int, why: str) -> str:
    parts = [f"{state} state message{'s' if state != 1 else ''}"] if state else []
    if events:
        parts.append(f"{events} event{'s' if events != 1 else ''}")
    return f"dropped {' and '.join(parts)} while the broker was {why}"


class JsonlTail:
    """Reads the complete new lines of a growing JSON-lines file (the simulator's
    sim-events.jsonl). A missing file is no lines yet; a file that shrank is read again from
    the start; a line that is not a JSON object is logged and skipped."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = b""
        self.bad_lines = 0

    def read_new(self) -> list[dict[str, Any]]:
        try:
            size = self.path.stat().st_size
            if size < self._offset:
                self._offset, self._partial = 0, b""
            if size == self._offset:
                return []
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read(size - self._offset)
        except FileNotFoundError:
            return []
        self._offset += len(data)
        *lines, self._partial = (self._partial + data).split(b"\n")
        out = []
        for raw in lines:
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
                if not isinstance(obj, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                self.bad_lines += 1
                LOG.warning("%s: skipped a line that is not a JSON object (%s): %r", self.path, exc, raw[:80])
                continue
            out.append(obj)
        return out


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


async def _wait_for(event: asyncio.Event, timeout_s: float) -> bool:
    """Wait for ``event`` at most ``timeout_s``; True if it is set."""
    try:
        async with asyncio.timeout(timeout_s):
            await event.wait()
        return True
    except TimeoutError:
        return event.is_set()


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
        self._rng = random.Random()
        #: (state, events) dropped and reported since the bridge started
        self._dropped_totals = (0, 0)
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
                                              params=gcs_params, on_event=self._on_status_event)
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
                mqtt_side = tg.create_task(self._mqtt_side(), name="mqtt")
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

    # -- MQTT side ------------------------------------------------------------------------------
    async def _mqtt_side(self) -> None:
        """The bridge session, and one presence session per vessel as vessels become known;
        returns when every session has finished after ``stop``."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._session(role="bridge", will_topic=self.topics.bridge_status,
                                         work=self._bridge_work), name="mqtt-bridge")
            started: set[int] = set()
            while not self._stopping.is_set():
                for sysid in list(self.statuses):
                    if sysid not in started:
                        started.add(sysid)
                        tg.create_task(self._session(
                            role=f"vessel-{sysid}", will_topic=self.topics.status(sysid),
                            work=lambda client, sysid=sysid: self._presence_work(client, sysid)),
                            name=f"mqtt-vessel-{sysid}")
                await _wait_for(self._stopping, self.params.poll_s)

    async def _session(self, *, role: str, will_topic: str,
                       work: Callable[["aiomqtt.Client"], Awaitable[None]]) -> None:
        """One MQTT connection whose will is ``will_topic`` = offline (retained): connect, run
        ``work`` until stop, publish ``offline`` and disconnect cleanly; after a failure or a lost
        connection, wait :func:`reconnect_delay_s` and connect again."""
        import aiomqtt

        p = self.params
        identifier = f"fleetpilot-bridge-{self.topics.fleet}-{os.getpid()}-{role}"
        attempt = 0
        while not self._stopping.is_set():
            client = aiomqtt.Client(self.setup.mqtt_host, self.setup.mqtt_port, identifier=identifier,
                                    will=aiomqtt.Will(will_topic, OFFLINE, qos=1, retain=True),
                                    keepalive=p.mqtt_keepalive_s, timeout=p.mqtt_timeout_s)
            try:
                async with client:
                    if role == "bridge":
                        LOG.info("connected to the broker %s:%d%s", self.setup.mqtt_host, self.setup.mqtt_port,
                                 f" after {attempt} failed attempt(s)" if attempt else "")
                    attempt = 0
                    await work(client)
                    await client.publish(will_topic, OFFLINE, qos=1, retain=True, timeout=p.mqtt_timeout_s)
                return
            except* aiomqtt.MqttError as group:
                reason = "; ".join(str(e) for e in group.exceptions)
            delay_s = reconnect_delay_s(attempt, min_s=p.reconnect_min_s, max_s=p.reconnect_max_s, rng=self._rng)
            if attempt == 0 or delay_s >= 1.0:
                # one voice for the broker: the presence sessions fail and retry alike, quietly
                level = logging.WARNING if role == "bridge" else logging.DEBUG
                LOG.log(level, "%s: broker %s:%d unavailable (%s); retrying in %.1f s", role,
                        self.setup.mqtt_host, self.setup.mqtt_port, reason, delay_s)
            attempt += 1
            await _wait_for(self._stopping, delay_s)

    async def _bridge_work(self, client: "aiomqtt.Client") -> None:
        """The bridge session: ``bridge/status`` online, subscribe to commands, then send the
        outbox (events first) and report what was dropped, until stop; then flush."""
        p = self.params
        await client.publish(self.topics.bridge_status, ONLINE, qos=1, retain=True, timeout=p.mqtt_timeout_s)
        await client.subscribe(self.topics.cmd, qos=1, timeout=p.mqtt_timeout_s)
        async with asyncio.TaskGroup() as tg:
            receiver = tg.create_task(self._receive_commands(client), name="mqtt-commands")
            why = "away"
            while True:
                await self._report_dropped(client, why=why)
                why = "slow"
                pub = self.outbox.peek()
                if pub is None:
                    if self._stopping.is_set():
                        break
                    self.outbox.ready.clear()
                    await _wait_for(self.outbox.ready, p.poll_s)
                    continue
                await client.publish(pub.topic, pub.payload, qos=pub.qos, retain=pub.retain, timeout=p.mqtt_timeout_s)
                self.outbox.done(pub)
            receiver.cancel()

    async def _report_dropped(self, client: "aiomqtt.Client", *, why: str) -> None:
        state, events = self.outbox.dropped_state, self.outbox.dropped_events
        if not (state or events):
            return
        text = dropped_text(state=state, events=events, why=why)
        LOG.warning(text)
        payload = event_payload(t_s=None, sysid=None, kind="bridge_dropped", text=text,
                                state_dropped=state, events_dropped=events)
        await client.publish(self.topics.events, to_json(payload), qos=1, timeout=self.params.mqtt_timeout_s)
        self.outbox.dropped_state -= state
        self.outbox.dropped_events -= events
        self._dropped_totals = (self._dropped_totals[0] + state, self._dropped_totals[1] + events)
        totals = {"state_dropped_total": self._dropped_totals[0], "events_dropped_total": self._dropped_totals[1],
                  "text": text}
        await client.publish(self.topics.bridge_dropped, to_json(totals), qos=1, retain=True,
                             timeout=self.params.mqtt_timeout_s)

    async def _receive_commands(self, client: "aiomqtt.Client") -> None:
        async for message in client.messages:
            if not message.topic.matches(self.topics.cmd):
                continue
            payload = message.payload
            raw = bytes(payload) if isinstance(payload, (bytes, bytearray)) else str(payload or "").encode()
            if message.retain:
                self._ack(command_id=_id_of(raw), ok=False, result=None,
                          error="a retained command is ignored: publish commands without the retain flag")
                continue
            try:
                self._inbox.put_nowait(raw)
            except asyncio.QueueFull:
                self._ack(command_id=_id_of(raw), ok=False, result=None,
                          error=f"the bridge is busy ({self.params.command_queue_max} commands waiting)")

    async def _presence_work(self, client: "aiomqtt.Client", sysid: int) -> None:
        """A presence session: publish the vessel's status (retained) whenever it changes, and
        notice at once when the broker goes away (so that it is published again after)."""
        async with asyncio.TaskGroup() as tg:
            watcher = tg.create_task(_until_disconnected(client), name=f"mqtt-watch-{sysid}")
            published = None
            while not self._stopping.is_set():
                status = self.statuses.get(sysid, OFFLINE)
                if status != published:
                    await client.publish(self.topics.status(sysid), status, qos=1, retain=True,
                                         timeout=self.params.mqtt_timeout_s)
                    published = status
                await _wait_for(self._stopping, self.params.poll_s)
            watcher.cancel()


async def _until_disconnected(client: "aiomqtt.Client") -> None:
    """Returns never; raises aiomqtt.MqttError when the connection is lost (a client with no
    subscription gets no messages, so this only waits)."""
    async for _ in client.messages:
        pass


def _id_of(raw: bytes) -> Any:
    with contextlib.suppress(ValueError, UnicodeDecodeError):  # not JSON: the ack's id is null
        data = json.loads(raw.decode("utf-8"))
        if isinstance(data, dict):
            return data.get("id")
    return None


async def run_bridge(*, setup: BridgeSetup, params: BridgeParams = BridgeParams(),
                     stop: asyncio.Event) -> None:
    """Open the bridge's MAVLink socket and run it until ``stop`` (for a launcher that runs the
    bridge as a task rather than a subprocess). Raises OSError if the socket cannot be bound."""
    bridge = Bridge(setup=setup, params=params)
    await bridge.open_mavlink()
    await bridge.run(stop=stop)
