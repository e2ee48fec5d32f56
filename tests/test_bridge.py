"""The MQTT bridge (issue 7) against a real mosquitto: stand-in vessels made here with
MavEndpoint (ArduPilot Rover boat heartbeats, GLOBAL_POSITION_INT, STATUSTEXT, COMMAND_ACK)
on the vessel GCS ports of a free port range, the bridge as a real subprocess, and an aiomqtt
client on the shore side. Plus unit tests of the bridge's pure pieces."""

from __future__ import annotations

import asyncio
import json
import math
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.ground.bridge import BridgeParams, bridge_command, parse_mqtt_url
from autopilot.ground.mqtt_sessions import reconnect_delay_s
from autopilot.ground.mqtt_topics import Topics, state_payload, statustext_event
from autopilot.ground.outbox import Outbox, Publication
from autopilot.ground.shore_commands import CommandError, ShoreCommand, command_plan, parse_command
from autopilot.ground.sim_events import JsonlTail, collision_event
from autopilot.formation.slots import formation_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.ground.vessel_telemetry import VesselTelemetry
from autopilot.geo import GeoOrigin
from autopilot.mavlink.link import Address, MavEndpoint
from autopilot.ports import FleetPorts
from autopilot.scenario import load_scenario
from broker import Mosquitto, free_tcp_port, mosquitto_binary

HOLD, FOLLOW, AUTO = 4, 6, 10
ORIGIN = GeoOrigin(lat_deg=30.0, lon_deg=122.0)
FLEET = "bridge-test"
SCENARIO = """\
    name = "bridge-test"

    [world]
    origin = { lat_deg = 30.0, lon_deg = 122.0 }

    [[vessels]]
    sysid = 1
    role = "leader"
    xy_m = [0.0, 0.0]

    [[vessels]]
    sysid = 2
    xy_m = [-200.0, -200.0]

    [[vessels]]
    sysid = 3
    xy_m = [200.0, -200.0]

    [mission]
    waypoints_xy_m = [[5000.0, 5000.0]]
"""
SPEED_MPS = 5.0
COURSE_DEG = 45.0
#: follower 2 sits this far east of its slot; follower 3 sends SLOT_ERR itself
OFF_SLOT_M = 30.0
SLOT_ERR_SENT_M = 12.5


# ------------------------------------------------------------------------------------------------
# Stand-ins and the shore side
# ------------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class StandIn:
    """A vessel as the bridge sees one: Rover boat HEARTBEAT at 1 Hz and GLOBAL_POSITION_INT at
    10 Hz to every ground station heard in the last 5 s (and to ``stream_to``), moving at
    ``SPEED_MPS`` on ``COURSE_DEG`` from ``xy_m``; COMMAND_LONG recorded and answered
    (DO_SET_MODE changes ``custom_mode``), except the first ``ignore_commands`` and the
    commands in ``refuse`` (MAV_RESULT_DENIED)."""

    sysid: int
    port: int
    xy_m: tuple[float, float]
    custom_mode: int
    slot_err_m: float | None = None
    ignore_commands: int = 0
    refuse: frozenset[int] = frozenset()
    stream_to: tuple[Address, ...] = ()
    commands: list[tuple[int, int, tuple[float, ...]]] = field(default_factory=list)
    link: MavEndpoint | None = None
    _gcs: dict[Address, float] = field(default_factory=dict)
    _t0: float = field(default_factory=time.monotonic)

    async def open(self) -> None:
        self.link = await MavEndpoint.open(sysid=self.sysid, local_addr=("127.0.0.1", self.port),
                                           on_message=self._on_message, name=f"standin-{self.sysid}")

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def time_s(self) -> float:
        return time.monotonic() - self._t0

    def xy_at(self, t_s: float) -> tuple[float, float]:
        c = math.radians(COURSE_DEG)
        return (self.xy_m[0] + SPEED_MPS * math.sin(c) * t_s, self.xy_m[1] + SPEED_MPS * math.cos(c) * t_s)

    def _dests(self) -> list[Address]:
        now = time.monotonic()
        return sorted({a for a, t in self._gcs.items() if now - t < 5.0} | set(self.stream_to))

    def send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.link is not None
        self.link.send_to_all(msg, self._dests())

    def _on_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        assert self.link is not None
        if msg.get_type() == "HEARTBEAT":
            self._gcs[addr] = time.monotonic()
        elif msg.get_type() == "COMMAND_LONG" and msg.target_system == self.sysid:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self.commands.append((msg.command, msg.confirmation, params))
            if self.ignore_commands > 0:
                self.ignore_commands -= 1
                return
            result = mavlink.MAV_RESULT_DENIED if msg.command in self.refuse else mavlink.MAV_RESULT_ACCEPTED
            if result == mavlink.MAV_RESULT_ACCEPTED and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(msg.param2)
            self.link.send(mavlink.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)

    def announce(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode(), 0, 0))

    def reached(self, seq: int) -> None:
        self.send(mavlink.MAVLink_mission_item_reached_message(seq))

    async def stream(self) -> None:
        next_heartbeat = 0.0
        while True:
            t = self.time_s()
            if t >= next_heartbeat:
                next_heartbeat = t + 1.0
                self.send(mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                    self.custom_mode, mavlink.MAV_STATE_ACTIVE, 3))
                if self.slot_err_m is not None:
                    self.send(mavlink.MAVLink_named_value_float_message(int(t * 1000), b"SLOT_ERR", self.slot_err_m))
            lat, lon = ORIGIN.to_latlon_deg(*self.xy_at(t))
            c = math.radians(COURSE_DEG)
            self.send(mavlink.MAVLink_global_position_int_message(
                int(t * 1000), int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0,
                int(round(SPEED_MPS * math.cos(c) * 100)), int(round(SPEED_MPS * math.sin(c) * 100)), 0,
                int(COURSE_DEG * 100)))
            await asyncio.sleep(0.1)


