"""MAVLink 2 signing: the key as MAVProxy makes it, the passphrase's sources, the accept policy
on a real endpoint (signed in, unsigned and wrongly signed out, RADIO_STATUS let through,
replays refused, a forged far-future stamp that cannot lock a stream out), the vessel core's
SETUP_SIGNING and its persisted timestamp on a fake clock (ArduPilot's rule: saved every 30 s,
restored +60 s), and a signed vessel process that refuses a forged HIL state and an unsigned
DISARM."""

from __future__ import annotations

import asyncio
import hashlib
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import MavEndpoint
from autopilot.mavlink.signing import (PASSPHRASE_ENV, RESTORE_MARGIN_S, SAVE_PERIOD_S, TIMESTAMP_UNITS_PER_S,
                                       PassphraseError, SigningSetup, SigningState, key_of_passphrase,
                                       passphrase_from, signing_timestamp)
from autopilot.scenario import load_scenario
from autopilot.vessel.core import Link, VesselCore
from autopilot.vessel.link_signing import VesselSigning
from autopilot.vessel.persist import MemoryStore
from autopilot.vessel.signing_store import MemorySigningStore, SigningStore
from vessel_harness import GCS_COMPID, GCS_SYSID, write_chart_scenario

KEY = key_of_passphrase("sesame")
OTHER_KEY = key_of_passphrase("not sesame")
GCS_ADDR = ("127.0.0.1", 14550)
T0 = signing_timestamp(1.8e9)  # a wall clock in 2027


# ------------------------------------------------------------------------------------------------
# the key and the passphrase
# ------------------------------------------------------------------------------------------------
def test_the_key_is_mavproxys():
    from MAVProxy.modules.mavproxy_signing import SigningModule

    for passphrase in ("sesame", "a longer pass phrase 123", "x"):
        assert key_of_passphrase(passphrase) == SigningModule.passphrase_to_key(None, passphrase)
        assert key_of_passphrase(passphrase) == hashlib.sha256(passphrase.encode("ascii")).digest()


def test_the_passphrase_comes_from_the_file_else_the_environment(tmp_path):
    f = tmp_path / "pass"
    f.write_text("from-file\nignored\n", encoding="utf-8")
    assert passphrase_from(f, {PASSPHRASE_ENV: "from-env"}) == "from-file"
    assert passphrase_from(None, {PASSPHRASE_ENV: "from-env"}) == "from-env"
    assert passphrase_from(None, {PASSPHRASE_ENV: ""}) is None
    assert passphrase_from(None, {}) is None
    for bad, why in ((tmp_path / "missing", "no such file"), (tmp_path, "cannot be read")):
        with pytest.raises(PassphraseError, match=why):
            passphrase_from(bad, {})
    (tmp_path / "empty").write_text("\n", encoding="utf-8")
    with pytest.raises(PassphraseError, match="empty"):
        passphrase_from(tmp_path / "empty", {})


