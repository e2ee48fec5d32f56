"""The formation in confined water (issue 13) flown end to end, as a user flies it: ``fleetpilot
run missions/<scenario>.toml`` (the simulator and five vessel autopilots as real processes over
loopback UDP, in lockstep at ``--speedup max``), then its ``metrics.json`` and
``trajectory.csv`` read back. One run of each scenario per test session (the ``flights`` fixture
of tests/conftest.py), shared by every assertion on it.

- ``confined-strait``: the paper's V (400 m wide) through a winding passage about 460 m wide,
  then a neck about 280 m wide, then open water: the leader scales the V for the passage,
  folds it into a column for the neck and opens it into the V again afterwards;
- ``harbour-entrance``: the V from the open sea through a 300 m entrance between two
  breakwaters into a harbour basin with moored vessels in it.

The issue's done criteria, on both: no collision (a hull touching land is one), every hull at
least 20 m from land, the formation converged before the goal, and every follower within
tolerance of its current slot (scaled, or in column) at least 80 % of the time after the first
convergence, avoidance episodes aside. Each run simulates about 12 min (harbour) and 23 min
(strait); without adaptation they took 25 s and 44 s of wall time on the 2-core machine.
"""

from __future__ import annotations

import math

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(1200)]

SCENARIOS = ["confined-strait", "harbour-entrance"]
#: the least clearance of every hull's edge from land (the issue's done criterion), m
LAND_CLEARANCE_M = 20.0
#: the least fraction of the time after the first convergence in tolerance, per follower
IN_TOLERANCE_FRACTION = 0.8
#: where the strait's neck lies along x (missions/confined-strait.toml), m, and the harbour's
#: breakwaters (missions/harbour-entrance.toml: the entrance on y = 0)
NECK_X_M = (4500.0, 5300.0)
BREAKWATER_Y_M = 0.0


def shape_changes(flight) -> list[dict]:
    """The formation's commanded shapes in order of time: ``{t_s, shape, scale}``, shape "V",
    "scaled" or "column" (metrics.json's ``formation_changes``, from the leader's FORM events)."""
    return sorted(flight.metrics["formation_changes"], key=lambda c: c["t_s"])


# ------------------------------------------------------------------------------------------------
# Both scenarios: the done criteria of the issue
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_the_fleet_reaches_the_goal_with_no_collision_and_no_hull_aground(flights, name):
    flight = flights(name)
    m = flight.metrics
    assert flight.exit_code == 0, flight.output[-3000:]
    assert m["completed"] is True
    assert m["collisions"] == [], m["collisions"]  # grounding included: a hull overlapping land is a "land" collision
    goal = flight.scenario.mission.waypoints_xy_m[-1]
    leader = flight.scenario.leader.sysid
    assert math.dist(flight.tracks[leader].xy_m[-1], goal) < 2 * flight.scenario.mission.acceptance_radius_m


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_hull_keeps_twenty_metres_from_land(flights, name):
    m = flights(name).metrics
    assert m["min_land_clearance_m"] is not None  # both charts have land
    assert m["min_land_clearance_m"] >= LAND_CLEARANCE_M, m["min_land_clearance_m"]


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_formation_converges_before_the_goal_and_holds_its_current_slots(flights, name):
    m = flights(name).metrics
    assert m["formation_converged_s"] is not None, m["formation_error_final_m"]
    assert m["formation_converged_s"] < m["sim_time_s"]
    assert m["formation_in_tolerance_fraction"] is not None
    assert m["formation_in_tolerance_fraction"] >= IN_TOLERANCE_FRACTION, m.get("formation_in_tolerance_by_sysid")
    assert all(e["end_s"] < m["sim_time_s"] for e in m["avoidance"]), m["avoidance"]  # the followers came back


# ------------------------------------------------------------------------------------------------
# The strait: a scaled V in the passage, the column in the neck, the V again in open water
# ------------------------------------------------------------------------------------------------
def test_the_strait_goes_to_column_before_the_neck_and_back_to_the_v_after_it(flights):
    flight = flights("confined-strait")
    changes = shape_changes(flight)
    leader = flight.scenario.leader.sysid
    shapes = [c["shape"] for c in changes]
    assert "scaled" in shapes and "column" in shapes, changes
    first_scaled = shapes.index("scaled")
    first_column = shapes.index("column")
    assert first_scaled < first_column  # the V shrinks first, then folds
    assert all(0.0 < c["scale"] < 1.0 for c in changes if c["shape"] == "scaled")
    # the column is formed before the leader enters the neck ...
    column_t_s = changes[first_column]["t_s"]
    assert flight.xy_at_m(leader, column_t_s)[0] < NECK_X_M[0], changes
    # ... and the V is whole again after the neck, before the goal
    back = [c for c in changes[first_column:] if c["shape"] == "V"]
    assert back, changes
    assert flight.xy_at_m(leader, back[0]["t_s"])[0] > NECK_X_M[1]
    assert back[0]["t_s"] < flight.metrics["sim_time_s"]
    assert shapes[-1] == "V"


# ------------------------------------------------------------------------------------------------
# The harbour: through the entrance in column
# ------------------------------------------------------------------------------------------------
def test_the_harbour_entrance_is_passed_in_column(flights):
    flight = flights("harbour-entrance")
    changes = shape_changes(flight)
    leader = flight.scenario.leader.sysid
    column = [c for c in changes if c["shape"] == "column"]
    assert column, changes
    assert flight.xy_at_m(leader, column[0]["t_s"])[1] < BREAKWATER_Y_M  # formed before the leader is at the entrance
