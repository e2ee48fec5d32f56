"""The parameter table: names MAVLink can carry, ranges and combinations checked when set,
the scenario's [params] validated, and the state directory's atomic files."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, strategies as st

from dataclasses import fields

from autopilot.vessel.params import LAW_PARAMS, PARAM_SPECS, PARAM_TABLE, ParamError, Params, params_for_vessel
from autopilot.vessel.persist import StateDir, StateFileError, atomic_write_json
from autopilot.scenario import ScenarioError, load_scenario
from autopilot.units import KNOT_MPS

SCENARIO = """
name = "p"
[world]
origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
[[vessels]]
sysid = 1
role = "leader"
xy_m = [0.0, 0.0]
[mission]
waypoints_xy_m = [[1000.0, 1000.0]]
cruise_speed_kn = 12.0
acceptance_radius_m = 30.0
{params}
"""


def test_every_law_bound_row_has_its_law_fields_default():
    """A row bound to a formation law's field takes its default from the law's dataclass (one
    place): every bound field's default is the row's, and the defaults build the laws as they are."""
    bound = 0
    for law, names in LAW_PARAMS:
        defaults = {f.name: f.default for f in fields(law)}
        for field_name, name in names.items():
            assert PARAM_SPECS[name].default == pytest.approx(float(defaults[field_name]), rel=0, abs=0), name
            bound += 1
        assert law.from_params(Params.defaults()) == law()
    assert bound >= 17  # FORM_K, FORM_SPD_MAX (twice), the twelve APF_* and three PEER_* rows


def test_table_names_fit_param_set_and_defaults_are_valid():
    assert len({p.name for p in PARAM_TABLE}) == len(PARAM_TABLE)
    for spec in PARAM_TABLE:
        assert 0 < len(spec.name) <= 16 and spec.name.isupper()
        assert spec.min_value <= spec.default <= spec.max_value
        assert spec.unit and spec.description
    params = Params.defaults()
    assert params["CRUISE_SPEED"] == pytest.approx(15.0 * KNOT_MPS)
    assert [params.index_of(p.name) for p in PARAM_TABLE] == list(range(len(PARAM_TABLE)))


@pytest.mark.parametrize("changes, names", [
    ({"WP_RADIUS": 0.0}, "WP_RADIUS"),
    ({"WP_RADIUS": math.nan}, "WP_RADIUS"),
    ({"FS_GCS_ACTION": 0.5}, "FS_GCS_ACTION"),
    ({"FS_GCS_ACTION": 2}, "FS_GCS_ACTION"),
    ({"CRUISE_SPEED": 14.0}, "CRUISE_SPEED"),  # above SPD_MAX = 25 kn
    ({"FORM_SPD_MAX": 5.0}, "FORM_SPD_MAX"),  # below the cruise speed
    ({"APF_VRHO0": 300.0}, "APF_VRHO0"),  # beyond APF_RHO0
    ({"FORM_SPD_MAX": 8.5}, "FORM_SLOT_SPD"),  # FORM_SPD_MAX - CRUISE_SPEED = 0.78 m/s < FORM_SLOT_SPD
    ({"CRUISE_SPEED": 12.0}, "FORM_SLOT_SPD"),  # the followers could not keep up with the moving slots
    ({"FORM_SCL_MIN": 0.1}, "FORM_SCL_MIN"),
    ({"FORM_ADAPT": 0.5}, "FORM_ADAPT"),
    ({"NO_SUCH": 1.0}, "NO_SUCH"),
])
def test_bad_values_and_combinations_are_refused_naming_the_parameter(changes, names):
    with pytest.raises(ParamError, match=f"^{names}:"):
        Params.defaults().with_values(changes)


def test_with_values_checks_changes_together():
    # (CRUISE_SPEED at most FORM_SPD_MAX - FORM_SLOT_SPD: the followers keep up with a changing shape)
    params = Params.defaults().with_values({"SPD_MAX": 15.0, "FORM_SPD_MAX": 15.0, "CRUISE_SPEED": 13.5})
    assert params["CRUISE_SPEED"] == 13.5
    assert Params.defaults()["CRUISE_SPEED"] != 13.5  # immutable


@given(st.floats(min_value=1.0, max_value=1000.0))
def test_any_value_in_range_is_kept(value):
    assert Params.defaults().with_values({"WP_RADIUS": value})["WP_RADIUS"] == value


@given(st.one_of(st.floats(max_value=0.999), st.floats(min_value=1000.001)))
def test_any_value_out_of_range_is_refused(value):
    with pytest.raises(ParamError):
        Params.defaults().with_values({"WP_RADIUS": value})


def test_scenario_mission_and_params_table_set_values(write_scenario):
    scenario = load_scenario(write_scenario(SCENARIO.format(params="[params]\nHDG_P = 4.0\n")))
    params = params_for_vessel(scenario, overrides={"HDG_D": 9.0})
    assert params["CRUISE_SPEED"] == pytest.approx(12.0 * KNOT_MPS)
    assert params["WP_RADIUS"] == 30.0
    assert params["HDG_P"] == 4.0 and params["HDG_D"] == 9.0


@pytest.mark.parametrize("table, key", [
    ("[params]\nHDG_P = -1.0\n", "params.HDG_P"),
    ("[params]\nBOGUS = 1.0\n", "params.BOGUS"),
])
def test_scenario_params_are_validated(write_scenario, table, key):
    scenario = load_scenario(write_scenario(SCENARIO.format(params=table)))
    with pytest.raises(ScenarioError, match=key):
        params_for_vessel(scenario)


def test_state_dir_round_trip_and_atomic_replace(tmp_path):
    state = StateDir(path=tmp_path / "vessel-1")
    assert state.load_params() == {} and state.load_mission() is None
    state.save_params({"HDG_P": 2.5})
    state.save_params({"HDG_P": 3.5, "WP_RADIUS": 20.0})
    assert state.load_params() == {"HDG_P": 3.5, "WP_RADIUS": 20.0}
    state.save_mission([{"seq": 0}])
    assert state.load_mission() == [{"seq": 0}]
    assert sorted(p.name for p in state.path.iterdir()) == ["mission.json", "params.json"]  # no temp left


def test_damaged_state_files_are_reported(tmp_path):
    state = StateDir(path=tmp_path)
    state.params_path.write_text("{not json")
    with pytest.raises(StateFileError, match="params.json"):
        state.load_params()
    atomic_write_json(state.mission_path, {"version": 99, "items": []})
    with pytest.raises(StateFileError, match="mission.json"):
        state.load_mission()
    assert json.loads(state.mission_path.read_text())["version"] == 99


def test_every_spec_is_reachable_by_name():
    assert set(PARAM_SPECS) == {p.name for p in PARAM_TABLE}