@dataclass(frozen=True)
class Received:
    wall_s: float
    topic: str
    payload: bytes
    retain: bool

    def json(self) -> Any:
        return json.loads(self.payload)


class Shore:
    """An aiomqtt client on ``fleetpilot/<fleet>/#`` that keeps every message and reconnects
    (every 0.1 s) while the broker is away."""

    def __init__(self, broker: Mosquitto, *, fleet: str = FLEET) -> None:
        self.broker = broker
        self.topics = Topics(fleet=fleet)
        self.received: list[Received] = []

    async def run(self) -> None:
        import aiomqtt

        while True:
            try:
                async with aiomqtt.Client("127.0.0.1", self.broker.port, timeout=5) as client:
                    await client.subscribe(f"{self.topics.prefix}/#", qos=1)
                    async for m in client.messages:
                        self.received.append(Received(time.monotonic(), str(m.topic), bytes(m.payload), m.retain))
            except aiomqtt.MqttError:
                await asyncio.sleep(0.1)

    async def wait_for(self, what: str, match: Callable[[Received], bool], *, timeout_s: float = 20.0,
                       after_s: float = -math.inf) -> Received:
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    for r in self.received:
                        if r.wall_s >= after_s and match(r):
                            return r
                    await asyncio.sleep(0.05)
        except TimeoutError:
            topics = sorted({r.topic for r in self.received})
            raise AssertionError(f"no {what} within {timeout_s:g} s; topics seen: {topics}") from None

    def of(self, topic: str) -> list[Received]:
        return [r for r in self.received if r.topic == topic]

    async def publish(self, topic: str, payload: bytes | str) -> None:
        import aiomqtt

        async with aiomqtt.Client("127.0.0.1", self.broker.port, timeout=5) as client:
            await client.publish(topic, payload, qos=1)

    async def ack(self, command_id: Any, *, timeout_s: float = 15.0) -> dict[str, Any]:
        r = await self.wait_for(f"ack of {command_id!r}", lambda r: r.topic == self.topics.cmd_ack
                                and r.json()["id"] == command_id, timeout_s=timeout_s)
        return r.json()

    async def retained(self, topics: list[str], *, timeout_s: float = 10.0) -> dict[str, str]:
        """What a new subscriber is given for ``topics``: the retained values, or the first
        value published after it subscribed for a topic that had none yet."""
        import aiomqtt

        values: dict[str, str] = {}
        async with asyncio.timeout(timeout_s):
            async with aiomqtt.Client("127.0.0.1", self.broker.port, timeout=5) as client:
                for t in topics:
                    await client.subscribe(t, qos=1)
                async for m in client.messages:
                    values[str(m.topic)] = bytes(m.payload).decode()
                    if set(values) == set(topics):
                        return values
        raise AssertionError("unreachable")


def _slot_xy(sysid: int, scenario) -> tuple[float, float]:
    slots = formation_slots_fwd_stbd_m(scenario.formation, [f.sysid for f in scenario.followers])
    off = slot_offset_xy_m(slots[sysid], math.radians(COURSE_DEG))
    return (float(off[0]), float(off[1]))


def make_fleet(ports: FleetPorts, scenario, overrides: dict[int, dict[str, Any]]) -> dict[int, StandIn]:
    """The leader in AUTO at (0, 0); follower 2 in FOLLOW OFF_SLOT_M east of its slot; follower
    3 in FOLLOW on its slot, sending SLOT_ERR."""
    x2, y2 = _slot_xy(2, scenario)
    x3, y3 = _slot_xy(3, scenario)
    args = {
        1: dict(xy_m=(0.0, 0.0), custom_mode=AUTO),
        2: dict(xy_m=(x2 + OFF_SLOT_M, y2), custom_mode=FOLLOW),
        3: dict(xy_m=(x3, y3), custom_mode=FOLLOW, slot_err_m=SLOT_ERR_SENT_M),
    }
    return {s: StandIn(sysid=s, port=ports.vessel_gcs(s), **(a | overrides.get(s, {}))) for s, a in args.items()}


