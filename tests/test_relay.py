"""The relay (issue 12): the leader's traffic re-broadcast by followers as TUNNEL, pure
(wrap/unwrap with and without signing, duplicates, the hop limit, the rate bounds), then three
vessel cores on a small broadcast medium where vessel 3 cannot hear vessel 1: 3 still gets 1's
state and route, through 2."""

from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.codec import decode_datagram
from autopilot.mavlink.hil import encode_hil_state
from autopilot.mavlink.signing import SigningMAVLink, SigningSetup, apply_signing, key_of_passphrase
from autopilot.mavlink.tunnel import (MAX_RELAYED_FRAME_BYTES, RELAY_PAYLOAD_TYPE, RelayedFrame, RelayFormatError,
                                      is_relay_tunnel, relay_tunnel, relayed_frame_of)
from autopilot.scenario import load_scenario
from autopilot.vessel.core import CoreOutput, Link, VesselCore
from autopilot.vessel.link_signing import VesselSigning
from autopilot.vessel.persist import MemoryStore
from autopilot.vessel.relay import BUCKET_S, TUNNEL_OVERHEAD_BYTES, Relay, RelayParams
from autopilot.vessel.signing_store import MemorySigningStore
from vessel_harness import GCS_COMPID, GCS_SYSID, ORIGIN, latlon_e7, write_chart_scenario

KEY = key_of_passphrase("correct-horse-battery-staple")
OTHER_KEY = key_of_passphrase("another fleet")
LEADER = 1
FLEET = frozenset({1, 2, 3, 4})


class Sender:
    """One vessel's transmitter: frames with its sysid and sequence numbers, signed with ``key``."""

    def __init__(self, sysid: int, key: bytes | None = None) -> None:
        self.mav = SigningMAVLink(None, srcSystem=sysid, srcComponent=1)
        if key is not None:
            apply_signing(self.mav, SigningSetup(key=key, link_id=2, initial_timestamp=10**12))

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data


class Receiver:
    """One vessel's receiving link: decodes and checks a frame as the vessel's link does."""

    def __init__(self, key: bytes | None = None) -> None:
        self.mav = SigningMAVLink(None, srcSystem=99, srcComponent=1)
        if key is not None:
            apply_signing(self.mav, SigningSetup(key=key))

    def message(self, data: bytes) -> mavlink.MAVLink_message:
        [msg] = decode_datagram(data, self.mav if self.mav.signing.secret_key is not None else None)
        return msg


