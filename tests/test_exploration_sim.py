"""End to end: the whole stack explores a small room from scratch, judged by the simulator's truth.

The room (5 m x 3.2 m, a box in it) is written here; the robot starts in it knowing nothing,
explores until no reachable frontier is left, saves the map, and the map is scored against the
true room. Full runs on the institute floor and the service station are ``forklift sim explore``
and ``benchmarks/bench_explore.py``, not tests.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from robot.mapfile import MapBundle, load_map, save_map
from robot.scenario.explore import run_exploration
from robot.scenario.scenario import load_scenario

pytestmark = pytest.mark.integration


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    d = tmp_path_factory.mktemp("explore_room")
    grid = OccupancyGrid.empty(6.0, 4.2, 0.05, value=UNKNOWN, origin=Pose2D(-0.5, -0.5))
    grid.fill_polygon(_rect(-0.15, -0.15, 5.15, 3.35), OCCUPIED)
    grid.fill_polygon(_rect(0.0, 0.0, 5.0, 3.2), FREE)
    grid.fill_polygon(_rect(3.3, 0.0, 3.9, 1.0), OCCUPIED)  # a cabinet on the south wall: a shadow behind it
    start = Pose2D(1.4, 1.9, 0.0)
    save_map(MapBundle(grid, stations={"start": start}, name="room"), d / "room.yaml")
    (d / "explore_room.yaml").write_text(yaml.safe_dump({
        "name": "explore_room", "map": "room.yaml", "start": {"station": "start"},
        "goals": [{"station": "start"}]}))
    scenario = load_scenario(d / "explore_room.yaml")
    return run_exploration(scenario, time_limit_s=240.0, seed=1, backend="direct", out_dir=d / "built"), d


@pytest.mark.slow
def test_small_room_is_explored_completely_without_touching_anything(explored):
    rec, d = explored
    r = rec.result
    assert r.collisions == 0 and r.outcome == "complete", (r.outcome, r.reason)
    # The map marks the cell a wall return falls in: with the range noise half the returns off a
    # wall's face land in the last free cell, so about one cell along every wall (5 % of this
    # small room's 15 m2) is occupied in the map; the big floors lose about 1 % that way.
    assert r.coverage >= 0.92, r
    assert r.coverage_in_frame >= 0.92, r
    assert r.occupied_f1 >= 0.9, r
    assert r.ate_rmse_m < 0.05
    assert r.goals >= 2, "it had to move to see behind itself and the cabinet"
    built = load_map(d / "built" / "map.yaml").grid
    # behind the cabinet (never visible from the start) is free in the map built
    assert built.value_at(3.6, 1.6) == FREE
    # the true path never left the room's free space (the truth raster is checked by the
    # simulator's collision test every step; this checks the log as well)
    assert np.all((rec.truth[:, 0] > 0.0) & (rec.truth[:, 0] < 5.0))
    assert np.all((rec.truth[:, 1] > 0.0) & (rec.truth[:, 1] < 3.2))


def test_sim_explore_refuses_bad_input_naming_it(tmp_path, capsys):
    from robot.scenario.cli import main_explore

    assert main_explore([str(tmp_path / "missing.yaml")]) == 2
    assert "scenario file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmap: nowhere.yaml\nstart: {x: 0, y: 0}\ngoals: [{x: 1, y: 0}]\n")
    assert main_explore([str(bad)]) == 2
    assert "map: file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main_explore([str(bad), "--time-limit", "-5"])
    assert exc.value.code == 2
    assert "must be a positive number" in capsys.readouterr().err


def test_exploration_commands_refusals_and_status(explored):
    """Uses the room of the fixture (the kernels are compiled by then): refused under the e-stop,
    then started, reported in the state, stopped by StopExploration."""
    from dataclasses import replace

    from robot.runtime import interface as ri
    from robot.runtime.stack import RobotStack
    from robot.scenario.runner import make_config

    _, d = explored
    scenario = load_scenario(d / "explore_room.yaml")
    stations = load_map(scenario.map_path).stations
    config = replace(make_config(scenario, planner="lattice", controller="rpp", sensor="laser", seed=0,
                                 stations=stations), initial_estimate=stations["start"])
    stack = RobotStack(config)
    try:
        stack.handle(ri.EStop())
        with pytest.raises(ValueError, match="e-stop is active"):
            stack.handle(ri.StartExploration(command_id=5))
        assert stack.state().mapping.refused == "e-stop is active" and not stack.mapping
        stack.handle(ri.Reset())
        with pytest.raises(ValueError, match="time_limit_s must be a positive number"):
            stack.handle(ri.StartExploration(command_id=6, time_limit_s=-1.0))
        stack.handle(ri.StartExploration(command_id=7, time_limit_s=60.0))
        assert stack.mapping, "exploring implies mapping mode"
        for _ in range(60):  # 3 s: the first goal is chosen and driven
            stack.tick()
        st = stack.state().mapping
        assert st.exploring and st.explore_outcome == "" and st.explore_reason
        assert stack.nav_state in ("planning", "following", "succeeded"), (stack.nav_state, stack.nav_reason)
        with pytest.raises(ValueError, match="already active"):
            stack.handle(ri.StartExploration(command_id=8))
        stack.handle(ri.StopExploration(command_id=9))
        st = stack.state().mapping
        assert not st.exploring and st.explore_outcome == "stopped"
        assert stack.nav_state not in ("planning", "following"), "its goal is cancelled"
        assert stack.mapping, "mapping goes on"
    finally:
        stack.close()


def test_a_robot_map_other_than_the_world_keeps_the_world_true(explored):
    """``sim run --robot-map``: the robot gets the map built, the simulated world stays the true one."""
    from robot.runtime.config import RuntimeConfig
    from robot.runtime.simbuild import build_simulation

    _, d = explored
    built = d / "built" / "map.yaml"
    config = RuntimeConfig(map_yaml=str(built), world_map_yaml=str(d / "room.yaml"), backend="direct",
                           sim_speed=None, start_pose=Pose2D(1.4, 1.9, 0.0))
    handles = build_simulation(config, load_map(built))
    try:
        world = handles.simulator.world.grid
        assert np.array_equal(world.data, load_map(d / "room.yaml").grid.data)
        assert not np.array_equal(world.data.shape, load_map(built).grid.data.shape) or \
            not np.array_equal(world.data, load_map(built).grid.data)
    finally:
        handles.close()


def test_a_built_map_says_where_it_lies_and_sim_run_gives_goals_in_its_frame(explored):
    """``--save-map`` writes the built map's frame in the world; ``sim run --robot-map`` hands the
    robot its goals in that frame (as stations taught on the new map) and judges them in the world."""
    from robot.scenario.runner import robot_map_frame, run_trial

    rec, d = explored
    built = d / "built" / "map.yaml"
    frame = robot_map_frame(built)
    a = rec.result.alignment
    assert (frame.x, frame.y) == pytest.approx((a["dx"], a["dy"]), abs=1e-3)
    assert abs(frame.x) < 0.1 and abs(frame.y) < 0.1 and abs(frame.yaw) < 0.035, "the map starts at the start"
    (d / "to_corner.yaml").write_text(yaml.safe_dump({
        "name": "to_corner", "map": "room.yaml", "start": {"station": "start"},
        "goals": [{"x": 2.6, "y": 2.3, "yaw": 0.0, "xy_tolerance": 0.05, "yaw_tolerance": 0.05}],
        "time_limit_s": 60}))
    trial = run_trial(load_scenario(d / "to_corner.yaml"), seed=2, robot_map=built)
    assert trial.result.outcome == "succeeded", trial.result.reason
    bad = d / "bad"
    bad.mkdir()
    (bad / "map.world_frame.yaml").write_text("x: 1\n")
    with pytest.raises(ValueError, match="x, y, yaw"):
        robot_map_frame(bad / "map.yaml")