@pytest.mark.parametrize("command", ["vessel", "run", "up", "sim", "bridge", "gcs"])
def test_a_bad_passphrase_file_is_one_line_and_exit_2(tmp_path, command):
    scenario = write_chart_scenario(tmp_path)
    argv = {"vessel": ["vessel", scenario, "--sysid", "1"], "run": ["run", scenario], "up": ["up", scenario],
            "sim": ["sim", scenario], "bridge": ["bridge", scenario, "--mqtt", "mqtt://127.0.0.1:1"],
            "gcs": ["gcs", "status"]}[command]
    proc = subprocess.run([sys.executable, "-m", "autopilot", *map(str, argv), "--signing-passphrase-file",
                           str(tmp_path / "nope")], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "no such file" in proc.stderr


# ------------------------------------------------------------------------------------------------
# the accept policy on a real endpoint
# ------------------------------------------------------------------------------------------------
def _hb(mav: mavlink.MAVLink) -> mavlink.MAVLink_message:
    return mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _signed_frame(msg: mavlink.MAVLink_message, *, key: bytes, timestamp: int, src: int = 255,
                  link_id: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp, mav.signing.link_id = timestamp, link_id
    return msg.pack(mav)


async def _policy() -> tuple[list, dict]:
    got: list[tuple[str, bool]] = []
    rx = await MavEndpoint.open(sysid=1, on_message=lambda m, a: got.append((m.get_type(), m.get_signed())),
                                signing=SigningSetup(key=KEY, link_id=0, initial_timestamp=T0))
    loop = asyncio.get_running_loop()
    raw, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=rx.local_addr)
    plain = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    radio = mavlink.MAVLink_radio_status_message(200, 190, 100, 10, 20, 0, 0)
    good = _signed_frame(_hb(plain), key=KEY, timestamp=T0 + 10)
    steps = [
        ("signed", good),
        ("replayed", good),                                                    # the same frame again
        ("older", _signed_frame(_hb(plain), key=KEY, timestamp=T0 + 5)),
        ("unsigned", _hb(plain).pack(plain)),
        ("wrong key", _signed_frame(_hb(plain), key=OTHER_KEY, timestamp=T0 + 20)),
        # forged: a far-future stamp with a bad signature must not lock the stream out
        ("forged future", _signed_frame(_hb(plain), key=OTHER_KEY, timestamp=T0 + 10**12)),
        ("signed again", _signed_frame(_hb(plain), key=KEY, timestamp=T0 + 30)),
        ("radio", radio.pack(plain)),
        ("stale new stream", _signed_frame(_hb(plain), key=KEY, src=77,
                                           timestamp=T0 - int(61 * TIMESTAMP_UNITS_PER_S))),
    ]
    seen: dict[str, tuple] = {}
    for name, frame in steps:
        before = len(got)
        refused_before = rx.stats.signing_refused
        raw.sendto(frame)
        for _ in range(50):
            await asyncio.sleep(0.005)
            if len(got) > before or rx.stats.signing_refused > refused_before:
                break
        seen[name] = (got[before:], rx.stats.signing_refused - refused_before)
    stats = rx.stats
    raw.close()
    rx.close()
    await rx.wait_closed()
    return seen, stats.as_dict()


def test_signed_accepted_unsigned_wrong_and_replayed_refused_radio_status_let_through():
    seen, stats = asyncio.run(_policy())
    assert seen["signed"] == ([("HEARTBEAT", True)], 0)
    for refused in ("replayed", "older", "unsigned", "wrong key", "forged future", "stale new stream"):
        assert seen[refused] == ([], 1), refused
    assert seen["signed again"] == ([("HEARTBEAT", True)], 0)
    assert seen["radio"] == ([("RADIO_STATUS", False)], 0)
    assert stats["signing_refused"] == 6 and stats["invalid_datagrams"] == 0


async def _round_trip(setup_a, setup_b):
    got = []
    a = await MavEndpoint.open(sysid=1, signing=setup_a)
    b = await MavEndpoint.open(sysid=2, on_message=lambda m, addr: got.append(m), signing=setup_b)
    a.send_together([_hb(a.mav), _hb(a.mav)], b.local_addr)
    a.send_args_together([(mavlink.MAVLink_heartbeat_message, (6, 8, 0, 0, 0, 3))], b.local_addr)
    for _ in range(100):
        if len(got) == 3:
            break
        await asyncio.sleep(0.01)
    frames = [bytes(m.get_msgbuf()) for m in got]
    a.close(); b.close()
    await a.wait_closed(); await b.wait_closed()
    return got, frames


def test_signed_endpoints_sign_every_frame_with_their_link_id():
    t = signing_timestamp(1.8e9)
    got, frames = asyncio.run(_round_trip(SigningSetup(key=KEY, link_id=7, initial_timestamp=t),
                                          SigningSetup(key=KEY, link_id=1, initial_timestamp=t)))
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3
    assert all(m.get_signed() and m.get_link_id() == 7 for m in got)
    assert all(f[2] & mavlink.MAVLINK_IFLAG_SIGNED for f in frames)


# ------------------------------------------------------------------------------------------------
# the vessel core: SETUP_SIGNING, the persisted timestamp (a fake clock)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("signing")))


def _core(scenario, store, *, start_key=None, wall=T0, now=0.0):
    core = VesselCore(scenario=scenario, sysid=1, store=MemoryStore(), ground_stations=(GCS_ADDR,),
                      signing=VesselSigning(store=store, start_key=start_key, wall_timestamp=wall))
    return core, core.start(now)


def _setup_signing(key: bytes, timestamp: int, target: int = 1) -> mavlink.MAVLink_message:
    msg = mavlink.MAVLink_setup_signing_message(target, 1, list(key), timestamp)
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, GCS_SYSID, GCS_COMPID)))
    return decoded