@pytest.fixture
def broker(tmp_path: Path):
    binary = mosquitto_binary()
    if binary is None:
        pytest.skip("mosquitto is not installed (/usr/sbin/mosquitto; .ci/run installs Debian's package)")
    b = Mosquitto(binary=binary, work_dir=tmp_path / "broker")
    b.start()
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def start_bridge(tmp_path: Path):
    """Start ``fleetpilot bridge ARGS`` as a subprocess (stderr to bridge-N.log); every one is
    killed at teardown."""
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        log = open(tmp_path / f"bridge-{len(procs)}.log", "wb")
        try:
            proc = subprocess.Popen([sys.executable, "-m", "autopilot", "bridge", *args],
                                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        finally:
            log.close()
        proc.log_path = tmp_path / f"bridge-{len(procs)}.log"  # type: ignore[attr-defined]
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def run_mission(body: Callable[..., Any], *, ports: FleetPorts, broker: Mosquitto, scenario_path: Path,
                overrides: dict[int, dict[str, Any]] | None = None) -> None:
    """Open the stand-ins and the shore client, run ``body(fleet, shore)``, close everything."""
    scenario = load_scenario(scenario_path)

    async def main() -> None:
        fleet = make_fleet(ports, scenario, overrides or {})
        shore = Shore(broker)
        for v in fleet.values():
            await v.open()
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(v.stream()) for v in fleet.values()]
                tasks.append(tg.create_task(shore.run()))
                try:
                    await body(fleet, shore)
                finally:
                    for t in tasks:
                        t.cancel()
        finally:
            for v in fleet.values():
                v.close()

    asyncio.run(main())


def log_of(proc: subprocess.Popen) -> str:
    return proc.log_path.read_text(errors="replace")  # type: ignore[attr-defined]


def states_of(shore: Shore, sysid: int) -> list[dict[str, Any]]:
    return [r.json() for r in shore.of(shore.topics.state(sysid))]


# ------------------------------------------------------------------------------------------------
# End to end: the bridge as a subprocess, a real broker
# ------------------------------------------------------------------------------------------------
@pytest.mark.e2e
def test_state_and_events_arrive_for_every_vessel(broker, start_bridge, fleet_ports, write_scenario, tmp_path):
    scenario_path = write_scenario(SCENARIO)
    sim_events = tmp_path / "sim-events.jsonl"
    bridge = start_bridge("--mqtt", broker.url, str(scenario_path), "--port-base", str(fleet_ports.port_base),
                          "--sim-events", str(sim_events))

    async def body(fleet: dict[int, StandIn], shore: Shore) -> None:
        t = shore.topics
        for sysid in fleet:
            await shore.wait_for(f"state of vessel {sysid}", lambda r, s=sysid: r.topic == t.state(s))
        # the vessels' events, then a collision from the simulator's events file
        fleet[1].announce("Mission accepted: 1 waypoints")
        fleet[1].reached(1)
        fleet[2].announce("AVOID enter t=12.5")
        fleet[2].announce("VOBST x=100.0 y=200.0")
        fleet[2].announce("AVOID leave")
        fleet[3].announce("Failsafe: ground station lost: HOLD", mavlink.MAV_SEVERITY_CRITICAL)
        fleet[3].announce("Armed")
        sim_events.write_text(json.dumps({"kind": "collision", "sysid": 3, "with": "obstacle 1", "t_s": 42.0})
                              + "\n", encoding="utf-8")
        wanted = {("mission_accepted", 1), ("waypoint_reached", 1), ("avoidance_entered", 2),
                  ("virtual_obstacle", 2), ("avoidance_left", 2), ("failsafe", 3), ("statustext", 3),
                  ("collision", 3)}
        await shore.wait_for("every event", lambda r: wanted <= {
            (e["kind"], e["sysid"]) for e in (x.json() for x in shore.of(t.events))})
        events = {(e["kind"], e["sysid"]): e for e in (x.json() for x in shore.of(t.events))}
        assert events[("virtual_obstacle", 2)]["xy_m"] == [100.0, 200.0]
        assert events[("waypoint_reached", 1)]["seq"] == 1
        assert events[("collision", 3)]["t_s"] == 42.0 and events[("collision", 3)]["text"] == "collision with obstacle 1"
        assert events[("failsafe", 3)]["text"] == "Failsafe: ground station lost: HOLD"
        for e in events.values():
            assert set(e) >= {"t_s", "sysid", "kind", "text"}
            if e["kind"] != "collision":
                assert 0.0 <= e["t_s"] < 60.0  # the vessel's time_boot_ms when it spoke

        # >= 1 Hz per vessel (2 Hz nominal; generous on a shared machine)
        window_start = time.monotonic()
        await asyncio.sleep(3.0)
        for sysid in fleet:
            n = sum(1 for r in shore.of(t.state(sysid)) if r.wall_s >= window_start)
            assert n >= 3, f"vessel {sysid}: {n} states in 3 s"

        for sysid, v in fleet.items():
            state = states_of(shore, sysid)[-1]
            assert set(state) == {"t_s", "lat_deg", "lon_deg", "x_m", "y_m", "course_deg", "speed_mps", "mode",
                                  "armed", "slot_error_m"}
            x, y = v.xy_at(state["t_s"])
            assert math.dist((state["x_m"], state["y_m"]), (x, y)) < 1.0
            assert state["lat_deg"] == pytest.approx(ORIGIN.to_latlon_deg(x, y)[0], abs=1e-5)
            assert state["course_deg"] == pytest.approx(COURSE_DEG, abs=0.5)
            assert state["speed_mps"] == pytest.approx(SPEED_MPS, abs=0.05)
            assert state["armed"] is True
            assert state["mode"] == {1: "AUTO", 2: "FOLLOW", 3: "FOLLOW"}[sysid]
        assert states_of(shore, 1)[-1]["slot_error_m"] is None  # the leader has no slot
        assert states_of(shore, 2)[-1]["slot_error_m"] == pytest.approx(OFF_SLOT_M, abs=1.5)  # computed
        assert states_of(shore, 3)[-1]["slot_error_m"] == pytest.approx(SLOT_ERR_SENT_M)  # the vessel's own
        statuses = await shore.retained([t.status(s) for s in fleet] + [t.bridge_status])
        assert set(statuses.values()) == {"online"}, statuses

    run_mission(body, ports=fleet_ports, broker=broker, scenario_path=scenario_path)
    assert bridge.poll() is None, log_of(bridge)


