"""The formation's shape over the peer link (issue 13), at the vessel core: the leader sends
NAMED_VALUE_FLOAT FORM_SCL and FORM_COL to the fleet at 1 Hz of its clock and at once on a
change of the shape's name; a follower core takes them from the leader only, and its slot
follows (its reported slot error measures it); a follower relays them."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.slots import FormationShape
from autopilot.mavlink.hil import encode_hil_state
from autopilot.mavlink.modes import Mode
from autopilot.mavlink.position import global_position_int
from autopilot.mavlink.telemetry import named_value_float
from autopilot.scenario import load_scenario
from autopilot.state import NavState
from autopilot.vessel.core import CoreOutput, Link, To, VesselCore
from autopilot.vessel.persist import MemoryStore
from autopilot.mavlink.telemetry import FORM_COLUMN_NAME, FORM_SCALE_NAME
from vessel_harness import ORIGIN, write_chart_scenario

SIM_ADDR = ("127.0.0.1", 14560)
PEER_ADDR = ("127.0.0.1", 15001)
LEADER_XY_M = (-400.0, -400.0)


def wire(msg: mavlink.MAVLink_message, *, src: int) -> mavlink.MAVLink_message:
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, srcSystem=src, srcComponent=1)))
    return decoded


def hil(time_s: float, xy_m) -> mavlink.MAVLink_message:
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    return wire(encode_hil_state(mav, time_s=time_s, xy_m=xy_m, heading_rad=0.0, vel_xy_mps=(0.0, 0.0),
                                 yaw_rate_radps=0.0, water_speed_mps=0.0, geo=ORIGIN), src=250)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("shape-wire")))


def core_of(scenario, sysid: int) -> VesselCore:
    core = VesselCore(scenario=scenario, sysid=sysid, store=MemoryStore())
    core.start(0.0)
    return core


def shape_sends(out: CoreOutput) -> list[tuple[str, float, int]]:
    return [(t.message.name, t.message.value, t.message.time_boot_ms) for t in out.transmits
            if t.message.get_type() == "NAMED_VALUE_FLOAT" and t.link is Link.PEER and t.to is To.FLEET]


def test_the_leader_sends_its_shape_at_1_hz_of_its_clock_and_at_once_on_a_change(scenario):
    leader = core_of(scenario, 1)
    sent = []
    for k in range(26):  # 2.5 s of simulation time in 0.1-s steps
        t_s = 10.0 + 0.1 * k
        if k == 13:  # the schedule commands the column (its name changes): sent with the next state
            leader.pilot.leader.schedule.shape = FormationShape(scale=0.5, column=1.0)
        sent += shape_sends(leader.receive(Link.SIM, hil(t_s, LEADER_XY_M), SIM_ADDR, 0.01 * k))
    assert sent == [(FORM_SCALE_NAME, 1.0, 10_000), (FORM_COLUMN_NAME, 0.0, 10_000),
                    (FORM_SCALE_NAME, 1.0, 11_000), (FORM_COLUMN_NAME, 0.0, 11_000),
                    (FORM_SCALE_NAME, 0.5, 11_300), (FORM_COLUMN_NAME, 1.0, 11_300),
                    (FORM_SCALE_NAME, 0.5, 12_300), (FORM_COLUMN_NAME, 1.0, 12_300)]


def _leader_report(time_s: float) -> mavlink.MAVLink_message:
    lat, lon = ORIGIN.to_latlon_deg(*LEADER_XY_M)
    nav = NavState(time_s=time_s, xy_m=LEADER_XY_M, lat_deg=lat, lon_deg=lon, heading_rad=0.0,
                   vel_xy_mps=(0.0, 0.0), yaw_rate_radps=0.0, water_speed_mps=0.0)
    return wire(global_position_int(nav, time_s=time_s), src=1)


def test_a_follower_core_fed_the_leaders_shape_moves_its_slot(scenario):
    """The follower sits in its V slot (rank 1 to starboard, (-173.2, 100) m in the leader's
    frame, the leader heading north): slot error 0. The leader commands scale 0.5: the slot
    comes to (-86.6, 50) m, 100 m away; the column at scale 0.5: (-100, 0) m."""
    follower = core_of(scenario, 2)
    assert follower.helm.set_mode(Mode.FOLLOW) is None
    slot = follower.pilot.follower.slots_fwd_stbd_m[2]
    assert slot == pytest.approx((-200.0 * math.cos(math.radians(30.0)), 100.0))
    own = (LEADER_XY_M[0] + slot[1], LEADER_XY_M[1] + slot[0])

    def step(t_s: float, *shape: tuple[str, float], src: int = 1) -> float:
        follower.receive(Link.PEER, _leader_report(t_s), PEER_ADDR, t_s)
        for name, value in shape:
            follower.receive(Link.PEER, wire(named_value_float(name=name, value=value, time_s=t_s), src=src),
                             PEER_ADDR, t_s)
        follower.receive(Link.SIM, hil(t_s, own), SIM_ADDR, t_s)
        return follower.pilot.slot_error_m

    assert step(1.0) == pytest.approx(0.0, abs=0.01)  # nothing heard: the open-water V
    assert step(2.0, (FORM_SCALE_NAME, 0.5), (FORM_COLUMN_NAME, 0.0)) == pytest.approx(100.0, abs=0.01)
    assert follower.pilot.follower.shaped_slots_fwd_stbd_m(2.0)[2] == pytest.approx((slot[0] / 2, slot[1] / 2))
    assert step(3.0, (FORM_COLUMN_NAME, 1.0)) == pytest.approx(math.hypot(slot[0] + 100.0, slot[1]), abs=0.01)
    assert follower.invalid_peer_messages == 0
    # a shape from anyone but the leader is not taken; one out of range is counted
    before = follower.pilot.follower.shape_track.scale
    step(4.0, (FORM_SCALE_NAME, 1.0), src=7)
    step(4.5, (FORM_SCALE_NAME, 1.7))
    assert follower.pilot.follower.shape_track.scale == before and follower.invalid_peer_messages == 1


def test_a_follower_relays_the_leaders_shape(scenario):
    follower = core_of(scenario, 2)
    out = follower.receive(Link.PEER, wire(named_value_float(name=FORM_SCALE_NAME, value=0.8, time_s=1.0), src=1),
                           PEER_ADDR, 1.0)
    assert [t.message.get_type() for t in out.transmits if t.link is Link.PEER] == ["TUNNEL"]
    assert follower.relay.counters.relayed == 1 and follower.pilot.follower.shape_track.scale.value == pytest.approx(0.8)  # (REAL32)
