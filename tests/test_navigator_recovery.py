"""The navigator's own manoeuvres: fine positioning, the escape move, straight paths.

The closed-loop check runs the simulator (TRUE pose fed to the controller, error on the TRUE
pose); the rest is geometry against a lethal grid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle, wrap_angles
from robot.grid import OCCUPIED, OccupancyGrid
from robot.kinematics import wheel_to_twist
from robot.nav.collision import FootprintChecker
from robot.nav.controllers import make_controller
from robot.nav.path import PIVOT
from robot.nav.recovery import (
    escape_path,
    fine_positioning_path,
    fine_positioning_paths,
    path_is_free,
    sidestep_path,
    straight_path,
)
from robot.params import DEFAULT_PARAMS
from robot.runtime.clock import SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World


def room() -> OccupancyGrid:
    grid = OccupancyGrid.empty(8.0, 6.0, 0.05, origin=Pose2D(-4.0, -3.0, 0.0))
    for poly in (np.array([[-4, -3], [4, -3], [4, -2.9], [-4, -2.9]]),
                 np.array([[-4, 2.9], [4, 2.9], [4, 3], [-4, 3]]),
                 np.array([[-4, -3], [-3.9, -3], [-3.9, 3], [-4, 3]]),
                 np.array([[3.9, -3], [4, -3], [4, 3], [3.9, 3]])):
        grid.fill_polygon(poly, OCCUPIED)
    return grid


def test_fine_positioning_is_pivot_straight_pivot_and_ends_on_the_goal() -> None:
    pose, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(0.02, 0.06, math.radians(3.0))
    p = fine_positioning_path(pose, goal).poses
    assert np.allclose(p[-1, :3], goal.as_tuple())
    kinds = ["pivot" if d == PIVOT else "drive" for d in p[1:, 3]]
    collapsed = [k for i, k in enumerate(kinds) if i == 0 or k != kinds[i - 1]]
    assert collapsed == ["pivot", "drive", "pivot"]
    # the straight part runs along the heading the first pivot left
    drive = p[1:][p[1:, 3] != PIVOT]
    assert np.ptp(np.unwrap(drive[:, 2])) < 1e-9
    # an error along the heading needs no pivot at all (and reverses when the goal is behind)
    q = fine_positioning_path(pose, Pose2D(-0.04, 0.0, 0.0)).poses
    assert np.all(q[1:, 3] == -1.0)


def lane() -> OccupancyGrid:
    """A 1.0 m lane: room for the 0.62 m chassis, none for a 90 deg pivot of the 1.55 m body."""
    grid = room()
    grid.fill_polygon(np.array([[-4, -3], [4, -3], [4, -0.5], [-4, -0.5]]), OCCUPIED)
    grid.fill_polygon(np.array([[-4, 0.5], [4, 0.5], [4, 3], [-4, 3]]), OCCUPIED)
    return grid


def test_sidestep_ends_on_the_goal_and_swings_only_its_angle() -> None:
    pose, goal = Pose2D(0.0, 0.0, 0.3), Pose2D(0.1, 0.05, 0.32)
    for gear in (1.0, -1.0):
        p = sidestep_path(pose, goal, math.radians(20.0), gear).poses
        assert np.allclose(p[-1, :3], goal.as_tuple())
        assert np.abs(wrap_angles(p[:, 2] - pose.yaw)).max() <= math.radians(20.0) + 1e-9
        driven = p[1:][p[1:, 3] != PIVOT]
        assert driven[0, 3] == gear  # the slanted leg in the gear asked for
    with pytest.raises(ValueError):
        sidestep_path(pose, goal, math.radians(90.0), 1.0)


@pytest.mark.parametrize("kind", ["pivot", "sidestep"])
def test_fine_positioning_closes_a_small_error_in_closed_loop(kind: str) -> None:
    """From 4 cm beside and 3 deg off the goal to within 1 cm and 1 deg (TRUE pose): in the open
    the pivot-straight-pivot manoeuvre; in a 1 m lane, where its 90 deg pivot would hit the walls,
    the first free candidate is a sidestep."""
    grid = room() if kind == "pivot" else lane()
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(0.01, 0.04, math.radians(3.0))
    free = [p for p in fine_positioning_paths(start, goal) if path_is_free(p, grid, DEFAULT_PARAMS)]
    assert free
    path = free[0]
    exact = fine_positioning_path(start, goal)
    is_exact = path.poses.shape == exact.poses.shape and np.allclose(path.poses, exact.poses)
    assert is_exact == (kind == "pivot")
    sim = ForkliftSimulator(World(grid), start_pose=start, laser=False, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    drv = sim.make_direct_drivetrain(clock=clock)
    ctrl = make_controller("rpp")
    ctrl.set_path(path, docking=True)
    while clock.now() < 30.0:
        fb = drv.feedback()
        v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad)
        out = ctrl.compute(sim.ground_truth(), v, w, fb.steering_angle_rad, grid, clock.now())
        if out.at_goal:
            break
        drv.command(out.wheel_speed, out.steering_rad)
        clock.sleep(0.05)
    truth = sim.ground_truth()
    assert out.at_goal
    assert truth.distance_to(goal) < 0.01
    assert abs(wrap_angle(truth.yaw - goal.yaw)) < math.radians(1.0)


def test_escape_moves_away_from_the_wall_it_hugs() -> None:
    """Tail 2 cm from the wall behind: the planner's check calls the start blocked; the escape
    move goes forward to a pose that check accepts, and its sweep is free."""
    grid = room()
    rear = DEFAULT_PARAMS.chassis_x_m[0]
    pose = Pose2D(-2.9 - rear + 0.02, 0.0, 0.0)  # a thick wall whose face is at x = -2.9
    grid.fill_polygon(np.array([[-3.9, -3], [-2.9, -3], [-2.9, 3], [-3.9, 3]]), OCCUPIED)
    margin = 0.5 * grid.resolution + 0.01
    checker = FootprintChecker(grid.occupied_mask(), grid.resolution, grid.origin, DEFAULT_PARAMS,
                               margin_m=margin)
    assert checker.collides(pose.x, pose.y, pose.yaw)
    move = escape_path(pose, grid, DEFAULT_PARAMS, margin)
    assert move is not None
    assert np.all(move.poses[1:, 3] == 1.0)  # forward, away from the wall
    end = move.poses[-1]
    assert not checker.collides(end[0], end[1], end[2])
    assert path_is_free(move, grid, DEFAULT_PARAMS)


@pytest.mark.parametrize("controller", ["rpp", "dwa", "mppi"])
def test_escape_from_inside_the_margin_beside_a_box_and_the_controller_drives_it(controller) -> None:
    """A box the plan did not know, its edge cells overlapping the right tine (as a 5 cm cell
    does when the box is a few cm away): inside the controllers' 2 cm margin and in collision
    for the planners. The escape move
    may not demand the margin at the pose the robot already stands in (it would never exist),
    only that no pose comes closer; each controller then drives it instead of calling it blocked."""
    grid = room()
    grid.fill_polygon(np.array([[0.45, -0.21], [0.75, -0.21], [0.75, -0.6], [0.45, -0.6]]), OCCUPIED)
    pose = Pose2D(0.0, 0.0, 0.0)
    margin = 0.5 * grid.resolution + 0.01
    checker = FootprintChecker(grid.occupied_mask(), grid.resolution, grid.origin, DEFAULT_PARAMS,
                               margin_m=margin)
    assert checker.collides(pose.x, pose.y, pose.yaw)
    assert not path_is_free(straight_path(pose, -0.3), grid, DEFAULT_PARAMS)  # the start is inside 2 cm
    move = escape_path(pose, grid, DEFAULT_PARAMS, margin)
    assert move is not None
    end = move.poses[-1]
    assert not checker.collides(end[0], end[1], end[2])
    ctrl = make_controller(controller)
    ctrl.set_path(move, 0.1, math.radians(45.0))
    out = None
    for k in range(20):  # standing: the wheel may first turn to straight, then it drives back
        out = ctrl.compute(pose, 0.0, 0.0, 0.0, grid, 0.05 * k)
        assert not out.blocked, out.info
        if out.wheel_speed != 0.0:
            break
    assert out is not None and out.wheel_speed < 0.0


def test_escape_gives_up_when_boxed_in() -> None:
    grid = OccupancyGrid.empty(3.0, 3.0, 0.05, value=OCCUPIED, origin=Pose2D(-1.5, -1.5, 0.0))
    assert escape_path(Pose2D(), grid, DEFAULT_PARAMS, 0.035) is None


def test_straight_path_refuses_zero_length() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        straight_path(Pose2D(), 0.0)
    p = straight_path(Pose2D(1.0, 2.0, math.pi / 2), -0.5)
    assert np.allclose(p.poses[-1, :2], [1.0, 1.5]) and np.all(p.poses[1:, 3] == -1.0)