def position(time_ms: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_global_position_int_message(time_ms, 300_000_000, 1_220_000_000, 0, 0, 100, 200, 0, 4500)


def relay_of(sysid: int, *, key: bytes | None = None, relays: bool = True, **params) -> Relay:
    return Relay(sysid=sysid, leader=LEADER, fleet=FLEET, relays=relays, params=RelayParams(**params), key=key)


def tunnels(out: CoreOutput) -> list[mavlink.MAVLink_message]:
    return [t.message for t in out.transmits if t.message.get_type() == "TUNNEL"]


def on_air(msg: mavlink.MAVLink_message, sender: Sender, receiver: Receiver) -> mavlink.MAVLink_message:
    return receiver.message(sender.frame(msg))


# ------------------------------------------------------------------------------------------------
# the wire
# ------------------------------------------------------------------------------------------------
def test_a_relayed_frame_round_trips_through_a_tunnel():
    frame = Sender(1).frame(position(1234))
    relayed = RelayedFrame(hops_left=2, relay_origin=3, relay_seq=65535, frame=frame)
    tunnel = Receiver().message(Sender(3).frame(relay_tunnel(relayed)))
    assert is_relay_tunnel(tunnel) and tunnel.payload_type == RELAY_PAYLOAD_TYPE > 32767  # the private range
    assert (tunnel.target_system, tunnel.target_component) == (0, 0)
    assert relayed_frame_of(tunnel) == relayed
    with pytest.raises(ValueError):
        RelayedFrame(hops_left=0, relay_origin=3, relay_seq=0, frame=bytes(MAX_RELAYED_FRAME_BYTES + 1))
    short = mavlink.MAVLink_tunnel_message(0, 0, RELAY_PAYLOAD_TYPE, 3, [1] * 128)
    with pytest.raises(RelayFormatError):
        relayed_frame_of(short)


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_a_follower_relays_the_leaders_state_and_the_receiver_unwraps_it_as_from_the_leader(key):
    leader, follower = Sender(1, key), Sender(2, key)
    relay2, relay3 = relay_of(2, key=key), relay_of(3, key=key)
    direct = on_air(position(5000), leader, Receiver(key))
    out = CoreOutput()
    assert relay2.heard(out, direct, now=5.0) is False
    [tunnel] = tunnels(out)
    assert relayed_frame_of(tunnel).hops_left == 0 and relayed_frame_of(tunnel).relay_origin == 2
    inner = relay3.unwrap(CoreOutput(), on_air(tunnel, follower, Receiver(key)), now=5.1)
    assert inner is not None
    assert bytes(inner.get_msgbuf()) == bytes(direct.get_msgbuf())  # the original frame, signature and all
    assert (inner.get_srcSystem(), inner.time_boot_ms, inner.lat) == (1, 5000, 300_000_000)
    assert bool(getattr(inner, "_signed", False)) is (key is not None)


def test_a_relayed_frame_not_signed_with_the_fleets_key_is_refused():
    for leader_key in (None, OTHER_KEY):
        relay2, relay3 = relay_of(2, key=leader_key), relay_of(3, key=KEY)
        out = CoreOutput()
        relay2.heard(out, on_air(position(1), Sender(1, leader_key), Receiver(leader_key)), now=1.0)
        [tunnel] = tunnels(out)  # 2 is fooled (or of the other fleet); 3 checks the inner signature
        assert relay3.unwrap(CoreOutput(), on_air(tunnel, Sender(2, KEY), Receiver(KEY)), now=1.0) is None
        assert relay3.counters.refused == 1


def test_duplicates_count_once_direct_or_relayed():
    leader, r = Sender(1), Receiver()
    relay2, relay3, relay4 = relay_of(2), relay_of(3), relay_of(4)
    first, second = on_air(position(1), leader, r), on_air(position(2), leader, r)
    out2, out4 = CoreOutput(), CoreOutput()
    relay2.heard(out2, first, 1.0)
    relay4.heard(out4, first, 1.0)
    [from2], [from4] = tunnels(out2), tunnels(out4)
    sender2, sender4 = Sender(2), Sender(4)
    # the same relay event twice, then another relayer's copy of the same frame: once
    tunnel2 = on_air(from2, sender2, r)
    assert relay3.unwrap(CoreOutput(), tunnel2, 1.1) is not None
    assert relay3.unwrap(CoreOutput(), tunnel2, 1.2) is None
    assert relay3.unwrap(CoreOutput(), on_air(from4, sender4, r), 1.2) is None
    # ... and the direct copy after the relayed one is a duplicate too
    assert relay3.heard(CoreOutput(), first, 1.3) is True
    # a direct frame first: its relayed copy is the duplicate
    assert relay3.heard(CoreOutput(), second, 2.0) is False
    out2 = CoreOutput()
    relay2.heard(out2, second, 2.0)
    assert relay3.unwrap(CoreOutput(), on_air(tunnels(out2)[0], sender2, r), 2.1) is None
    assert relay3.counters.duplicates == 4


def test_the_hop_limit_bounds_the_relays():
    r = Receiver()
    direct = on_air(position(1), Sender(1), r)
    # RLY_HOPS 2: 2 relays (1 hop left), 3 relays again (0 left), 4 does not relay what it gets
    relay2, relay3, relay4 = relay_of(2, hops=2), relay_of(3, hops=2), relay_of(4, hops=2)
    out = CoreOutput()
    relay2.heard(out, direct, 1.0)
    [t2] = tunnels(out)
    assert relayed_frame_of(t2).hops_left == 1
    out = CoreOutput()
    assert relay3.unwrap(out, on_air(t2, Sender(2), r), 1.1) is not None
    [t3] = tunnels(out)
    assert (relayed_frame_of(t3).hops_left, relayed_frame_of(t3).relay_origin) == (0, 2)  # the event's origin kept
    out = CoreOutput()
    assert relay4.unwrap(out, on_air(t3, Sender(3), r), 1.2) is not None
    assert tunnels(out) == []
    # RLY_HOPS 1 (default) in the fleet: what is relay-received is not relayed again
    out = CoreOutput()
    relay_of(2).heard(out, direct, 1.0)
    [t2_one_hop] = tunnels(out)
    out = CoreOutput()
    assert relay_of(3).unwrap(out, on_air(t2_one_hop, Sender(2), r), 1.1) is not None
    assert tunnels(out) == []
    # RLY_HOPS 0: nothing relayed at all
    out = CoreOutput()
    relay_of(2, hops=0).heard(out, on_air(position(2), Sender(1), r), 2.0)
    assert tunnels(out) == []
    # a relay-received frame's own hops bound a re-relayer with more hops of its own
    out = CoreOutput()
    relay_of(3, hops=5).unwrap(out, on_air(t2, Sender(2), r), 1.1)
    assert relayed_frame_of(tunnels(out)[0]).hops_left == 0


def test_own_frames_frames_for_oneself_and_others_traffic_are_never_relayed():
    r = Receiver()
    relay2 = relay_of(2, hops=3)
    out = CoreOutput()
    # its own frame, relayed back to it by 3: not handed on, not relayed
    own = on_air(position(1), Sender(2), r)
    back = on_air(relay_tunnel(RelayedFrame(hops_left=2, relay_origin=3, relay_seq=7, frame=bytes(own.get_msgbuf()))),
                  Sender(3), r)
    assert relay2.unwrap(out, back, 1.0) is None
    # the leader's transfer to itself; another follower's state; the leader does not relay
    count_to_2 = on_air(mavlink.MAVLink_mission_count_message(2, 1, 3, 0), Sender(1), r)
    assert relay2.heard(out, count_to_2, 1.0) is False
    assert relay2.heard(out, on_air(position(1), Sender(3), r), 1.0) is False
    assert relay_of(1, relays=False).heard(out, on_air(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0), Sender(3), r),
                                           1.0) is False
    assert tunnels(out) == []
    # but the leader's transfer to another follower, both ways, and its announcement are
    for msg, sender in ((mavlink.MAVLink_mission_count_message(3, 1, 3, 0), Sender(1)),
                        (mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0), Sender(3)),
                        (mavlink.MAVLink_named_value_int_message(0, b"ROUTE", 1), Sender(1))):
        relay2.heard(out, on_air(msg, sender, r), 1.0)
    assert len(tunnels(out)) == 3


