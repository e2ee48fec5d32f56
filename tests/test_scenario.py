"""Scenario files: typed configuration, and one line naming file, key and problem for every
mistake a user can make (issue 2, item 2)."""

from __future__ import annotations

import math
import string
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from autopilot.scenario import ScenarioError, load_scenario
from autopilot.units import KNOT_MPS

BASE = """\
name = "unit"

[world]
origin = { lat_deg = 30.0, lon_deg = 122.0 }
$world_extra

$obstacles

[sensing]
range_m = 200.0

[formation]
wing_angle_deg = 60.0
spacing_m = 200.0
$formation_extra

[[vessels]]
sysid = 1
role = "leader"
xy_m = $leader_xy
speed_kn = 15.0
course_deg = 45.0

[[vessels]]
sysid = $second_sysid
xy_m = [-200.0, -800.0]

[[vessels]]
sysid = 3
xy_m = [-1200.0, -900.0]

[mission]
waypoints_xy_m = $waypoints
cruise_speed_kn = 15.0
$mission_extra
"""

DEFAULTS = dict(
    world_extra="", obstacles='[[obstacles]]\nxy_m = [400.0, 800.0]\ncollision_radius_m = 50.0',
    formation_extra="listens_to = { 2 = [1], 3 = [1, 2] }", leader_xy="[0.0, 0.0]", second_sysid="2",
    waypoints="[[5000.0, 5000.0]]", mission_extra="",
)


def scenario_text(**overrides: str) -> str:
    return string.Template(BASE).substitute({**DEFAULTS, **overrides})


@pytest.fixture
def island_chart(tmp_path: Path) -> Path:
    """A 100 x 100 px chart; at 20 m per px from (-1500, -1500) m its black island covers
    x and y -700..-300 m."""
    img = np.full((100, 100), 255, dtype=np.uint8)
    img[100 - 60:100 - 40, 40:60] = 0  # image row 0 is north
    path = tmp_path / "island.png"
    Image.fromarray(img).save(path)
    return path


CHARTED = dict(world_extra='chart = "island.png"\nchart_cell_m = 20.0\nchart_origin_xy_m = [-1500.0, -1500.0]',
               obstacles="", waypoints="[[400.0, 400.0]]")


def load_text(write_scenario, **overrides: str):
    return load_scenario(write_scenario(scenario_text(**overrides)))


def test_good_scenario_is_typed_in_si(write_scenario):
    s = load_text(write_scenario)
    assert s.name == "unit"
    assert s.leader.sysid == 1 and s.leader.speed_mps == pytest.approx(15.0 * 0.514444, rel=1e-4)
    assert s.leader.course_rad == pytest.approx(math.pi / 4)
    assert [v.sysid for v in s.followers] == [2, 3]
    assert s.formation.listens_to == {2: (1,), 3: (1, 2)}
    assert s.obstacles[0].xy_m == (400.0, 800.0) and s.obstacles[0].index == 1
    assert s.mission.cruise_speed_mps == pytest.approx(15.0 * KNOT_MPS)
    assert s.mission.planner == "fms"
    # no chart file: an open-water chart covering everything named, with margin
    assert not s.chart.land.any() and s.chart.contains((5000.0, 5000.0)) and s.chart.contains((-1200.0, -900.0))


def test_config_is_immutable(write_scenario):
    s = load_text(write_scenario)
    with pytest.raises(AttributeError):
        s.leader.sysid = 7  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.chart.land[0, 0] = True


def test_default_graph_is_everyone_listens_to_leader(write_scenario):
    s = load_text(write_scenario, formation_extra="")
    assert s.formation.listens_to == {2: (1,), 3: (1,)}


def test_chart_loads_black_as_land(write_scenario, island_chart):
    s = load_text(write_scenario, **CHARTED)
    assert s.chart.shape == (100, 100)
    assert s.chart.is_land((-500.0, -500.0)) and s.chart.is_land((-690.0, -310.0))
    assert not s.chart.is_land((-710.0, -500.0)) and not s.chart.is_land((0.0, 0.0))
    assert s.chart.latlon_of((0.0, 0.0)) == pytest.approx((30.0, 122.0))