@pytest.mark.e2e
def test_broker_restart_mid_run_messages_resume_and_drops_are_reported(broker, start_bridge, fleet_ports,
                                                                        write_scenario):
    scenario_path = write_scenario(SCENARIO)
    bridge = start_bridge("--mqtt", broker.url, str(scenario_path), "--port-base", str(fleet_ports.port_base),
                          "--state-queue-max", "4", "--reconnect-max-s", "2")

    async def body(fleet: dict[int, StandIn], shore: Shore) -> None:
        t = shore.topics
        for sysid in fleet:
            await shore.wait_for(f"state of vessel {sysid}", lambda r, s=sysid: r.topic == t.state(s))
        broker.stop()
        await asyncio.sleep(1.5)  # 3 vessels x 2 Hz x 1.5 s of states against a queue of 4
        broker.start()
        back_s = time.monotonic()
        for sysid in fleet:
            await shore.wait_for(f"state of vessel {sysid} after the restart",
                                 lambda r, s=sysid: r.topic == t.state(s), after_s=back_s, timeout_s=25.0)
        fleet[2].announce("AVOID enter")
        await shore.wait_for("an event after the restart", lambda r: r.topic == t.events
                             and r.json()["kind"] == "avoidance_entered", after_s=back_s)
        # the broker lost its retained messages (persistence false): the bridge publishes them again
        for topic in [t.status(s) for s in fleet] + [t.bridge_status]:
            await shore.wait_for(f"{topic} online again", lambda r, tp=topic: r.topic == tp
                                 and r.payload == b"online", after_s=back_s, timeout_s=25.0)
        statuses = await shore.retained([t.status(s) for s in fleet] + [t.bridge_status, t.bridge_dropped])
        assert {statuses[t.status(s)] for s in fleet} == {"online"} and statuses[t.bridge_status] == "online"
        dropped = json.loads(statuses[t.bridge_dropped])
        assert dropped["state_dropped_total"] > 0
        assert "state messages while the broker was away" in dropped["text"]

    run_mission(body, ports=fleet_ports, broker=broker, scenario_path=scenario_path)
    assert bridge.poll() is None
    assert "while the broker was away" in log_of(bridge)


@pytest.mark.e2e
def test_retained_status_turns_offline_when_the_bridge_is_killed(broker, start_bridge, fleet_ports,
                                                                 write_scenario):
    scenario_path = write_scenario(SCENARIO)
    bridge = start_bridge("--mqtt", broker.url, str(scenario_path), "--port-base", str(fleet_ports.port_base))

    async def body(fleet: dict[int, StandIn], shore: Shore) -> None:
        t = shore.topics
        every = [t.status(s) for s in fleet] + [t.bridge_status]
        for topic in every:
            await shore.wait_for(f"{topic} online", lambda r, tp=topic: r.topic == tp and r.payload == b"online")
        bridge.send_signal(signal.SIGKILL)
        bridge.wait(timeout=10)
        for topic in every:  # the broker publishes every session's will
            await shore.wait_for(f"{topic} offline", lambda r, tp=topic: r.topic == tp and r.payload == b"offline")
        assert set((await shore.retained(every)).values()) == {"offline"}

    run_mission(body, ports=fleet_ports, broker=broker, scenario_path=scenario_path)