def test_the_leaders_state_is_relayed_at_a_bounded_rate():
    r, leader = Receiver(), Sender(1)
    relay2 = relay_of(2, state_period_s=1.0)
    out = CoreOutput()
    for k in range(50):  # 5 Hz for 10 s
        relay2.heard(out, on_air(position(200 * k), leader, r), 0.2 * k)
    assert len(tunnels(out)) == 10


def test_the_relays_bandwidth_is_bounded():
    r = Receiver()
    rate_bps = 2000.0
    relay2 = relay_of(2, rate_bps=rate_bps)
    out = CoreOutput()
    sent_bits = []
    leader = Sender(1)
    for k in range(400):  # 40 s of the leader's transfer to 3 at 10 messages a second
        msg = on_air(mavlink.MAVLink_mission_item_int_message(3, 1, k % 30, 6, 16, 0, 1, 0, 0, 0, 0, k, k, 0),
                     leader, r)
        before = len(tunnels(out))
        relay2.heard(out, msg, 0.1 * k)
        if len(tunnels(out)) > before:
            sent_bits.append((0.1 * k, 8 * (len(msg.get_msgbuf()) + TUNNEL_OVERHEAD_BYTES)))
    total_bits = sum(b for _, b in sent_bits)
    assert total_bits <= rate_bps * (40.0 + BUCKET_S)
    assert total_bits >= rate_bps * 40.0 * 0.9  # the bound, not far less
    assert relay2.counters.over_budget == 400 - len(sent_bits) > 0
    # in any 5 s, at most 5 s of the rate plus the bucket
    for t0 in range(0, 36):
        assert sum(b for t, b in sent_bits if t0 <= t < t0 + 5) <= rate_bps * (5 + BUCKET_S)


