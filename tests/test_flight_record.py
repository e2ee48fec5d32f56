"""The warm restart in the vessel core (no sockets, a fake clock): what the vessel is doing is
written to its store when it changes, and a new core on the same store resumes it at its first
simulator state, saying so."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Mode
from autopilot.vessel.core import Link, VesselCore
from autopilot.vessel.flight_record import FlightRecord
from test_vessel_core import (  # noqa: F401  (scenario: the fixture)
    FOLLOWER, GCS_ADDR, LEADER, SIM_ADDR, MemoryStore, command, hil, make, scenario, texts, upload_mission,
)

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class CountingStore(MemoryStore):
    def __init__(self) -> None:
        super().__init__()
        self.flight_saves = 0

    def save_flight(self, record) -> None:
        super().save_flight(record)
        self.flight_saves += 1


def leader_in_auto_at_item_2(scenario, store) -> VesselCore:
    core = make(scenario, store=store)
    core.receive(Link.SIM, hil(1.0), SIM_ADDR, 0.1)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, 0.2)
    upload_mission(core, [(-500.0, 500.0), (-500.0, 900.0)], now=0.3)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_MISSION_START), GCS_ADDR, 0.4)
    [job] = out.plan_jobs
    core.plan_finished(job, route=job.run(), error=None, now=0.5)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2), GCS_ADDR, 0.6)
    return core


def test_the_leader_resumes_auto_at_its_item_from_where_it_is(scenario):
    store = CountingStore()
    before = leader_in_auto_at_item_2(scenario, store)
    record = FlightRecord.from_json(store.flight)
    assert (record.mode, record.armed, record.current_seq) == (Mode.AUTO, True, 2)

    core = make(scenario, store=store)  # the restarted process
    assert core.helm.mode == Mode.HOLD and not core.helm.armed  # nothing before the first state
    out = core.receive(Link.SIM, hil(40.0, xy_m=(-300.0, 200.0)), SIM_ADDR, 1.0)
    assert "Restarted: resuming AUTO at item 2" in texts(out)
    assert (core.helm.mode, core.helm.armed, core.helm.current_seq) == (Mode.AUTO, True, 2)
    assert core.helm.home_xy_m == pytest.approx(before.helm.home_xy_m)
    [job] = out.plan_jobs  # the rest of the mission, planned from where the hull is
    assert job.request.start_xy_m == pytest.approx((-300.0, 200.0), abs=0.1)
    [goal] = job.request.waypoints_xy_m
    assert goal == pytest.approx((-500.0, 900.0), abs=0.1)
    heartbeats = [t.message for t in out.transmits if t.message.get_type() == "HEARTBEAT"]
    assert heartbeats and heartbeats[-1].custom_mode == Mode.AUTO
    assert heartbeats[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_the_record_is_written_on_change_not_every_step(scenario):
    store = CountingStore()
    core = make(scenario, store=store)
    for k in range(50):
        core.receive(Link.SIM, hil(1.0 + 0.1 * k), SIM_ADDR, 0.1 + 0.01 * k)
    assert store.flight_saves == 1  # the first state of a new flight
    core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), GCS_ADDR, 1.0)
    for k in range(50):
        core.receive(Link.SIM, hil(6.0 + 0.1 * k), SIM_ADDR, 1.1 + 0.01 * k)
    assert store.flight_saves == 2 and store.flight["armed"] is True


def test_a_follower_resumes_follow_with_the_leaders_route(scenario):
    store = MemoryStore()
    core = make(scenario, sysid=FOLLOWER, store=store)
    core.receive(Link.SIM, hil(1.0), SIM_ADDR, 0.1)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=FOLLOWER), GCS_ADDR, 0.2)
    core.receive(Link.GCS, command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, Mode.FOLLOW, target=FOLLOWER), GCS_ADDR, 0.3)
    route = [(-500.0, -500.0), (0.0, 0.0), (500.0, 500.0)]
    core.pilot.follower.set_leader_route(route)  # as the route receiver does
    core.receive(Link.SIM, hil(1.1), SIM_ADDR, 0.4)
    assert FlightRecord.from_json(store.flight).leader_route_xy_m == tuple(route)

    again = make(scenario, sysid=FOLLOWER, store=store)
    out = again.receive(Link.SIM, hil(30.0), SIM_ADDR, 1.0)
    assert "Restarted: resuming FOLLOW" in texts(out)
    assert (again.helm.mode, again.helm.armed) == (Mode.FOLLOW, True)
    assert again.pilot.follower.leader_route_xy_m == tuple(route)


def test_a_new_flight_resumes_nothing_and_a_damaged_record_is_a_warning(scenario):
    store = MemoryStore()
    leader_in_auto_at_item_2(scenario, store)
    fresh = VesselCore(scenario=scenario, sysid=LEADER, store=store, resume=False)
    fresh.start(0.0)
    out = fresh.receive(Link.SIM, hil(40.0), SIM_ADDR, 1.0)
    assert not any(t.startswith("Restarted") for t in texts(out)) and fresh.helm.mode == Mode.HOLD
    assert store.flight["mode"] == Mode.HOLD and store.flight["armed"] is False  # overwritten by the new flight

    store.flight = {"mode": 99, "armed": "yes"}
    damaged = VesselCore(scenario=scenario, sysid=LEADER, store=store)
    out = damaged.start(0.0)
    assert any(t.startswith("Stored flight unreadable") for t in texts(out))
    out = damaged.receive(Link.SIM, hil(1.0), SIM_ADDR, 0.1)
    assert damaged.helm.mode == Mode.HOLD and not damaged.helm.armed


@pytest.mark.parametrize("stored", [
    [], None, "AUTO", {"mode": 10}, {"mode": 10, "armed": True, "current_seq": 2, "mission_complete": False,
                                     "home_xy_m": [10 ** 400, 0]},
    {"mode": 10, "armed": True, "current_seq": 2.5, "mission_complete": False, "home_xy_m": [0, 0]},
    {"mode": 10, "armed": True, "current_seq": 1, "mission_complete": False, "home_xy_m": [0, 0],
     "leader_route_xy_m": {"a": 1}},
    {"mode": 10, "armed": True, "current_seq": 1, "mission_complete": False, "home_xy_m": ["nan", 0]},
], ids=["list", "null", "string", "partial", "huge", "float-seq", "dict-route", "nan"])
def test_any_stored_record_that_is_not_one_is_a_warning_never_a_crash(scenario, stored):
    store = MemoryStore()
    store.flight = stored
    core = VesselCore(scenario=scenario, sysid=FOLLOWER, store=store)
    if stored is None:
        assert core.flight.warnings == []
        return
    assert len(core.flight.warnings) == 1 and core.flight.warnings[0].startswith("Stored flight unreadable")
    core.start(0.0)
    core.receive(Link.SIM, hil(1.0), SIM_ADDR, 0.1)
    assert core.helm.mode == Mode.HOLD and not core.helm.armed


def test_the_fleet_id_is_the_autopilot_version_uid(scenario):
    core = VesselCore(scenario=scenario, sysid=LEADER, store=MemoryStore(), fleet_id=0x1234_5678_9ABC_DEF0)
    core.start(0.0)
    out = core.receive(Link.GCS, command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148), GCS_ADDR, 0.1)
    [version] = [t.message for t in out.transmits if t.message.get_type() == "AUTOPILOT_VERSION"]
    assert version.uid == 0x1234_5678_9ABC_DEF0


def test_the_state_directory_keeps_the_record_in_flight_json(tmp_path):
    from autopilot.vessel.persist import StateDir, StateFileError

    state = StateDir(path=tmp_path / "vessel-2")
    assert state.load_flight() is None
    record = FlightRecord(mode=Mode.FOLLOW, armed=True, current_seq=0, mission_complete=False, home_xy_m=(1.0, 2.0),
                          leader_route_xy_m=((0.0, 0.0), (700.0, 0.0)), slot_fwd_stbd_m=(-130.0, 75.0))
    state.save_flight(record.to_json())
    assert FlightRecord.from_json(state.load_flight()) == record
    assert [p.name for p in state.path.iterdir()] == ["flight.json"]  # no temporary file left
    state.flight_path.write_text('{"version": 7, "flight": {}}')
    with pytest.raises(StateFileError, match="not a version-1 flight file"):
        state.load_flight()