def _one_line_error(write_scenario, **overrides: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_text(write_scenario, **overrides)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(str(info.value.path))
    return info.value


@pytest.mark.parametrize("overrides, key, words", [
    (dict(mission_extra="speed_limit_kn = 3.0"), "mission.speed_limit_kn", "unknown key"),
    (dict(world_extra="chart_cell = 5.0"), "world.chart_cell", "unknown key"),
    (dict(mission_extra='acceptance_radius_m = "big"'), "mission.acceptance_radius_m", "must be a number"),
    (dict(mission_extra='acceptance_radius_m = -5.0'), "mission.acceptance_radius_m", "must be > 0"),
    (dict(leader_xy='[0.0, true]'), "vessels[0].xy_m", "must be a number"),
    (dict(leader_xy='"origin"'), "vessels[0].xy_m", "two numbers"),
    (dict(leader_xy="[1.0, 2.0, 3.0]"), "vessels[0].xy_m", "two numbers"),
    (dict(mission_extra='planner = "astar"'), "mission.planner", "must be one of"),
    (dict(second_sysid="1"), "vessels[1].sysid", "already used"),
    (dict(second_sysid="300"), "vessels[1].sysid", "must be in"),
    (dict(formation_extra="listens_to = { 2 = [1], 3 = [9] }"), "formation.listens_to.3", "not a vessel"),
    (dict(formation_extra="listens_to = { 2 = [1], 9 = [1] }"), "formation.listens_to.9", "no vessel with sysid 9"),
    (dict(formation_extra="listens_to = { 2 = [3], 3 = [2] }"), "formation.listens_to.2", "no path to the leader"),
    (dict(formation_extra="listens_to = { 2 = [1] }"), "formation.listens_to", "follower 3 listens to nobody"),
    (dict(formation_extra="listens_to = { 1 = [2], 2 = [1], 3 = [1] }"), "formation.listens_to.1", "leader"),
    (dict(formation_extra="listens_to = { 2 = [2], 3 = [1] }"), "formation.listens_to.2", "itself"),
    (dict(waypoints="[]"), "mission.waypoints_xy_m", "non-empty"),
    (dict(world_extra='chart = "nowhere.png"'), "world.chart", "does not exist"),
])
def test_each_mistake_is_one_line_naming_the_key(write_scenario, overrides, key, words):
    err = _one_line_error(write_scenario, **overrides)
    assert err.key.startswith(key), err
    assert words in str(err)


def test_missing_leader(write_scenario):
    text = scenario_text().replace('role = "leader"', 'role = "follower"')
    with pytest.raises(ScenarioError, match=r"vessels: no vessel has role = \"leader\""):
        load_scenario(write_scenario(text))


def test_two_leaders(write_scenario):
    text = scenario_text().replace("sysid = 3\n", 'sysid = 3\nrole = "leader"\n')
    with pytest.raises(ScenarioError, match=r"vessels\[2\]\.role: a second leader"):
        load_scenario(write_scenario(text))


def test_missing_section(write_scenario):
    text = scenario_text().split("[mission]")[0]
    with pytest.raises(ScenarioError, match="mission: is required"):
        load_scenario(write_scenario(text))


def test_not_toml(write_scenario):
    with pytest.raises(ScenarioError, match="is not valid TOML"):
        load_scenario(write_scenario("name = \n[world"))


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="file not found"):
        load_scenario(tmp_path / "nothing.toml")


def test_chart_that_is_not_an_image(write_scenario, tmp_path):
    (tmp_path / "fake.png").write_text("this is not a PNG")
    err = _one_line_error(write_scenario, world_extra='chart = "fake.png"')
    assert err.key == "world.chart" and "not a readable image" in str(err)


@pytest.mark.parametrize("overrides, key, words", [
    (dict(leader_xy="[-500.0, -500.0]"), "vessels[0].xy_m", "on land"),
    (dict(leader_xy="[5000.0, 0.0]"), "vessels[0].xy_m", "off the chart"),
    (dict(waypoints="[[400.0, 400.0], [-400.0, -600.0]]"), "mission.waypoints_xy_m[1]", "on land"),
    (dict(waypoints="[[400.0, -2000.0]]"), "mission.waypoints_xy_m[0]", "off the chart"),
])
def test_start_or_waypoint_on_land_or_off_chart(write_scenario, island_chart, overrides, key, words):
    err = _one_line_error(write_scenario, **{**CHARTED, **overrides})
    assert err.key == key and words in str(err)


# ------------------------------------------------------------------------------------------------
# The [radio] table (issue 12)
# ------------------------------------------------------------------------------------------------
def test_no_radio_table_is_the_ideal_link(write_scenario):
    assert load_text(write_scenario).radio is None


def test_radio_table_is_typed_with_defaults(write_scenario):
    from autopilot.scenario import RadioSpec

    s = load_text(write_scenario, mission_extra="[radio]\nloss = 0.3\nlatency_s = 0.5\njitter_s = 0.2\n"
                                                "burst_mean_s = 2.0\nrange_m = 5000.0\nseed = 7")
    assert s.radio == RadioSpec(loss=0.3, latency_s=0.5, jitter_s=0.2, burst_mean_s=2.0, range_m=5000.0, seed=7)
    assert s.radio.burst_interval_s == 30.0 and s.radio.bandwidth_bps == math.inf and s.radio.queue_bytes is None
    empty = load_text(write_scenario, mission_extra="[radio]").radio
    assert empty == RadioSpec() and empty.range_m == math.inf
    bw = load_text(write_scenario, mission_extra="[radio]\nbandwidth_bps = 9600").radio
    assert bw.queue_capacity_bytes == 1200.0  # one second of bandwidth


@pytest.mark.parametrize("radio, key, words", [
    ("los = 0.1", "radio.los", "unknown key"),
    ("loss = 1.0", "radio.loss", "[0, 1)"),
    ("loss = -0.1", "radio.loss", "must be >= 0"),
    ('latency_s = "slow"', "radio.latency_s", "must be a number"),
    ("range_m = 0.0", "radio.range_m", "must be > 0"),
    ("jitter_s = 100.0", "radio.jitter_s", "must be <= 60"),
    ("burst_interval_s = 0.0", "radio.burst_interval_s", "must be > 0"),
    ("bandwidth_bps = 0", "radio.bandwidth_bps", "must be > 0"),
    ("queue_bytes = 100", "radio.queue_bytes", "needs bandwidth_bps"),
    ("queue_bytes = 1.5\nbandwidth_bps = 9600", "radio.queue_bytes", "must be an integer"),
    ("seed = -1", "radio.seed", "must be in"),
])
def test_each_radio_mistake_is_one_line_naming_the_key(write_scenario, radio, key, words):
    err = _one_line_error(write_scenario, mission_extra=f"[radio]\n{radio}")
    assert err.key == key, err
    assert words in str(err)


def test_radio_spec_rejects_bad_values_when_built():
    from autopilot.scenario import RadioSpec

    with pytest.raises(ValueError, match="RadioSpec.loss"):
        RadioSpec(loss=1.0)
    with pytest.raises(ValueError, match="RadioSpec.queue_bytes: needs bandwidth_bps"):
        RadioSpec(queue_bytes=10)
