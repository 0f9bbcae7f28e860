"""The robot stack in simulation: start-up localized, teleop with deadman, e-stop, limits, commands.

Every claim is checked against the simulator's ground truth (``sim_truth``), not the robot's belief.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, OccupancyGrid
from robot.mapfile import MapBundle, save_map
from robot.runtime import interface as ri
from robot.runtime.config import BoxObstacle, RuntimeConfig
from robot.runtime.stack import RobotStack

START = Pose2D(2.0, 2.0, 0.0)


def make_room(path: Path, width: float = 10.0, height: float = 6.0) -> Path:
    """A walled rectangular room with a ``start`` station, saved as a ROS map."""
    grid = OccupancyGrid.empty(width, height, 0.05)
    grid.data[:4, :] = OCCUPIED
    grid.data[-4:, :] = OCCUPIED
    grid.data[:, :4] = OCCUPIED
    grid.data[:, -4:] = OCCUPIED
    return save_map(MapBundle(grid, {"start": START}, name="room"), path / "room.yaml")


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    return make_room(tmp_path_factory.mktemp("room"))


def make_stack(room: Path, **kw) -> RobotStack:
    kw.setdefault("backend", "direct")
    cfg = RuntimeConfig(str(room), sim=True, sim_speed=None, seed=1, **kw)
    return RobotStack(cfg)


def run(stack: RobotStack, seconds: float, teleop: tuple[float, float] | None = None) -> None:
    for _ in range(round(seconds * stack.config.control_rate_hz)):
        if teleop is not None:
            stack.handle(ri.Teleop(*teleop, deadman_s=0.3))
        stack.tick()


class Recorder:
    """Passes every call on to the real drive train and keeps the wheel commands it was given."""

    def __init__(self, inner):
        self.inner = inner
        self.commands: list[tuple[float, float]] = []

    def command(self, speed, angle):
        self.commands.append((speed, angle))
        self.inner.command(speed, angle)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_starts_localized_at_the_start_station(room):
    stack = make_stack(room)
    s = stack.state()
    assert s.sim_truth == START
    assert s.localized and s.pose.distance_to(START) < 1e-9
    assert s.nav_state == "idle" and not s.estop and s.drives_ok
    run(stack, 1.0)
    s = stack.state()
    assert s.sim_truth.distance_to(START) < 1e-3, "standing still must not move the robot"
    assert s.pose.distance_to(s.sim_truth) < 0.10
    stack.close()


def test_teleop_drives_and_the_deadman_stops_it(room):
    stack = make_stack(room)
    run(stack, 3.0, teleop=(0.4, 0.0))
    moving = stack.state()
    assert moving.v > 0.3
    travelled = moving.sim_truth.x - START.x
    assert 0.7 < travelled < 1.3  # 0.4 m/s for 3 s, minus the acceleration ramp
    assert abs(moving.sim_truth.y - START.y) < 0.05
    assert moving.pose.distance_to(moving.sim_truth) < 0.10  # odometry/AMCL follow the truth
    stack.handle(ri.Teleop(0.4, 0.0, deadman_s=0.3))
    run(stack, 2.0)  # no refresh: the command expires after 0.3 s
    s = stack.state()
    assert abs(s.v) < 0.02
    x_stop = s.sim_truth.x
    run(stack, 1.0)
    assert abs(stack.state().sim_truth.x - x_stop) < 0.005
    assert x_stop - moving.sim_truth.x < 0.4  # stopped soon after the deadman expired
    stack.close()


def test_turning_teleop_rotates_the_robot(room):
    stack = make_stack(room)
    run(stack, 4.0, teleop=(0.0, 0.4))  # pivot about base_link: the wheel swings to 90 deg first
    s = stack.state()
    assert abs(abs(s.steering_rad) - math.pi / 2) < 0.05
    assert s.sim_truth.distance_to(START) < 0.05  # base_link stays put in a pivot
    assert s.sim_truth.yaw > 0.5
    stack.close()


def test_estop_wins_and_reset_releases(room):
    stack = make_stack(room)
    run(stack, 2.0, teleop=(0.5, 0.0))
    assert stack.state().v > 0.3
    stack.handle(ri.EStop())
    with pytest.raises(ValueError, match="e-stop"):
        stack.handle(ri.Teleop(0.5, 0.0))
    run(stack, 0.5)
    s = stack.state()
    assert s.estop and abs(s.v) < 0.01
    x = s.sim_truth.x
    run(stack, 1.0)
    assert abs(stack.state().sim_truth.x - x) < 1e-3
    stack.handle(ri.Reset())
    assert not stack.state().estop
    run(stack, 2.0, teleop=(0.3, 0.0))
    assert stack.state().sim_truth.x > x + 0.2
    stack.close()


def test_nothing_beyond_the_limits_reaches_the_drives(room):
    stack = make_stack(room)
    rec = Recorder(stack.drivetrain)
    stack.drivetrain = rec
    run(stack, 1.0, teleop=(5.0, 0.0))
    run(stack, 1.0, teleop=(-3.0, 4.0))
    run(stack, 1.0, teleop=(0.2, -9.0))
    cmds = np.array(rec.commands)
    assert len(cmds) == 60
    p = stack.params
    assert np.all(np.abs(cmds[:, 0]) <= p.max_speed_mps + 1e-9)
    assert np.all(np.abs(cmds[:, 1]) <= p.steering_limit_rad + 1e-9)
    assert np.abs(cmds[:, 0]).max() == pytest.approx(p.max_speed_mps)
    stack.close()


def test_bad_commands_are_refused_by_name(room):
    stack = make_stack(room)
    with pytest.raises(ValueError, match="finite"):
        stack.handle(ri.Teleop(float("nan"), 0.0))
    with pytest.raises(ValueError, match="deadman"):
        stack.handle(ri.Teleop(0.1, 0.0, deadman_s=0.0))
    with pytest.raises(ValueError, match="lift height"):
        stack.handle(ri.SetLift(1.0))
    with pytest.raises(ValueError, match="finite"):
        stack.handle(ri.SetInitialPose(Pose2D(float("inf"), 0.0, 0.0)))
    with pytest.raises(ValueError, match="3x3"):
        stack.handle(ri.SetInitialPose(Pose2D(1.0, 1.0, 0.0), np.eye(2)))
    with pytest.raises(ValueError, match="unknown command"):
        stack.handle("go")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        stack.handle(ri.SetMap("/nonexistent/map.yaml"))
    stack.close()


def test_lift_and_initial_pose(room):
    stack = make_stack(room)
    stack.handle(ri.SetLift(0.2))
    run(stack, 6.0)
    assert stack.state().lift_height_m == pytest.approx(0.2, abs=0.005)
    stack.handle(ri.SetInitialPose(Pose2D(2.3, 2.1, 0.1)))
    s = stack.state()
    assert s.pose.distance_to(Pose2D(2.3, 2.1)) < 1e-6 and s.localized
    assert s.sim_truth.distance_to(START) < 1e-3  # the belief moved, the robot did not
    stack.close()


def test_the_collision_monitor_stops_teleop_before_an_unknown_obstacle(room):
    box = BoxObstacle(4.5, 2.0, 0.4, 1.0)  # not on the map; its near face at x = 4.3
    stack = make_stack(room, obstacles=(box,))
    run(stack, 8.0, teleop=(0.4, 0.0))
    s = stack.state()
    assert not stack.sim_collision()
    assert abs(s.v) < 0.01  # held, although the operator keeps pushing
    tips = s.sim_truth.x + stack.params.tine_x_m[1]
    assert 0.0 < 4.3 - tips < 0.6
    stack.close()


def test_reversing_blind_into_an_unknown_obstacle_is_a_collision(room):
    """No sensor looks behind the chassis (as on the thesis' robot): the simulator sees the hit."""
    stack = make_stack(room, obstacles=(BoxObstacle(0.6, 2.0, 0.4, 1.0),))
    assert not stack.state().collision
    run(stack, 6.0, teleop=(-0.3, 0.0))
    assert stack.sim_collision()
    assert stack.state().sim_truth.x - 0.85 < 0.8 + 0.05  # the rear reached the box's face
    stack.close()


@pytest.mark.slow
def test_canopen_backend_homes_drives_and_stops_on_estop(room):
    """The default real-time backend, here on a stepped clock: CANopen over the virtual bus."""
    stack = make_stack(room, backend="can")
    s = stack.state()
    assert s.homed and s.drives_ok and not s.errors  # homing on the end switches ran at start-up
    assert s.stamp > 1.0  # ... and took simulated time
    x0 = s.sim_truth.x
    run(stack, 3.0, teleop=(0.4, 0.0))
    s = stack.state()
    assert s.sim_truth.x - x0 > 0.5 and s.v > 0.1
    assert s.pose.distance_to(s.sim_truth) < 0.10
    stack.handle(ri.EStop())
    run(stack, 1.0)
    s = stack.state()
    assert s.estop and abs(s.v) < 0.01
    stack.close()



def test_localized_judged_by_the_heaviest_cluster_not_the_whole_cloud():
    """Random particles injected by augmented MCL widen the cloud but not the robot's uncertainty."""
    from types import SimpleNamespace

    import numpy as np

    from robot.nav.amcl_sampling import best_cluster_estimate, weighted_mean_and_cov
    from robot.nav.localization import judge_localization

    rng = np.random.default_rng(3)
    w = np.full(1000, 1e-3)

    def estimate(cloud):  # the fields the judgement reads, computed as Amcl computes them
        _, cluster_cov, share = best_cluster_estimate(cloud, w, 0.5, np.radians(10))
        return SimpleNamespace(covariance=weighted_mean_and_cov(cloud, w)[1],
                               cluster_covariance=cluster_cov, cluster_weight=share, score=0.95, scored=True)

    tight = np.column_stack([rng.normal(5, 0.02, 950), rng.normal(5, 0.02, 950), rng.normal(0, 0.01, 950)])
    stray = np.column_stack([rng.uniform(0, 10, 50), rng.uniform(0, 10, 50), rng.uniform(-3, 3, 50)])
    tracking = estimate(np.vstack([tight, stray]))
    assert np.sqrt(tracking.covariance[0, 0] + tracking.covariance[1, 1]) > 0.5  # whole cloud: wide
    assert judge_localization(tracking).localized
    lost = estimate(np.column_stack([rng.uniform(0, 10, 1000), rng.uniform(0, 10, 1000),
                                     rng.uniform(-3, 3, 1000)]))
    assert not judge_localization(lost).localized


def test_scans_reach_the_costmap_only_once_the_pose_is_certain(room):
    """A pose 5 cm uncertain would paint ghost walls in front of the real ones (beyond the one
    cell the planners ignore next to mapped walls); a few filter updates on the move settle it."""
    stack = make_stack(room)
    stack.handle(ri.SetInitialPose(START, np.diag([0.05**2, 0.05**2, 0.03**2])))
    assert stack.localized and not stack.pose_settled
    stack.handle(ri.SetInitialPose(START, np.diag([0.01**2, 0.01**2, 0.01**2])))
    assert stack.pose_settled
    stack.handle(ri.SetInitialPose(START, np.diag([0.05**2, 0.05**2, 0.03**2])))
    run(stack, 0.5)  # standing: one filter update
    assert not stack.pose_settled
    run(stack, 3.0, teleop=(0.2, 0.0))  # 0.6 m: an update every 0.1 m
    assert stack.pose_settled and stack.pose.distance_to(stack.sim_truth()) < 0.03
    stack.close()


@pytest.mark.parametrize("believed_radius, max_error", [(0.0625, 0.01), (0.060, 0.06)])
def test_the_robot_believes_its_params_while_the_simulated_world_keeps_the_true_ones(
        room, believed_radius, max_error):
    """A robot configured with the thesis' 0.060 m wheel (true: 0.0625 m) counts 4 % short in
    its odometry; configured right, it does not (and AMCL, fed that odometry, tracks closely)."""
    from robot.params import DEFAULT_PARAMS

    stack = make_stack(room, params=DEFAULT_PARAMS.with_(wheel_radius_m=believed_radius),
                       sim_params=DEFAULT_PARAMS)
    odom0 = stack._odom.pose
    run(stack, 5.0, teleop=(0.5, 0.0))
    truth = stack.sim_truth().distance_to(START)
    counted = stack._odom.pose.distance_to(odom0)
    assert truth > 1.5
    short = 1.0 - counted / truth
    assert short < max_error and (believed_radius == 0.0625 or short > 0.03)
    if believed_radius == 0.0625:
        assert stack.pose.distance_to(stack.sim_truth()) < 0.05
    stack.close()


def test_refused_set_map_keeps_the_old_map_and_answers_with_the_reason(room, tmp_path):
    stack = make_stack(room)
    bundle, navigator = stack.bundle, stack.navigator
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                   "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    with pytest.raises(ValueError, match="map refused"):
        stack.handle(ri.SetMap(str(bad), command_id=7))
    s = stack.state()
    assert s.map_command_id == 7 and "cannot be read" in s.map_refused and s.map_yaml == str(room)
    assert stack.bundle is bundle and stack.navigator is navigator
    other = make_room(tmp_path, width=8.0)
    stack.handle(ri.SetMap(str(other), command_id=8))
    s = stack.state()
    assert (s.map_command_id, s.map_refused, s.map_yaml) == (8, "", str(other))
    assert stack.bundle.grid.width == 160
    stack.close()


def test_robot_that_cannot_load_its_map_at_start_runs_on_the_last_one_with_an_error(room, tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                      "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    stack = make_stack(broken, fallback_map_yaml=str(room))
    s = stack.state()
    assert s.map_yaml == str(room)
    errors = {e.code: e.message for e in s.errors}
    assert "map_fallback" in errors and str(broken) in errors["map_fallback"]
    stack.close()
    with pytest.raises(ValueError, match="cannot be read"):  # no fallback named: the start fails as before
        make_stack(broken)
