"""The scenario file format: good files load, every kind of bad key or value is refused by name."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import pytest
import yaml

from robot.geometry import Pose2D
from robot.runtime.config import BoxObstacle, CircleObstacle, RuntimeConfig
from robot.scenario.scenario import load_scenario, parse_scenario

GOOD = {
    "name": "door_challenge",
    "map": "map.yaml",
    "sensor": "laser",
    "start": {"x": 1.0, "y": 2.0, "yaw": 0.0},
    "initial_estimate": {"x": 1.1, "y": 2.0, "yaw": 0.0, "sigma_xy": 0.05, "sigma_yaw": 0.05},
    "goals": [{"x": 6.0, "y": 4.5, "yaw": 1.57, "xy_tolerance": 0.05, "yaw_tolerance": 0.035},
              {"station": "bay_1", "docking": True}],
    "obstacles": [{"type": "box", "x": 4.0, "y": 3.0, "yaw": 0.3, "length": 0.6, "width": 0.4},
                  {"type": "circle", "x": 5.0, "y": 2.0, "radius": 0.25}],
    "time_limit_s": 180,
}


@pytest.fixture
def tmp_map(tmp_path: Path) -> Path:
    (tmp_path / "map.yaml").write_text("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    return tmp_path


def test_good_scenario_loads_with_relative_map(tmp_map: Path):
    f = tmp_map / "sub" / "s.yaml"
    f.parent.mkdir()
    doc = dict(GOOD, map="../map.yaml")
    f.write_text(yaml.safe_dump(doc))
    s = load_scenario(f)
    assert s.map_path == (tmp_map / "map.yaml").resolve()
    assert s.start.pose == Pose2D(1.0, 2.0, 0.0)
    assert s.initial_estimate.pose.pose == Pose2D(1.1, 2.0, 0.0)
    assert s.initial_estimate.sigma_xy == 0.05
    assert len(s.goals) == 2 and s.goals[1].target.station == "bay_1" and s.goals[1].docking
    assert s.goals[1].xy_tolerance == 0.05
    assert s.obstacles == (BoxObstacle(4.0, 3.0, 0.6, 0.4, 0.3), CircleObstacle(5.0, 2.0, 0.25))
    assert s.time_limit_s == 180.0


def test_defaults(tmp_map: Path):
    doc = {k: GOOD[k] for k in ("name", "map", "start", "goals")}
    s = parse_scenario(doc, tmp_map)
    assert s.sensor == "laser" and s.obstacles == () and s.initial_estimate.pose is None
    assert s.initial_estimate.sigma_xy == 0.0


def _mutate(path: list, value, delete: bool = False) -> dict:
    doc = copy.deepcopy(GOOD)
    node = doc
    for p in path[:-1]:
        node = node[p]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


@pytest.mark.parametrize(("path", "value", "delete", "needle"), [
    (["colour"], "red", False, "'colour'"),
    (["start", "z"], 1.0, False, "'z'"),
    (["goals", 0, "tolerance"], 0.1, False, "'tolerance'"),
    (["obstacles", 0, "height"], 1.0, False, "'height'"),
    (["initial_estimate", "sigma"], 0.1, False, "'sigma'"),
    (["goals"], None, True, "'goals'"),
    (["start", "x"], None, True, "'x'"),
    (["sensor"], "sonar", False, "sensor"),
    (["start", "x"], "one", False, "start.x"),
    (["start", "yaw"], float("nan"), False, "start.yaw"),
    (["goals"], [], False, "goals"),
    (["goals", 0, "xy_tolerance"], -0.1, False, "xy_tolerance"),
    (["goals", 1, "docking"], "yes", False, "docking"),
    (["obstacles", 1, "radius"], 0.0, False, "radius"),
    (["obstacles", 0, "type"], "cone", False, "type"),
    (["obstacles", 0, "length"], True, False, "length"),
    (["time_limit_s"], -5, False, "time_limit_s"),
    (["initial_estimate", "sigma_xy"], -0.01, False, "sigma_xy"),
    (["map"], "missing.yaml", False, "map"),
])
def test_bad_scenarios_are_refused_by_name(tmp_map: Path, path, value, delete, needle):
    with pytest.raises(ValueError, match=needle.replace(".", r"\.").replace("[", r"\[")):
        parse_scenario(_mutate(path, value, delete), tmp_map)


def test_not_a_mapping_and_bad_yaml(tmp_path: Path):
    with pytest.raises(ValueError, match="mapping"):
        parse_scenario([1, 2], tmp_path)
    f = tmp_path / "bad.yaml"
    f.write_text("name: [unclosed\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_scenario(f)
    with pytest.raises(ValueError, match="not found"):
        load_scenario(tmp_path / "nope.yaml")


def test_runtime_config_validates_and_pickles():
    cfg = RuntimeConfig("maps/x.yaml", obstacles=(BoxObstacle(1, 2, 0.5, 0.5),), start_pose=Pose2D(1, 2, 3))
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert cfg.resolved_backend == "can" and cfg.with_(sim_speed=None).resolved_backend == "direct"
    for bad in ({"backend": "ethercat"}, {"sensor": "sonar"}, {"sim_speed": 0.0}, {"control_rate_hz": -1},
                {"sim": False, "backend": "direct"}, {"obstacles": ("box",)}):
        with pytest.raises(ValueError):
            RuntimeConfig("maps/x.yaml", **bad)
