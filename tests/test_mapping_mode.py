"""The stack's mapping mode on the simulated forklift: a short teleop drive maps a room, judged
against the simulator's true world and truth pose (never the robot's estimate); navigation while
mapping; the map saved all-or-nothing and localized on without a restart; every refusal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from slam_support import ROOM_DRIVE, ROOM_START, mapping_room, wall_distances

from robot.geometry import Pose2D
from robot.grid import FREE, OccupancyGrid
from robot.mapfile import load_map
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.stack import RobotStack

pytestmark = pytest.mark.integration

START = ROOM_START
DRIVE = ROOM_DRIVE


def ticks(stack: RobotStack, seconds: float, teleop: tuple[float, float] | None = None,
          worst: list[float] | None = None, grids: list[OccupancyGrid] | None = None) -> None:
    """Run ``seconds`` of robot time, teleoperated; the pose errors against truth and the growing
    maps the states carried go into ``worst`` and ``grids``."""
    for _ in range(round(seconds * stack.config.control_rate_hz)):
        if teleop is not None:
            stack.handle(ri.Teleop(*teleop, deadman_s=0.3))
        stack.tick()
        if worst is not None:
            s = stack.state()
            worst.append(s.pose.distance_to(s.sim_truth))
            if grids is not None and s.mapping_grid is not None:
                grids.append(s.mapping_grid)


def navigate(stack: RobotStack, goal: Pose2D, limit_s: float = 60.0) -> ri.RobotState:
    stack.handle(ri.NavigateTo(goal, command_id=5))
    for _ in range(round(limit_s * stack.config.control_rate_hz)):
        stack.tick()
        if stack.nav_state in ("succeeded", "aborted"):
            break
    return stack.state()


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    return mapping_room(tmp_path_factory.mktemp("room"))


@pytest.fixture(scope="module")
def mapped(room, tmp_path_factory):
    """Mapping started, the drive, a navigation while mapping, and the stop; what each showed."""
    out = tmp_path_factory.mktemp("mapped") / "new_map"
    stack = RobotStack(RuntimeConfig(str(room), sim=True, sim_speed=None, seed=1, backend="direct"))
    stack.handle(ri.StartMapping(command_id=7))
    seen: dict = {"start": stack.state()}
    errors: list[float] = []
    grids: list[OccupancyGrid] = []
    for teleop, seconds in DRIVE:
        ticks(stack, seconds, teleop, errors, grids)
    seen.update(errors=errors, grids=grids, driven=stack.state(), collided=stack.sim_collision())
    seen["nav_mapping"] = navigate(stack, Pose2D(3.0, 2.0, 0.0))
    # refused while mapping: another map, a second start, a stop into nowhere
    for cmd in (ri.SetMap(str(room), command_id=9), ri.StartMapping(command_id=10)):
        with pytest.raises(ValueError) as exc:
            stack.handle(cmd)
        seen.setdefault("refusals", []).append(str(exc.value))
    stack.handle(ri.StopMapping(command_id=11, out_dir=str(out)))
    seen["stopped"] = stack.state()
    seen["nav_after"] = navigate(stack, START)
    yield stack, seen, out
    stack.close()


def test_the_drive_is_localized_by_the_growing_map_against_truth(mapped):
    _, seen, _ = mapped
    start = seen["start"]
    assert start.mapping.active and start.mapping.command_id == 7 and start.localized
    assert max(seen["errors"]) < 0.05, "the pose while mapping stays within 5 cm of the truth"
    assert not seen["collided"]
    d = seen["driven"].mapping
    assert d.nodes >= 20 and d.scans > 10 * d.nodes  # the 25 Hz laser, the motion filter's nodes
    # the growing map went out about once a (robot) second, each bigger or as big
    grids = seen["grids"]
    assert 15 <= len(grids) <= 30
    areas = [int(np.count_nonzero(g.data == FREE)) for g in grids]
    assert areas[-1] > 2 * areas[0] and d.free_area_m2 > 40.0


def test_navigation_while_mapping_reaches_known_free_space_in_truth(mapped):
    _, seen, _ = mapped
    s = seen["nav_mapping"]
    assert s.nav_state == "succeeded", s.nav_reason
    assert s.sim_truth.distance_to(Pose2D(3.0, 2.0, 0.0)) < 0.10


def test_the_saved_map_matches_the_true_room(mapped, room):
    _, seen, out = mapped
    st = seen["stopped"].mapping
    assert not st.active and st.command_id == 11 and st.refused == ""
    assert st.saved_yaml == str(out / "map.yaml")
    files = sorted(p.name for p in out.iterdir())
    assert files == ["map.pgm", "map.stations.yaml", "map.yaml", "trajectory.tsv"]
    built = load_map(out / "map.yaml").grid
    truth = load_map(room).grid
    occ = wall_distances(built, truth)
    assert len(occ) > 300 and np.mean(occ <= 0.05) > 0.95, "walls within one cell of the true walls"
    assert np.mean(wall_distances(built, truth, FREE, into_walls=True) > 0.05) < 0.002
    free_m2 = np.count_nonzero(built.data == FREE) * built.resolution**2
    assert free_m2 > 0.75 * np.count_nonzero(truth.data == FREE) * truth.resolution**2
    lines = (out / "trajectory.tsv").read_text().splitlines()
    assert len(lines) == st.nodes + 1  # a header and one line per mapped scan


def test_after_the_stop_the_robot_runs_localized_on_the_new_map(mapped):
    _, seen, out = mapped
    s = seen["stopped"]
    assert s.map_yaml == str(out / "map.yaml") and s.localized and s.mapping_grid is None
    after = seen["nav_after"]
    assert after.nav_state == "succeeded", after.nav_reason
    assert after.sim_truth.distance_to(START) < 0.10 and after.localization_level == "localized"


def test_refusals_while_mapping(mapped):
    _, seen, _ = mapped
    assert "mapping is active" in seen["refusals"][0]
    assert "already active" in seen["refusals"][1]


def test_stop_without_start_too_few_scans_and_discard(room, tmp_path):
    stack = RobotStack(RuntimeConfig(str(room), sim=True, sim_speed=None, seed=2, backend="direct"))
    try:
        with pytest.raises(ValueError, match="not active"):
            stack.handle(ri.StopMapping(command_id=1, out_dir=str(tmp_path / "a")))
        assert stack.state().mapping.refused == "mapping is not active"
        stack.handle(ri.EStop())
        with pytest.raises(ValueError, match="e-stop"):
            stack.handle(ri.StartMapping(command_id=2))
        stack.handle(ri.Reset())
        stack.handle(ri.StartMapping(command_id=3))
        ticks(stack, 1.0)
        with pytest.raises(ValueError, match="too few scans"):
            stack.handle(ri.StopMapping(command_id=4, out_dir=str(tmp_path / "b")))
        s = stack.state()
        assert s.mapping.active and "too few scans" in s.mapping.refused and s.mapping.command_id == 4
        assert not (tmp_path / "b").exists() and list(tmp_path.iterdir()) == [], "nothing written"
        stack.handle(ri.StopMapping(command_id=5, discard=True))
        s = stack.state()
        assert not s.mapping.active and s.map_yaml == str(room) and s.mapping.saved_yaml == ""
        ticks(stack, 0.5)
        s = stack.state()
        assert s.localized and s.pose.distance_to(s.sim_truth) < 0.05
    finally:
        stack.close()