# ------------------------------------------------------------------------------------------------
# three cores on a radio where 3 cannot hear 1
# ------------------------------------------------------------------------------------------------
PEER_ADDR = {s: ("127.0.0.1", 15000 + s) for s in (1, 2, 3)}
GCS_ADDR = ("127.0.0.1", 14550)
THIRD = """
[[vessels]]
sysid = 3
role = "follower"
xy_m = [-700.0, -700.0]
"""


class Radio:
    """A broadcast medium: every peer transmit of a core is one frame that every other core
    hears (whatever its destination) unless the pair is in ``deaf``; frames signed with ``key``."""

    def __init__(self, cores: dict[int, VesselCore], *, key: bytes | None, deaf: set[frozenset[int]]) -> None:
        self.cores, self.deaf = cores, deaf
        self.senders = {s: Sender(s, key) for s in cores}
        self.receivers = {s: Receiver(key) for s in cores}
        self.heard: list[tuple[int, int, str]] = []  # (receiver, sender, type)

    def deliver(self, sysid: int, out: CoreOutput, now: float) -> None:
        pending = [(sysid, out)]
        while pending:
            src, out = pending.pop(0)
            for t in out.transmits:
                if t.link is not Link.PEER:
                    continue
                data = self.senders[src].frame(t.message)
                for dst, core in self.cores.items():
                    if dst == src or frozenset({src, dst}) in self.deaf:
                        continue
                    msg = self.receivers[dst].message(data)
                    self.heard.append((dst, src, msg.get_type()))
                    pending.append((dst, core.receive(Link.PEER, msg, PEER_ADDR[src], now)))


def gcs(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, srcSystem=GCS_SYSID,
                                                                             srcComponent=GCS_COMPID)))
    return decoded


def hil(time_s: float, xy_m) -> mavlink.MAVLink_message:
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    msg = encode_hil_state(mav, time_s=time_s, xy_m=xy_m, heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                           yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN)
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mav))
    return decoded


def start_mission(leader: VesselCore, now: float):
    items = [(0.0, 0.0), (-500.0, 500.0)]
    out = leader.receive(Link.GCS, gcs(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0)), GCS_ADDR, now)
    while (requests := [t.message for t in out.transmits if t.message.get_type() == "MISSION_REQUEST_INT"]):
        lat, lon = latlon_e7(*items[requests[0].seq])
        item = mavlink.MAVLink_mission_item_int_message(1, 1, requests[0].seq, 6, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0.0)
        out = leader.receive(Link.GCS, gcs(item), GCS_ADDR, now)
    out = leader.receive(Link.GCS, gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_MISSION_START, 0,
                                                                            0, 0, 0, 0, 0, 0, 0)), GCS_ADDR, now)
    [job] = out.plan_jobs
    return job


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_vessel_3_beyond_the_leaders_range_gets_its_state_and_route_through_2(tmp_path, key):
    scenario = load_scenario(write_chart_scenario(tmp_path, THIRD))
    cores = {}
    for s in (1, 2, 3):
        signing = None if key is None else VesselSigning(store=MemorySigningStore(), start_key=key)
        cores[s] = VesselCore(scenario=scenario, sysid=s, store=MemoryStore(), ground_stations=(GCS_ADDR,),
                              signing=signing)
        cores[s].start(0.0)
    radio = Radio(cores, key=key, deaf={frozenset({1, 3})})
    # the leader's state, 5 Hz for 3 s: 3 hears it only through 2, at the relay's rate (1 Hz)
    # the leader's simulation time is the followers' host time here (they have no simulator): peers are
    # dated by the sender's clock, so the two must agree
    for k in range(15):
        radio.deliver(1, cores[1].receive(Link.SIM, hil(0.2 * k, (-500.0, -500.0)), ("127.0.0.1", 14500),
                                          0.2 * k), 0.2 * k)
    assert not any(dst == 3 and src == 1 for dst, src, _ in radio.heard)  # 3 never hears 1 itself
    assert LEADER in cores[3].peers.fresh(cores[3].vessel_time_s(2.8), 3.0)
    # (and the leader's shape, FORM_SCL and FORM_COL, relayed as they come: twice a second)
    assert 3 + 6 <= cores[2].relay.counters.relayed <= 4 + 6 and cores[3].relay.counters.unwrapped >= 3 + 6
    # the route: announced, sent to 2 and (relayed both ways through 2) to 3
    job = start_mission(cores[1], now=3.0)
    radio.deliver(1, cores[1].plan_finished(job, route=job.run(), error=None, now=3.0), 3.0)
    now = 3.0
    while now < 20.0 and cores[1].route_delivery.delivered(3) != 1:
        now += 0.1
        # the leader's simulator steps on (its route services run on its states' time)
        radio.deliver(1, cores[1].receive(Link.SIM, hil(now, (-500.0, -500.0)), ("127.0.0.1", 14500), now),
                      now)
        for s, core in cores.items():
            if (t := core.next_timer()) is not None and t <= now:
                radio.deliver(s, core.handle_timer(now), now)
    assert cores[1].route_delivery.delivered(2) == cores[1].route_delivery.delivered(3) == 1
    route_2, route_3 = (cores[s].pilot.follower.leader_route_xy_m for s in (2, 3))
    assert len(route_3) >= 2 and route_3 == route_2
    assert cores[2].route_receiver.version == cores[3].route_receiver.version == 1
    assert now < 4.0  # at once, no timeout on the way
    # 2 heard the transfer to 3 (not for it) and did not answer it
    assert cores[2].route_receiver.server.mission.version == 1


