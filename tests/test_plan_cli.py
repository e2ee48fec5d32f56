"""``fleetpilot plan``: exit statuses 0 / 1 / 2, the --json object, the picture."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import autopilot.cli

REPO = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JSON_KEYS = {"method", "length_m", "min_clearance_m", "plan_time_s", "waypoints"}


def write_chart(path: Path, land_rows_cols: np.ndarray) -> None:
    """A chart PNG, image row 0 north, black = land."""
    Image.fromarray(np.where(land_rows_cols, 0, 255).astype(np.uint8)).save(path)


def scenario_text(*, chart: str, start, goal, planner: str = "fms", extra: str = "") -> str:
    return f"""
        name = "cli-test"

        [world]
        origin = {{ lat_deg = 30.0, lon_deg = 122.0 }}
        chart = "{chart}"
        chart_cell_m = 10.0
        chart_origin_xy_m = [0.0, 0.0]

        [[vessels]]
        sysid = 1
        role = "leader"
        xy_m = [{start[0]}, {start[1]}]
        speed_kn = 15.0

        [mission]
        waypoints_xy_m = [[{goal[0]}, {goal[1]}]]
        planner = "{planner}"
        {extra}
        """


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = autopilot.cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def wall_with_gap(tmp_path: Path) -> Path:
    """A 60 x 60 chart (10 m cells): a land wall across the middle with one gap."""
    land = np.zeros((60, 60), dtype=bool)
    land[25:35, :] = True
    land[25:35, 40:50] = False
    write_chart(tmp_path / "chart.png", land)
    return tmp_path / "chart.png"


def test_plan_json_has_the_contract_keys_and_writes_the_picture(write_scenario, wall_with_gap, tmp_path, capsys):
    path = write_scenario(scenario_text(chart=wall_with_gap.name, start=(55.0, 55.0), goal=(105.0, 545.0),
                                        extra="safety_distance_m = 40.0"))
    out_dir = tmp_path / "out"
    code, out, err = run_cli(["plan", str(path), "--out", str(out_dir), "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    assert JSON_KEYS <= set(report)
    assert report["method"] == "fms" and report["safety_distance_m"] == 40.0
    assert report["waypoints"][0] == [55.0, 55.0] and report["waypoints"][-1] == [105.0, 545.0]
    assert report["length_m"] > np.hypot(50.0, 490.0)  # it has to go round by the gap
    assert report["min_clearance_m"] > 0.0 and report["plan_time_s"] > 0.0
    assert report["compare"]["fmm"]["length_m"] <= report["length_m"]
    picture = Path(report["picture"])
    assert picture == out_dir / "plan.png"
    assert picture.read_bytes()[:8] == PNG_MAGIC
    with Image.open(picture) as im:
        assert im.width >= 1000 and im.height >= 1000
    assert json.loads((out_dir / "plan.json").read_text()) == report


def test_plan_prints_the_picture_path_and_takes_the_method(write_scenario, wall_with_gap, tmp_path, capsys):
    path = write_scenario(scenario_text(chart=wall_with_gap.name, start=(55.0, 55.0), goal=(105.0, 545.0)))
    code, out, err = run_cli(["plan", str(path), "--out", str(tmp_path / "o"), "--method", "fmm"], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    assert lines[-1] == f"picture: {tmp_path / 'o' / 'plan.png'}"
    assert lines[0].startswith("cli-test: FMM route")
    assert json.loads((tmp_path / "o" / "plan.json").read_text())["method"] == "fmm"


def test_plan_no_route_is_exit_1(write_scenario, tmp_path, capsys):
    land = np.zeros((40, 40), dtype=bool)
    land[18:22, :] = True  # a wall right across: nothing connects south to north
    write_chart(tmp_path / "wall.png", land)
    path = write_scenario(scenario_text(chart="wall.png", start=(55.0, 55.0), goal=(305.0, 355.0)))
    for method in ("fms", "fmm"):
        code, out, err = run_cli(["plan", str(path), "--method", method, "--out", str(tmp_path / "o")], capsys)
        assert code == 1
        assert out == ""
        assert "no route" in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "plan.png").exists()


def test_plan_direct_leg_over_land_is_no_route(write_scenario, wall_with_gap, tmp_path, capsys):
    path = write_scenario(scenario_text(chart=wall_with_gap.name, start=(55.0, 55.0), goal=(105.0, 545.0),
                                        planner="direct"))
    code, out, err = run_cli(["plan", str(path), "--out", str(tmp_path / "o")], capsys)
    assert code == 1
    assert "no route" in err and "fms" in err and err.count("\n") == 1


@pytest.mark.parametrize("text, expect", [
    pytest.param(scenario_text(chart="chart.png", start=(55.0, 295.0), goal=(105.0, 545.0)), "land",
                 id="start on land"),
    pytest.param(scenario_text(chart="chart.png", start=(55.0, 55.0), goal=(105.0, 945.0)), "chart",
                 id="goal off the chart"),
    pytest.param(scenario_text(chart="chart.png", start=(55.0, 55.0), goal=(105.0, 545.0), extra="safety_m = 3.0"),
                 "safety_m", id="unknown key"),
    pytest.param(scenario_text(chart="nowhere.png", start=(55.0, 55.0), goal=(105.0, 545.0)), "nowhere.png",
                 id="missing chart"),
])
def test_plan_bad_input_is_exit_2_and_one_line(text, expect, write_scenario, wall_with_gap, tmp_path, capsys):
    path = write_scenario(text)
    code, out, err = run_cli(["plan", str(path), "--out", str(tmp_path / "o")], capsys)
    assert code == 2, err
    assert out == "" and err.count("\n") == 1 and expect in err and "Traceback" not in err


def test_plan_bad_arguments_are_exit_2(write_scenario, wall_with_gap, tmp_path, capsys):
    path = write_scenario(scenario_text(chart=wall_with_gap.name, start=(55.0, 55.0), goal=(105.0, 545.0)))
    (tmp_path / "afile").write_text("x")
    code, _, err = run_cli(["plan", str(path), "--out", str(tmp_path / "afile")], capsys)
    assert code == 2 and "--out" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as info:
        autopilot.cli.main(["plan", str(path), "--method", "astar"])
    assert info.value.code == 2
    code, _, err = run_cli(["plan", str(tmp_path / "missing.toml")], capsys)
    assert code == 2 and "file not found" in err


def test_python_m_autopilot_plan_on_the_island_scenario(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "autopilot", "plan", "missions/paper-fms-route.toml", "--out", str(tmp_path), "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["scenario"] == "paper-fms-route" and report["method"] == "fms"
    assert report["waypoints"][0] == [0.0, 0.0] and report["waypoints"][-1] == [7750.0, 7750.0]
    fmm = report["compare"]["fmm"]
    assert report["min_clearance_m"] >= 2.0 * fmm["min_clearance_m"]
    assert report["length_m"] <= 1.15 * fmm["length_m"]
    assert (tmp_path / "plan.png").read_bytes()[:8] == PNG_MAGIC