@pytest.mark.e2e
def test_malformed_commands_get_an_error_ack_and_change_nothing(broker, start_bridge, fleet_ports,
                                                               write_scenario):
    scenario_path = write_scenario(SCENARIO)
    bridge = start_bridge("--mqtt", broker.url, str(scenario_path), "--port-base", str(fleet_ports.port_base))
    malformed = [  # (payload, id echoed, words the error must contain)
        (b"hold vessel 2", None, "not JSON"),
        (b"[1, 2]", None, "object"),
        (json.dumps({"id": 1, "cmd": "fly", "sysid": 2}), 1, "unknown cmd 'fly'"),
        (json.dumps({"id": 2, "cmd": "hold"}), 2, "missing \"sysid\""),
        (json.dumps({"id": 3, "cmd": "hold", "sysid": 9}), 3, "sysid 9 is not a vessel"),
        (json.dumps({"id": 4, "cmd": "hold", "sysid": "2"}), 4, "sysid must be an integer"),
        (json.dumps({"id": 5, "cmd": "hold", "sysid": True}), 5, "sysid must be an integer"),
        (json.dumps({"id": 6, "cmd": ["hold"], "sysid": 2}), 6, "unknown cmd"),
        (json.dumps({"id": 7, "sysid": 2}), 7, "missing \"cmd\""),
        (json.dumps({"id": 8, "cmd": "hold", "sysid": 2, "mode": "HOLD"}), 8, "unknown key 'mode'"),
    ]

    async def body(fleet: dict[int, StandIn], shore: Shore) -> None:
        t = shore.topics
        for sysid in fleet:
            await shore.wait_for(f"state of vessel {sysid}", lambda r, s=sysid: r.topic == t.state(s))
        for payload, command_id, words in malformed:
            before = len(shore.of(t.cmd_ack))
            await shore.publish(t.cmd, payload)
            await shore.wait_for(f"the ack of {payload!r}", lambda r: len(shore.of(t.cmd_ack)) > before)
            ack = shore.of(t.cmd_ack)[before].json()
            assert ack["id"] == command_id and ack["ok"] is False and ack["result"] is None, ack
            assert words in ack["error"], ack
        await asyncio.sleep(1.5)  # anything forwarded would have reached the stand-ins by now
        assert all(v.commands == [] for v in fleet.values()), {s: v.commands for s, v in fleet.items()}
        assert {s: states_of(shore, s)[-1]["mode"] for s in fleet} == {1: "AUTO", 2: "FOLLOW", 3: "FOLLOW"}

    run_mission(body, ports=fleet_ports, broker=broker, scenario_path=scenario_path)
    assert bridge.poll() is None


@pytest.mark.e2e
def test_hold_and_start_are_forwarded_with_retries_and_acked_then_sigterm_reads_offline(
        broker, start_bridge, fleet_ports, write_scenario):
    scenario_path = write_scenario(SCENARIO)
    bridge = start_bridge("--mqtt", broker.url, str(scenario_path), "--port-base", str(fleet_ports.port_base))
    overrides = {2: dict(ignore_commands=1), 3: dict(refuse=frozenset({mavlink.MAV_CMD_DO_SET_MODE}))}

    async def body(fleet: dict[int, StandIn], shore: Shore) -> None:
        t = shore.topics
        for sysid in fleet:
            await shore.wait_for(f"state of vessel {sysid}", lambda r, s=sysid: r.topic == t.state(s))
        await shore.publish(t.cmd, json.dumps({"id": "h-1", "cmd": "hold", "sysid": 2}))
        assert await shore.ack("h-1") == {"id": "h-1", "ok": True, "result": "MAV_RESULT_ACCEPTED", "error": None}
        # the first attempt went unanswered: sent again with confirmation 1 (MAVLink's command protocol)
        assert [(c, conf, p[:2]) for c, conf, p in fleet[2].commands] == [
            (mavlink.MAV_CMD_DO_SET_MODE, 0, (1.0, 4.0)), (mavlink.MAV_CMD_DO_SET_MODE, 1, (1.0, 4.0))]
        await shore.wait_for("vessel 2 in HOLD", lambda r: r.topic == t.state(2) and r.json()["mode"] == "HOLD")

        await shore.publish(t.cmd, json.dumps({"id": {"n": 2}, "cmd": "start", "sysid": 1}))
        assert (await shore.ack({"n": 2}))["ok"] is True
        assert [(c, p[:2]) for c, _, p in fleet[1].commands] == [
            (mavlink.MAV_CMD_DO_SET_MODE, (1.0, 10.0)), (mavlink.MAV_CMD_MISSION_START, (0.0, 0.0))]

        await shore.publish(t.cmd, json.dumps({"id": 3, "cmd": "start", "sysid": 3}))
        ack = await shore.ack(3)
        assert ack["ok"] is False and ack["result"] == "MAV_RESULT_DENIED" and "refused" in ack["error"], ack
        assert [(c, p[:2]) for c, _, p in fleet[3].commands] == [(mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0))]

        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(timeout=15) == 0, log_of(bridge)
        every = [t.status(s) for s in fleet] + [t.bridge_status]
        assert set((await shore.retained(every)).values()) == {"offline"}

    run_mission(body, ports=fleet_ports, broker=broker, scenario_path=scenario_path, overrides=overrides)


@pytest.mark.e2e
def test_without_a_scenario_it_listens_like_a_ground_station(broker, start_bridge, fleet_ports):
    """No scenario: the bridge listens on 14550 + port base, where every vessel streams; the
    fleet is "fleet", local x/y and slot error are null, and "start" is AUTO + MISSION_START."""
    bridge = start_bridge("--mqtt", broker.url, "--port-base", str(fleet_ports.port_base))

    async def main() -> None:
        vessel = StandIn(sysid=7, port=fleet_ports.vessel_gcs(7), xy_m=(0.0, 0.0), custom_mode=HOLD,
                         stream_to=(("127.0.0.1", fleet_ports.gcs_output),))
        shore = Shore(broker, fleet="fleet")
        t = shore.topics
        await vessel.open()
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(vessel.stream()), tg.create_task(shore.run())]
                r = await shore.wait_for("state of vessel 7", lambda r: r.topic == t.state(7))
                state = r.json()
                assert state["x_m"] is None and state["y_m"] is None and state["slot_error_m"] is None
                assert state["mode"] == "HOLD" and state["lat_deg"] == pytest.approx(30.0, abs=0.01)
                await shore.publish(t.cmd, json.dumps({"id": "s", "cmd": "start", "sysid": 7}))
                assert (await shore.ack("s"))["ok"] is True
                assert [c for c, _, _ in vessel.commands] == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START]
                await shore.publish(t.cmd, json.dumps({"id": "x", "cmd": "hold", "sysid": 8}))
                assert "sysid 8 is not a vessel of this fleet (known: 7)" in (await shore.ack("x"))["error"]
                for task in tasks:
                    task.cancel()
        finally:
            vessel.close()

    asyncio.run(main())
    assert bridge.poll() is None


