"""The peer table: latest state per sysid, ages, staleness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.formation.peers import PeerState, PeerTable


def _state(sysid: int, t_s: float, x_m: float = 0.0) -> PeerState:
    return PeerState(sysid=sysid, xy_m=(x_m, 0.0), velocity_xy_mps=(1.0, 2.0), heading_rad=0.5, time_s=t_s)


def test_fresh_drops_entries_older_than_the_timeout_and_takes_them_back_when_heard():
    table = PeerTable()
    table.update(_state(1, 10.0))
    table.update(_state(2, 12.0))
    assert list(table.fresh(12.5, 3.0)) == [1, 2]
    assert list(table.fresh(13.5, 3.0)) == [2]  # 1 unheard for 3.5 s > 3 s
    assert list(table.fresh(13.0, 3.0)) == [1, 2]  # exactly the timeout: still fresh
    assert table.fresh(20.0, 3.0) == {}
    table.update(_state(1, 19.0))
    assert list(table.fresh(20.0, 3.0)) == [1]


def test_lookup_returns_validity_and_age_with_the_state():
    table = PeerTable()
    est = table.lookup(4, 0.0, 3.0)
    assert (est.valid, est.age_s, est.state) == (False, math.inf, None)
    table.update(_state(4, 5.0, x_m=7.0))
    est = table.lookup(4, 6.5, 3.0)
    assert est.valid and est.age_s == pytest.approx(1.5) and est.state.xy_m == (7.0, 0.0)
    est = table.lookup(4, 9.0, 3.0)
    assert not est.valid and est.age_s == pytest.approx(4.0) and est.state is not None
    assert table.age_s(4, 9.0) == pytest.approx(4.0)
    assert table.age_s(9, 9.0) == math.inf


def test_a_late_datagram_does_not_replace_a_newer_state():
    table = PeerTable()
    assert table.update(_state(3, 10.0, x_m=100.0))
    assert not table.update(_state(3, 9.8, x_m=90.0))
    assert table.lookup(3, 10.0, 1.0).state.xy_m == (100.0, 0.0)
    assert len(table) == 1 and 3 in table and list(table) == [3]


def test_course_speed_and_dead_reckoning():
    p = PeerState.from_course_speed(sysid=2, xy_m=(10.0, 20.0), course_rad=math.radians(90.0),
                                    speed_mps=5.0, time_s=1.0)
    assert p.velocity_xy_mps == pytest.approx((5.0, 0.0))
    assert p.speed_mps == pytest.approx(5.0)
    assert p.course_rad == pytest.approx(math.radians(90.0))
    assert p.heading_rad == pytest.approx(math.radians(90.0))
    np.testing.assert_allclose(p.predicted_xy_m(3.0), (20.0, 20.0))
    still = PeerState(sysid=2, xy_m=(0, 0), velocity_xy_mps=(0, 0), heading_rad=1.25, time_s=0.0)
    assert still.course_rad == 1.25


@pytest.mark.parametrize("kwargs", [{"sysid": 0}, {"sysid": 256}, {"time_s": math.nan}, {"xy_m": (math.inf, 0.0)}])
def test_peer_state_is_validated(kwargs):
    base = {"sysid": 2, "xy_m": (0.0, 0.0), "velocity_xy_mps": (0.0, 0.0), "heading_rad": 0.0, "time_s": 0.0}
    with pytest.raises(ValueError):
        PeerState(**(base | kwargs))


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout_s"):
        PeerTable().fresh(0.0, 0.0)
