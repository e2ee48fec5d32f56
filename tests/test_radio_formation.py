"""The formation over a late radio (issue 12): peers dated by the sender's stamp and
dead-reckoned to now, with analytic expectations."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.peers import PeerState, PeerTable
from autopilot.mavlink.position import global_position_int
from autopilot.scenario import load_scenario
from autopilot.state import NavState
from autopilot.vessel.core import Link, VesselCore
from autopilot.vessel.persist import MemoryStore
from vessel_harness import ORIGIN, write_chart_scenario

SIM_ADDR = ("127.0.0.1", 14560)
PEER_ADDR = ("127.0.0.1", 15001)


def wire(msg: mavlink.MAVLink_message, *, src: int) -> mavlink.MAVLink_message:
    [decoded] = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, srcSystem=src, srcComponent=1)))
    return decoded


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    return load_scenario(write_chart_scenario(tmp_path_factory.mktemp("radio-formation")))


def east_peer(*, stamp_s: float, received_s: float | None = None) -> PeerState:
    return PeerState(sysid=1, xy_m=(100.0, 200.0), velocity_xy_mps=(5.0, 0.0), heading_rad=math.pi / 2,
                     time_s=stamp_s, received_s=received_s)


def test_a_peer_stamped_half_a_second_ago_at_5_mps_east_is_used_2_5_m_east_of_its_report():
    table = PeerTable()
    assert table.update(east_peer(stamp_s=9.5, received_s=10.0), now_s=10.0)
    est = table.estimates(10.0, 3.0)[1]
    assert est.valid and est.age_s == pytest.approx(0.5)
    assert est.xy_m == pytest.approx((102.5, 200.0))
    assert est.state.heading_rad == pytest.approx(math.pi / 2)  # heading unchanged
    assert est.state.received_s == 10.0 and table.age_s(1, 10.0) == pytest.approx(0.5)
    # the same report 4 s later: dead-reckoned 22.5 m east, and stale
    est = table.lookup(1, 14.0, 3.0)
    assert not est.valid and est.xy_m == pytest.approx((122.5, 200.0))


def test_a_late_report_is_ordered_by_the_senders_stamp_not_by_its_arrival():
    table = PeerTable()
    assert table.update(east_peer(stamp_s=10.0, received_s=10.6), now_s=10.6)
    # stamped earlier, arrived later (jitter): older news, ignored
    assert not table.update(east_peer(stamp_s=9.8, received_s=10.7), now_s=10.7)
    assert table.lookup(1, 10.7, 3.0).state.time_s == 10.0


def test_the_core_dates_a_peer_by_its_time_boot_ms_and_keeps_the_receipt(scenario):
    """Sent at the sender's simulation time 4.0 s, heard at the follower's 4.5 s."""
    follower = VesselCore(scenario=scenario, sysid=2, store=MemoryStore())
    follower.start(0.0)
    from autopilot.mavlink.hil import encode_hil_state
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    state = encode_hil_state(mav, time_s=4.5, xy_m=(-500.0, -500.0), heading_rad=0.0, vel_xy_mps=(0.0, 1.0),
                             yaw_rate_radps=0.0, water_speed_mps=1.0, geo=ORIGIN)
    follower.receive(Link.SIM, wire(state, src=250), SIM_ADDR, 0.1)
    lat, lon = ORIGIN.to_latlon_deg(-100.0, -300.0)
    nav = NavState(time_s=4.0, xy_m=(-100.0, -300.0), lat_deg=lat, lon_deg=lon, heading_rad=math.pi / 2,
                   vel_xy_mps=(5.0, 0.0), yaw_rate_radps=0.0, water_speed_mps=5.0)
    follower.receive(Link.PEER, wire(global_position_int(nav, time_s=nav.time_s), src=1), PEER_ADDR, 0.2)
    est = follower.peers.estimates(4.5, 3.0)[1]
    assert est.state.time_s == pytest.approx(4.0) and est.state.received_s == pytest.approx(4.5)
    assert est.age_s == pytest.approx(0.5)
    assert est.xy_m == pytest.approx((-97.5, -300.0), abs=0.05)  # 2.5 m east of the report