def _texts(out) -> list[str]:
    return [t.message.text for t in out.transmits if t.message.get_type() == "STATUSTEXT"]


def test_setup_signing_sets_persists_and_clears_the_key(scenario):
    store = MemorySigningStore()
    core, out = _core(scenario, store)
    assert out.signing is None and core.next_timer() is not None
    out = core.receive(Link.GCS, _setup_signing(KEY, T0 + 500), GCS_ADDR, 1.0)
    assert out.signing is not None and out.signing.key == KEY and out.signing.timestamp >= T0 + 500
    assert "Signing key set" in _texts(out)
    assert store.state.key == KEY
    ignored = core.receive(Link.GCS, _setup_signing(OTHER_KEY, T0, target=2), GCS_ADDR, 2.0)
    assert ignored.signing is None and core.signing.key == KEY
    out = core.receive(Link.GCS, _setup_signing(bytes(32), 0), GCS_ADDR, 3.0)
    assert out.signing is not None and out.signing.key is None and "Signing disabled" in _texts(out)
    assert store.state.key is None


def test_the_timestamp_is_saved_every_30_s_and_restored_plus_60_s(scenario, tmp_path):
    store = SigningStore(path=tmp_path)
    core, out = _core(scenario, store, start_key=KEY, wall=T0, now=100.0)
    assert out.signing.key == KEY and out.signing.timestamp == T0
    assert store.load() == SigningState(key=KEY, timestamp=T0)  # saved at start
    saved = [store.load().timestamp]
    now = 100.0
    while now < 100.0 + 95.0:
        now = core.next_timer()
        core.handle_timer(now)
        if store.load().timestamp != saved[-1]:
            saved.append(store.load().timestamp)
    per_period = int(SAVE_PERIOD_S * TIMESTAMP_UNITS_PER_S)
    assert saved[:4] == [T0, T0 + per_period, T0 + 2 * per_period, T0 + 3 * per_period]
    # a link that signed or accepted beyond the clock moves it on
    core.signing.observe_timestamp(saved[-1] + 12_345_678, now)
    core.handle_timer(now + SAVE_PERIOD_S)
    last = store.load().timestamp
    assert last == saved[-1] + 12_345_678 + per_period
    # restart: the stored key, the stored timestamp + 60 s, even with a wall clock behind it
    again, out = _core(scenario, store, start_key=None, wall=0, now=5.0)
    assert out.signing.key == KEY
    assert out.signing.timestamp == last + int(RESTORE_MARGIN_S * TIMESTAMP_UNITS_PER_S)
    # and a wall clock ahead of it wins
    ahead, out = _core(scenario, store, start_key=None, wall=last + 10**9, now=5.0)
    assert out.signing.timestamp == last + 10**9


def test_a_damaged_signing_file_is_a_warning_not_a_crash(scenario, tmp_path):
    (tmp_path / "signing.json").write_text('{"version": 1, "key_hex": "zz", "timestamp": 3}', encoding="utf-8")
    core, out = _core(scenario, SigningStore(path=tmp_path))
    assert core.signing.key is None
    assert any("Stored signing state ignored" in t for t in _texts(out))