@pytest.mark.e2e
def test_without_a_broker_the_bridge_still_heartbeats_the_vessels_and_stops_cleanly(start_bridge, fleet_ports,
                                                                                  write_scenario):
    """Never in the way: with no broker at all the MAVLink side runs (the vessels hear the bridge
    and stream to it) while the MQTT side retries; SIGTERM stops it at once with status 0."""
    scenario_path = write_scenario(SCENARIO)
    bridge = start_bridge("--mqtt", f"mqtt://127.0.0.1:{free_tcp_port()}", str(scenario_path),
                          "--port-base", str(fleet_ports.port_base))

    async def main() -> None:
        vessel = StandIn(sysid=1, port=fleet_ports.vessel_gcs(1), xy_m=(0.0, 0.0), custom_mode=HOLD)
        await vessel.open()
        try:
            async with asyncio.timeout(20.0):
                while not vessel._dests():  # the bridge's HEARTBEAT (MAV_TYPE_GCS) reached the vessel
                    await asyncio.sleep(0.1)
        finally:
            vessel.close()

    asyncio.run(main())
    time.sleep(1.0)
    assert bridge.poll() is None
    bridge.send_signal(signal.SIGTERM)
    assert bridge.wait(timeout=15) == 0, log_of(bridge)
    assert "unavailable" in log_of(bridge) and "Traceback" not in log_of(bridge)


