"""Initial pose refinement by scan matching (robot.nav.pose_refine) and its use by the stack.

Scans come from the simulator's laser (noise on) at the TRUE pose on the shipped maps; the
refined pose is judged against that truth, never against the robot's belief.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle
from robot.mapfile import load_map
from robot.nav.pose_refine import PoseRefiner
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.stack import RobotStack
from robot.sim.sensors import SimLaser
from robot.sim.world import World

MAPS = Path(__file__).resolve().parents[1] / "maps"


@pytest.fixture(scope="module")
def floor():
    bundle = load_map(MAPS / "institute_floor.yaml")
    return bundle, SimLaser(World(bundle.grid), rng=np.random.default_rng(5)), PoseRefiner(bundle.grid)


def _errors(p: Pose2D, truth: Pose2D) -> tuple[float, float]:
    return math.hypot(p.x - truth.x, p.y - truth.y), math.degrees(abs(wrap_angle(p.yaw - truth.yaw)))


@pytest.mark.parametrize("station", ["start", "corridor_west", "lab_center", "room_b"])
def test_a_pose_1m_and_30deg_off_is_refined_within_5cm_and_1deg(floor, station):
    bundle, laser, refiner = floor
    truth = bundle.stations[station]
    for k, bearing in enumerate((0.3, 2.2, 4.0)):  # three directions, both yaw signs
        prior = Pose2D(truth.x + math.cos(bearing), truth.y + math.sin(bearing),
                       truth.yaw + (-1) ** k * math.radians(30.0))
        r = refiner.refine(laser.scan(truth, 0.0), prior)
        dxy, dyaw = _errors(r.pose, truth)
        assert r.ok, r.reason
        assert dxy < 0.05 and dyaw < 1.0, (station, prior, r)
        assert r.score > 0.9 and r.prior_score < 0.5  # the prior did not fit; the match does


def test_a_pose_where_the_scan_fits_nowhere_is_refused(floor):
    bundle, laser, refiner = floor
    truth = bundle.stations["room_b"]
    scan = laser.scan(truth, 0.0)
    for prior in (bundle.stations["corridor_west"], Pose2D(8.0, 0.2, 0.0)):  # a far corridor; a wall
        r = refiner.refine(scan, prior)
        assert not r.ok and r.pose == prior
        assert "nowhere" in r.reason or "no free place" in r.reason, r.reason
        assert r.score < refiner.config.min_score


def test_the_stack_refines_a_rough_initial_pose_before_it_drives():
    """SetInitialPose 1 m / 30 deg off at the service station's start: after the first scans the
    estimate is within 5 cm / 1 deg of truth, and a goal sent with the pose drives there."""
    cfg = RuntimeConfig(str(MAPS / "service_station.yaml"), sim=True, sim_speed=None, seed=3,
                        backend="direct")
    stack = RobotStack(cfg)
    try:
        truth = stack.sim_truth()
        rough = Pose2D(truth.x - 0.6, truth.y + 0.8, truth.yaw - math.radians(30.0))
        stack.handle(ri.SetInitialPose(rough, np.diag([0.5**2, 0.5**2, 0.5**2])))
        goal = Pose2D(truth.x + 1.5, truth.y, truth.yaw)
        stack.handle(ri.NavigateTo(goal, 0.1, 0.1))
        stack.tick()
        stack.tick()
        s = stack.state()
        dxy, dyaw = _errors(s.pose, s.sim_truth)
        assert stack.last_refinement is not None and stack.last_refinement.ok
        assert dxy < 0.05 and dyaw < 1.0, (s.pose, s.sim_truth)
        for _ in range(round(40 * cfg.control_rate_hz)):
            stack.tick()
            assert stack.nav_state not in ("aborted", "canceled"), stack.nav_reason
            if stack.nav_state == "succeeded":
                break
        assert stack.nav_state == "succeeded"
        assert stack.sim_truth().distance_to(goal) < 0.1  # by ground truth
    finally:
        stack.close()


def test_a_scan_that_sees_nothing_keeps_the_pose_given(floor):
    """Nothing in range (a depth camera facing an open hall): no evidence either way, no error."""
    bundle, laser, refiner = floor
    truth = bundle.stations["lab_center"]
    scan = laser.scan(truth, 0.0)
    blind = type(scan)(scan.stamp, scan.angle_min, scan.angle_increment, np.full(len(scan.ranges), 8.0),
                       scan.range_min, scan.range_max, scan.sensor_pose)
    r = refiner.refine(blind, truth)
    assert r.ok and r.pose == truth and not r.unique and r.beams == 0