# ------------------------------------------------------------------------------------------------
# a signed vessel process: forged HIL state and unsigned DISARM refused
# ------------------------------------------------------------------------------------------------
async def _signed_vessel(scenario_path, state_dir):
    from autopilot.mavlink.hil import encode_hil_state
    from autopilot.ports import free_fleet_ports
    from autopilot.vessel.process import VesselOptions, VesselProcess
    from vessel_harness import ORIGIN

    ports = free_fleet_ports(sysids=range(1, 3))
    scenario = load_scenario(scenario_path)
    vessel = VesselProcess(VesselOptions(scenario=scenario, sysid=1, ports=ports, state_dir=state_dir,
                                         signing_key=KEY))
    task = asyncio.ensure_future(vessel.run())
    answers: list = []
    acks: list = []
    sim = await MavEndpoint.open(sysid=250, local_addr=(ports.host, ports.sim_hil), signing=SigningSetup(
        key=KEY, initial_timestamp=signing_timestamp(time.time())),
        on_message=lambda m, a: answers.append(m) if m.get_type() == "HIL_ACTUATOR_CONTROLS" else None)
    gcs = await MavEndpoint.open(sysid=GCS_SYSID, compid=GCS_COMPID, signing=SigningSetup(
        key=KEY, initial_timestamp=signing_timestamp(time.time())),
        on_message=lambda m, a: acks.append(m) if m.get_type() == "COMMAND_ACK" else None)
    forger = await MavEndpoint.open(sysid=250, on_message=None)
    unsigned_gcs = await MavEndpoint.open(sysid=GCS_SYSID, compid=GCS_COMPID,
                                          on_message=lambda m, a: acks.append(m) if m.get_type() == "COMMAND_ACK"
                                          else None)
    vessel_gcs = (ports.host, ports.vessel_gcs(1))

    def state(time_s: float, xy_m):
        return encode_hil_state(sim.mav, time_s=time_s, xy_m=xy_m, heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                                yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN)

    async def until(cond, timeout_s=5.0):
        async with asyncio.timeout(timeout_s):
            while not cond():
                await asyncio.sleep(0.01)

    result = {}
    try:
        await until(lambda: sim.last_remote is not None)  # the vessel's signed heartbeat
        vessel_sim = sim.last_remote
        sim.send(state(1.0, (-500.0, -500.0)), vessel_sim)
        await until(lambda: len(answers) == 1)
        forger.send(state(2.0, (400.0, 400.0)), vessel_sim)  # unsigned: on land, "mission complete"...
        await asyncio.sleep(0.3)
        result["forged_answered"] = len(answers) > 1
        result["nav_xy_m"] = vessel.core.nav.xy_m
        result["sim_refused"] = vessel._sim.stats.signing_refused
        gcs.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0), vessel_gcs)
        await until(lambda: len(acks) == 1)
        result["arm"] = acks[0].result
        unsigned_gcs.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
                          vessel_gcs)
        await asyncio.sleep(0.5)
        result["unsigned_disarm_acked"] = len(acks) > 1
        result["armed"] = vessel.core.helm.armed
        result["gcs_refused"] = vessel._gcs.stats.signing_refused
    finally:
        for ep in (sim, gcs, forger, unsigned_gcs):
            ep.close()
        vessel._stop.set()
        status = await task
    result["status"] = status
    return result


def test_a_signed_vessel_refuses_a_forged_hil_state_and_an_unsigned_disarm(tmp_path):
    result = asyncio.run(_signed_vessel(write_chart_scenario(tmp_path), tmp_path / "state"))
    assert result["forged_answered"] is False and result["sim_refused"] >= 1
    assert result["nav_xy_m"] == pytest.approx((-500.0, -500.0), abs=1.0)
    assert result["arm"] == mavlink.MAV_RESULT_ACCEPTED
    assert result["unsigned_disarm_acked"] is False and result["armed"] is True and result["gcs_refused"] >= 1
    assert result["status"] == 0
    assert SigningStore(path=tmp_path / "state").load().key == KEY


# ------------------------------------------------------------------------------------------------
# the launcher: the passphrase reaches the children in the environment, never on a command line
# ------------------------------------------------------------------------------------------------
def test_the_launcher_hands_the_passphrase_in_the_environment_only(tmp_path):
    from autopilot.ground.launcher import FleetProcesses, signing_environment
    from autopilot.ports import FleetPorts

    path = write_chart_scenario(tmp_path)
    processes = FleetProcesses(scenario_path=path, scenario=load_scenario(path), ports=FleetPorts(port_base=0),
                               out_dir=tmp_path, signing_passphrase="sesame", mqtt_url="mqtt://127.0.0.1:1")
    assert all("sesame" not in " ".join(argv) for _, argv in processes.commands())
    assert "sesame" not in repr(processes)
    assert signing_environment("sesame")[PASSPHRASE_ENV] == "sesame"
    assert PASSPHRASE_ENV not in signing_environment(None)


