"""A real scenario run end to end (whole stack, fast sim), judged by ground truth; and the CLI."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
import yaml

from robot.scenario.cli import main_run
from robot.scenario.runner import run_trial
from robot.scenario.scenario import load_scenario

MAPS = Path(__file__).resolve().parents[1] / "maps"


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory) -> Path:
    """Tracked room: 2 m out along the north lane, turning to face north-east at the end."""
    d = tmp_path_factory.mktemp("scen")
    f = d / "short.yaml"
    f.write_text(yaml.safe_dump({
        "name": "short", "map": str(MAPS / "test_room.yaml"), "sensor": "laser",
        "start": {"station": "start"}, "initial_estimate": {"sigma_xy": 0.02, "sigma_yaw": 0.02},
        "goals": [{"x": 2.0, "y": 0.6, "yaw": 0.5, "xy_tolerance": 0.05, "yaw_tolerance": 0.035}],
        "time_limit_s": 60}))
    return f


@pytest.mark.slow
def test_short_run_reaches_the_goal_by_ground_truth(short_scenario):
    sc = load_scenario(short_scenario)
    rec = run_trial(sc, planner="lattice", controller="rpp", seed=1)
    r = rec.result
    assert r.outcome == "succeeded", r.reason
    # the claims are the truth's: the recorded true end pose is within the goal tolerance
    end = rec.truth[-1]
    goal = rec.goals[0]
    assert math.hypot(end[0] - goal.x, end[1] - goal.y) == pytest.approx(r.final_error_xy_m, abs=1e-3)
    assert r.final_error_xy_m <= 0.05 and r.final_error_yaw_rad <= 0.035
    assert 0.0 < r.localization_rmse_m < 0.05
    assert r.path_length_m > 2.0  # at least the straight-line distance
    assert 2.0 / 0.5 < r.duration_s < 60.0  # no faster than the cruise speed allows
    assert len(r.plan_time_ms) >= 1 and all(t > 0 for t in r.plan_time_ms)
    assert 0.0 < r.cpu_time_s <= r.wall_time_s * (os.cpu_count() or 1) + 0.05  # this process's only
    assert len(rec.truth) == len(rec.estimate) == len(rec.times)


@pytest.mark.slow
def test_time_limit_gives_timeout_and_cli_prints_json(short_scenario, tmp_path, capsys):
    doc = yaml.safe_load(short_scenario.read_text())
    doc["time_limit_s"] = 2.0
    f = tmp_path / "tight.yaml"
    f.write_text(yaml.safe_dump(doc))
    assert main_run([str(f), "--planner", "lattice", "--controller", "rpp", "--trials", "2", "--seed", "5",
                     "--json", "--plot", str(tmp_path / "pics")]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [d["seed"] for d in lines] == [5, 6]
    for d in lines:
        assert d["outcome"] == "timeout"
        for key in ("final_error_xy_m", "final_error_yaw_rad", "localization_rmse_m", "path_length_m",
                    "duration_s", "plan_time_ms", "reversals", "seed"):
            assert key in d
        assert 2.0 <= d["duration_s"] < 2.2
    assert len(list((tmp_path / "pics").glob("*.png"))) == 2


def test_cli_refuses_bad_files(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\nmap: nowhere.yaml\nstart: {x: 0, y: 0}\ngoals: [{x: 1, y: 1}]\n")
    assert main_run([str(f)]) == 2
    assert "map" in capsys.readouterr().err