def test_a_follower_that_lacks_the_announced_version_asks_and_gets_it(tmp_path):
    scenario = load_scenario(write_chart_scenario(tmp_path, THIRD))
    cores = {s: VesselCore(scenario=scenario, sysid=s, store=MemoryStore(), ground_stations=(GCS_ADDR,))
             for s in (1, 2, 3)}
    for core in cores.values():
        core.start(0.0)
    radio = Radio(cores, key=None, deaf={frozenset({1, 3}), frozenset({2, 3})})  # 3 hears nobody
    job = start_mission(cores[1], now=1.0)
    radio.deliver(1, cores[1].plan_finished(job, route=job.run(), error=None, now=1.0), 1.0)
    run_timers(cores, radio, 1.0, 10.5)  # the push to 3 is given up (6 x 1.5 s); the next after 5 s
    assert cores[3].route_receiver.version == 0 and cores[1].route_delivery.followers[3].retry_at_s > 14.0
    radio.deaf = {frozenset({1, 3})}  # 3 comes within 2's range: the announcements reach it
    run_timers(cores, radio, 10.5, 13.5)
    assert cores[3].route_receiver.version == 1 and cores[1].route_delivery.delivered(3) == 1
    assert "MISSION_REQUEST_LIST" in {mtype for dst, src, mtype in radio.heard if src == 3}


def run_timers(cores: dict[int, VesselCore], radio: Radio, from_s: float, until_s: float) -> None:
    now = from_s
    while now < until_s:
        now += 0.05
        for s, core in cores.items():
            if (t := core.next_timer()) is not None and t <= now:
                radio.deliver(s, core.handle_timer(now), now)


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=255), st.binary(min_size=0, max_size=128))
def test_any_relay_tunnel_payload_is_unwrapped_or_counted_never_raised(length, payload):
    tunnel = mavlink.MAVLink_tunnel_message(0, 0, RELAY_PAYLOAD_TYPE, length, list(payload.ljust(128, b"\0")))
    relay = relay_of(2, hops=3)
    out = CoreOutput()
    inner = relay.unwrap(out, Receiver().message(Sender(3).frame(tunnel)), 1.0)
    counted = relay.counters.malformed + relay.counters.refused + relay.counters.unwrapped
    assert counted == 1 and (inner is None) == (relay.counters.unwrapped == 0)