@pytest.mark.e2e
def test_a_signed_fleet_flies_paper_formation(tmp_path, fleet_ports, missions_dir):
    """``fleetpilot run`` with the passphrase in the environment: every link signed, nothing
    refused, the mission completed; each vessel keeps the key and a timestamp."""
    import json
    import os

    out = tmp_path / "run"
    env = dict(os.environ, **{PASSPHRASE_ENV: "sesame"})
    proc = subprocess.run([sys.executable, "-m", "autopilot", "run", str(missions_dir / "paper-formation.toml"),
                           "--out", str(out), "--no-plots", "--port-base", str(fleet_ports.port_base),
                           "--timeout-s", "400"], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "COMPLETED" in proc.stdout
    link = json.loads((out / "sim-summary.json").read_text(encoding="utf-8"))["link"]
    assert link["signing_refused"] == 0 and link["invalid_datagrams"] == 0 and link["messages_in"] > 1000
    for sysid in range(1, 6):
        state = SigningStore(path=out / "state" / f"vessel-{sysid}").load()
        assert state.key == KEY and state.timestamp > signing_timestamp(time.time() - 3600)
        tlog = (out / f"vessel-{sysid}.tlog").read_bytes()
        # the first record: 8 bytes of time, then a MAVLink 2 frame with the signed flag
        assert tlog[8] == mavlink.PROTOCOL_MARKER_V2 and tlog[10] & mavlink.MAVLINK_IFLAG_SIGNED


# ------------------------------------------------------------------------------------------------
# the fast codec, signed: byte for byte and field for field pymavlink's
# ------------------------------------------------------------------------------------------------
def _signing_mav(key: bytes | None, *, src: int = 250, timestamp: int = T0, link_id: int = 3) -> mavlink.MAVLink:
    from autopilot.mavlink.signing import SigningMAVLink, allow_unsigned

    mav = SigningMAVLink(None, srcSystem=src, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.allow_unsigned_callback = allow_unsigned
        mav.signing.timestamp, mav.signing.link_id = timestamp, link_id
    return mav


def test_frame_of_signs_as_pymavlink_does():
    from autopilot.mavlink.codec import frame_of

    args = (123456789, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 300000000, 1220000000, 0, 100, -200, 0, 0, 0, 0, 700, 0)
    ours, theirs = _signing_mav(KEY), _signing_mav(KEY)
    for seq in range(3):
        ours.seq = theirs.seq = seq
        assert frame_of(ours, mavlink.MAVLink_hil_state_quaternion_message, args) == \
            mavlink.MAVLink_hil_state_quaternion_message(*args).pack(theirs)
    assert ours.signing.timestamp == theirs.signing.timestamp == T0 + 3


def test_decode_datagram_takes_signed_frames_only_with_a_key_and_as_pymavlink_does():
    from autopilot.mavlink.codec import decode_datagram

    tx = _signing_mav(KEY)
    msgs = [mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            mavlink.MAVLink_statustext_message(6, b"hello", 0, 0),
            mavlink.MAVLink_obstacle_distance_message(1, 0, list(range(72)), 5, 20, 2000, 0.0, 0.0, 12)]
    data = b"".join(m.pack(tx) for m in msgs)
    fast = decode_datagram(data, _signing_mav(KEY, src=1))
    slow = _signing_mav(KEY, src=1).parse_buffer(data)
    assert [m.to_dict() for m in fast] == [m.to_dict() for m in slow]
    assert [(m.get_signed(), m.get_link_id(), bytes(m.get_msgbuf()), m.get_header().incompat_flags)
            for m in fast] == [(m.get_signed(), m.get_link_id(), bytes(m.get_msgbuf()), m.get_header().incompat_flags)
                               for m in slow]
    assert all(m.get_signed() and m.get_link_id() == 3 for m in fast)
    assert decode_datagram(data) is None and decode_datagram(data, _signing_mav(None, src=1)) is None
    unsigned = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    assert decode_datagram(data + msgs[0].pack(unsigned), _signing_mav(KEY, src=1)) is None  # to the slow path
    wrong = _signing_mav(KEY, src=1)
    wrong.signing.secret_key = OTHER_KEY
    assert decode_datagram(data, wrong) == [] and wrong.signing.reject_count == 3
    replay = _signing_mav(KEY, src=1)
    assert len(decode_datagram(data, replay)) == 3 and decode_datagram(data, replay) == []


# ------------------------------------------------------------------------------------------------
# the simulator, signed: a forged heartbeat cannot take a vessel's controls
# ------------------------------------------------------------------------------------------------
def test_a_signed_simulator_ignores_an_unsigned_heartbeat_claiming_a_vessel(fleet_ports, tmp_path, write_scenario):
    from sim.lockstep import LockstepParams, LockstepSimulator
    from sim.standin import FixedControls, StandinAutopilot
    from sim.world import World
    from test_lockstep import THREE_VESSELS

    world = World(load_scenario(write_scenario(THREE_VESSELS)))
    params = LockstepParams(port_base=fleet_ports.port_base, duration_s=2.0, start_timeout_s=10.0, speedup=1.0,
                            signing_key=KEY)
    sim = LockstepSimulator(world, params=params, out_dir=tmp_path / "out", log=(tmp_path / "log").open("w"))
    sim_addr = (fleet_ports.host, fleet_ports.sim_hil)

    async def run():
        task = asyncio.create_task(sim.run(asyncio.Event()))
        standins = []
        for sysid in (1, 2, 3):
            standin = await StandinAutopilot(sysid=sysid, sim_addr=sim_addr, law=FixedControls()).open()
            standin.endpoint.set_signing(SigningSetup(key=KEY, link_id=1, initial_timestamp=signing_timestamp(time.time())))
            standins.append(standin)
        forger = await MavEndpoint.open(sysid=2, remote_addr=sim_addr)
        try:
            async with asyncio.timeout(60):
                while not task.done():
                    forger.send(forger.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT,
                                                            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 0))
                    await asyncio.sleep(0.05)
                return await task, standins[1].endpoint.local_addr
        finally:
            forger.close()
            for s in standins:
                await s.close()

    summary, vessel_two = asyncio.run(run())
    sim._log_file.close()
    assert summary["stopped_by"] == "duration" and summary["steps"] == 20
    assert sim.links[2].addr == vessel_two and not sim.links[2].dead
    assert summary["link"]["signing_refused"] > 10


# ------------------------------------------------------------------------------------------------
# the launcher's ground station, signed: forged telemetry is not news
# ------------------------------------------------------------------------------------------------
def test_a_signed_ground_station_ignores_forged_unsigned_telemetry():
    from autopilot.ground.station import GroundStation

    async def run():
        gcs = await GroundStation.open(signing_key=KEY)
        forger = await MavEndpoint.open(sysid=1, remote_addr=gcs.link.local_addr)
        genuine = await MavEndpoint.open(sysid=2, remote_addr=gcs.link.local_addr,
                                         signing=SigningSetup(key=KEY, initial_timestamp=signing_timestamp(time.time())))
        try:
            for ep in (forger, genuine):
                ep.send(ep.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 0))
            forger.send(mavlink.MAVLink_mission_item_reached_message(3))
            async with asyncio.timeout(5):
                while 2 not in gcs.vessels:
                    await asyncio.sleep(0.01)
            await asyncio.sleep(0.1)
            return sorted(gcs.vessels), gcs.link.stats.signing_refused
        finally:
            for ep in (forger, genuine):
                ep.close()
            await gcs.close()

    heard, refused = asyncio.run(run())
    assert heard == [2] and refused == 2


# ------------------------------------------------------------------------------------------------
# a signed fleet in one process: every frame signed and checked, the same flight
# ------------------------------------------------------------------------------------------------
def test_a_signed_fleet_in_process_flies_as_the_unsigned_one(missions_dir):
    from sim.inprocess import InProcessFleet, fly

    scenario = load_scenario(missions_dir / "paper-formation.toml")
    fleet = InProcessFleet(scenario, signing_key=KEY)
    signed = fleet.run(duration_s=120.0)
    unsigned = fly(scenario, duration_s=120.0)
    at_simulator = fleet._sim.mav.signing  # what the simulator's endpoint checked
    assert at_simulator.goodsig_count > 1000 and at_simulator.reject_count == 0
    assert [e["text"] for e in signed.events] == [e["text"] for e in unsigned.events]
    for sysid in (1, 5):
        assert list(signed.tracks[sysid].xy_m[-1]) == pytest.approx(list(unsigned.tracks[sysid].xy_m[-1]), abs=1e-6)