@pytest.mark.e2e
def test_with_real_vessels_of_fleetpilot_up(broker, fleet_ports, write_scenario, tmp_path):
    """The mission with the real processes: ``fleetpilot up``, the bridge on the scenario, a
    mission uploaded and the fleet armed by ``fleetpilot gcs``, then started from shore over
    MQTT; state, status and events (mission accepted, waypoint reached) come back."""
    from test_fleet import LEADER_AND_FOLLOWER, fleetpilot, kill_leftovers, stop, wait_for_line

    from autopilot.ground.missionfile import scenario_mission, write_mission_file

    path = write_scenario(LEADER_AND_FOLLOWER)  # "pair": a leader and a follower, 700 m east
    mission = tmp_path / "pair.waypoints"
    write_mission_file(mission, scenario_mission(load_scenario(path)))
    connect = ["--connect", f"udpin:127.0.0.1:{fleet_ports.gcs_output}", "--wait-s", "20"]
    # the launcher starts the bridge itself (``fleetpilot up --mqtt URL``)
    up = subprocess.Popen(fleetpilot("up", path, "--speedup", "20", "--port-base", fleet_ports.port_base,
                                     "--mqtt", broker.url),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    seen: list[str] = []
    try:
        wait_for_line(up, "Ctrl-C stops the fleet", timeout_s=120, seen=seen)
        assert any(f"MQTT: the bridge publishes fleetpilot/pair/... to {broker.url}" in line for line in seen)

        async def main() -> None:
            shore = Shore(broker, fleet="pair")
            t = shore.topics

            async def gcs(*action: str) -> None:
                step = await asyncio.to_thread(subprocess.run, fleetpilot("gcs", *action, *connect),
                                               capture_output=True, text=True, timeout=90)
                assert step.returncode == 0, (action, step.stdout, step.stderr)

            async with asyncio.TaskGroup() as tg:
                listener = tg.create_task(shore.run())
                for sysid in (1, 2):
                    await shore.wait_for(f"{t.status(sysid)} online", lambda r, s=sysid: r.topic == t.status(s)
                                         and r.payload == b"online", timeout_s=30.0)
                    await shore.wait_for(f"state of vessel {sysid}", lambda r, s=sysid: r.topic == t.state(s))
                await gcs("upload", str(mission))
                await shore.wait_for("mission accepted", lambda r: r.topic == t.events
                                     and r.json()["kind"] == "mission_accepted" and r.json()["sysid"] == 1)
                await gcs("arm")
                await shore.publish(t.cmd, json.dumps({"id": "f", "cmd": "start", "sysid": 2}))
                assert (await shore.ack("f"))["ok"] is True
                await shore.publish(t.cmd, json.dumps({"id": "l", "cmd": "start", "sysid": 1}))
                assert (await shore.ack("l"))["ok"] is True
                await shore.wait_for("waypoint reached", lambda r: r.topic == t.events
                                     and r.json()["kind"] == "waypoint_reached" and r.json()["sysid"] == 1,
                                     timeout_s=90.0)
                leader = [s for s in states_of(shore, 1) if s["mode"] == "AUTO"]
                assert leader and all(s["armed"] for s in leader) and leader[-1]["speed_mps"] > 1.0
                assert -50.0 < leader[-1]["x_m"] < 800.0 and abs(leader[-1]["y_m"]) < 100.0
                follower = [s for s in states_of(shore, 2) if s["mode"] == "FOLLOW"]
                assert follower and all(isinstance(s["slot_error_m"], float) for s in follower[-3:])
                listener.cancel()

        asyncio.run(main())
        up.send_signal(signal.SIGINT)
        up.communicate(timeout=60)
        assert up.returncode == 0
    finally:
        stop(up)
        kill_leftovers(str(path))


def test_nothing_imports_aiomqtt_without_the_bridge_running():
    code = ("import sys, autopilot.cli, autopilot.ground.bridge, autopilot.cli.bridge; autopilot.cli.build_parser(); "
            "sys.exit('aiomqtt' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


@pytest.mark.parametrize("argv, words", [
    (["--mqtt", "http://127.0.0.1:1883"], "not an MQTT URL"),
    (["--mqtt", "mqtt://127.0.0.1:99999"], "port"),
    (["--mqtt", "mqtt://127.0.0.1:1883", "--connect", "tcp:1:2"], "--connect"),
    (["--mqtt", "mqtt://127.0.0.1:1883", "--fleet", "a/b"], "fleet name"),
    (["--mqtt", "mqtt://127.0.0.1:1883", "--state-queue-max", "0"], "state_queue_max"),
    (["--mqtt", "mqtt://127.0.0.1:1883", "--reconnect-max-s", "0.1"], "reconnect_max_s"),
    (["--mqtt", "mqtt://127.0.0.1:1883", "missing.toml"], "file not found"),
])
def test_bad_input_is_one_line_and_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    from autopilot.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["bridge", *argv]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1, err


# ------------------------------------------------------------------------------------------------
# The pure pieces
# ------------------------------------------------------------------------------------------------
SYSIDS = (1, 2, 3)


def test_a_good_command_is_read():
    assert parse_command(b'{"id": "a", "cmd": "hold", "sysid": 2}', sysids=SYSIDS) == ShoreCommand(
        id="a", cmd="hold", sysid=2)
    assert parse_command(b'{"cmd": "start", "sysid": 1}', sysids=SYSIDS).id is None


@pytest.mark.parametrize("payload, words, command_id", [
    (b"\xff\xfe", "not JSON", None),
    (b"{", "not JSON", None),
    (b'"hold"', "JSON object", None),
    (b'{"id": 1, "cmd": "HOLD", "sysid": 2}', "unknown cmd 'HOLD'", 1),
    (b'{"id": 1, "cmd": null, "sysid": 2}', 'missing "cmd"', 1),
    (b'{"id": 1, "cmd": "hold", "sysid": 2.0}', "sysid must be an integer, got 2.0", 1),
    (b'{"id": 1, "cmd": "hold", "sysid": 4}', "sysid 4 is not a vessel of this fleet (known: 1, 2, 3)", 1),
    (b'{"id": 1, "cmd": "hold", "target": 4}', "unknown key 'target'", 1),
])
def test_a_malformed_command_names_its_problem(payload, words, command_id):
    with pytest.raises(CommandError) as info:
        parse_command(payload, sysids=SYSIDS)
    assert words in str(info.value)
    assert info.value.command_id == command_id


def test_command_plans_follow_the_roles():
    set_mode, start = mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START

    def plan(cmd: str, sysid: int, leader: int | None) -> tuple:
        return command_plan(ShoreCommand(id=None, cmd=cmd, sysid=sysid), leader_sysid=leader)

    assert plan("hold", 1, 1) == ((set_mode, (1.0, 4.0)),)
    assert plan("start", 1, 1) == ((set_mode, (1.0, 10.0)), (start, ()))
    assert plan("start", 2, 1) == ((set_mode, (1.0, 6.0)),)
    assert plan("start", 2, None) == ((set_mode, (1.0, 10.0)), (start, ()))


@given(attempt=st.integers(min_value=0, max_value=10_000), seed=st.integers(min_value=0, max_value=2**32))
def test_reconnect_delay_is_full_jitter_below_a_capped_exponential(attempt, seed):
    delay = reconnect_delay_s(attempt, min_s=0.5, max_s=10.0, rng=random.Random(seed))
    assert 0.0 <= delay <= min(10.0, 0.5 * 2 ** min(attempt, 60))


def test_reconnect_delay_grows_on_average_then_is_capped():
    rng = random.Random(1)
    means = [sum(reconnect_delay_s(a, min_s=0.5, max_s=10.0, rng=rng) for _ in range(2000)) / 2000 for a in range(8)]
    assert means[0] == pytest.approx(0.25, rel=0.1) and means[3] == pytest.approx(2.0, rel=0.1)
    assert means[6] == pytest.approx(5.0, rel=0.1) and means[7] == pytest.approx(5.0, rel=0.1)


def test_outbox_drops_the_oldest_state_counts_it_and_sends_events_first():
    box = Outbox(state_max=2, event_max=3)
    states = [Publication(topic="s", payload=bytes([i])) for i in range(5)]
    for s in states:
        box.put_state(s)
    assert box.dropped_state == 3 and len(box) == 2
    event = Publication(topic="e", payload=b"x", qos=1)
    box.put_event(event)
    assert box.peek() is event
    box.done(event)
    assert box.peek() is states[3]
    box.done(states[3])
    assert box.peek() is states[4]
    for i in range(5):
        box.put_event(Publication(topic="e", payload=bytes([i])))
    assert box.dropped_events == 2 and box.peek().payload == bytes([2])


@pytest.mark.parametrize("text, kind", [
    ("Mission accepted: 3 waypoints", "mission_accepted"),
    ("AVOID enter t=3.0", "avoidance_entered"),
    ("avoidance entered: obstacle 150 m", "avoidance_entered"),
    ("AVOID leave", "avoidance_left"),
    ("avoidance left after 40 s", "avoidance_left"),
    ("VOBST x=1 y=2", "virtual_obstacle"),
    ("virtual obstacle port (10,20)", "virtual_obstacle"),
    ("FORM scale=0.60 t=12.0", "formation_shape"),
    ("FORM column t=13.0", "formation_shape"),
    ("Failsafe: no simulator state for 2 s: neutral controls", "failsafe"),
    ("GCS FAILSAFE", "failsafe"),
    ("Armed", "statustext"),
])
def test_statustext_kinds(text, kind):
    assert statustext_event(text)[0] == kind


def test_a_form_event_carries_the_shape_and_its_scale():
    assert statustext_event("FORM scale=0.60 t=12.0")[1] == {"shape": "scaled", "scale": 0.6}
    assert statustext_event("FORM V t=14.0")[1] == {"shape": "V", "scale": 1.0}


def test_collision_lines_of_the_simulator_become_events():
    event = collision_event({"kind": "collision", "sysid": 2, "with": "vessel 3", "t_s": 7.5})
    assert event == {"t_s": 7.5, "sysid": 2, "kind": "collision", "text": "collision with vessel 3",
                     "with": "vessel 3"}
    assert collision_event({"kind": "end", "t_s": 1.0}) is None
    with pytest.raises(ValueError):
        collision_event({"kind": "collision", "sysid": "2", "with": "land", "t_s": 1.0})


def test_jsonl_tail_reads_complete_lines_only_and_survives_a_missing_or_new_file(tmp_path, caplog):
    path = tmp_path / "sim-events.jsonl"
    tail = JsonlTail(path)
    assert tail.read_new() == []
    path.write_text('{"a": 1}\n{"b"', encoding="utf-8")
    assert tail.read_new() == [{"a": 1}]
    with open(path, "a", encoding="utf-8") as f:
        f.write(': 2}\nnot json\n[1]\n')
    assert tail.read_new() == [{"b": 2}]
    assert tail.bad_lines == 2
    path.write_text('{"c": 3}\n', encoding="utf-8")  # a new, shorter file
    assert tail.read_new() == [{"c": 3}]


def test_state_payload_units_and_frames():
    x_m, y_m = 300.0, -400.0
    lat, lon = ORIGIN.to_latlon_deg(x_m, y_m)
    v = VesselTelemetry(sysid=2, custom_mode=6, armed=False, time_s=12.3456, lat_deg=lat, lon_deg=lon,
                        speed_mps=2.0, course_rad=-0.75 * math.pi)
    state = state_payload(telemetry=v, origin=ORIGIN, slot_error_m=3.21)
    assert state["x_m"] == pytest.approx(x_m, abs=0.02) and state["y_m"] == pytest.approx(y_m, abs=0.02)
    assert state["course_deg"] == pytest.approx(225.0) and state["mode"] == "FOLLOW" and state["t_s"] == 12.346
    assert state["slot_error_m"] == 3.21 and state["armed"] is False
    bare = state_payload(telemetry=VesselTelemetry(sysid=2), origin=None, slot_error_m=math.nan)
    assert bare["x_m"] is None and bare["slot_error_m"] is None and bare["course_deg"] is None and bare["mode"] == "-"


def test_bridge_command_is_the_argv_a_launcher_runs():
    argv = bridge_command(mqtt_url="mqtt://127.0.0.1:1883", scenario_path=Path("m.toml"), port_base=100,
                          sim_events_path=Path("out/sim-events.jsonl"))
    assert argv == [sys.executable, "-m", "autopilot", "bridge", "--mqtt", "mqtt://127.0.0.1:1883",
                    "--port-base", "100", "--sim-events", "out/sim-events.jsonl", "m.toml"]
    with pytest.raises(ValueError, match="not an MQTT URL"):
        bridge_command(mqtt_url="127.0.0.1:1883")


def test_mqtt_urls():
    assert parse_mqtt_url("mqtt://broker.local") == ("broker.local", 1883)
    assert parse_mqtt_url("mqtt://127.0.0.1:18830/") == ("127.0.0.1", 18830)
    for bad in ("mqtts://h:1", "mqtt://", "mqtt://u:p@h:1", "mqtt://h:1/topic", "mqtt://h:x"):
        with pytest.raises(ValueError):
            parse_mqtt_url(bad)


def test_params_are_validated():
    with pytest.raises(ValueError, match="state_queue_max"):
        BridgeParams(state_queue_max=0)
    with pytest.raises(ValueError, match="reconnect_max_s"):
        BridgeParams(reconnect_min_s=2.0, reconnect_max_s=1.0)
    with pytest.raises(ValueError, match="state_period_s"):
        BridgeParams(state_period_s=math.inf)
