"""The depth camera (58 deg, blind below 0.7 m): localization that survives an unmapped box, a
collision monitor that remembers what left the view, and an estimate that may not jump unchecked.

Scans come from the simulator's ray caster (robot.sim.sensors) in a world that has obstacles the
map does not; every claim is judged against the true pose the scans were taken from.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle
from robot.mapfile import load_map
from robot.messages import LaserScan, Odometry
from robot.nav.amcl import Amcl, AmclConfig
from robot.nav.collision_monitor import STOP, CollisionMonitor, CollisionMonitorConfig
from robot.nav.localization import judge_localization
from robot.sim.sensors import SimDepthSensor
from robot.sim.world import Box, World, make_hall_grid

ROOT = Path(__file__).resolve().parents[1]
TIGHT = np.diag([0.01**2, 0.01**2, math.radians(0.5) ** 2])


@pytest.fixture(scope="module")
def hall():
    return make_hall_grid()


def _amcl(hall, seed: int = 4, **cfg) -> Amcl:
    return Amcl(hall, config=AmclConfig(min_particles=500, max_particles=1000, **cfg), seed=seed)


def _track(amcl: Amcl, camera: SimDepthSensor, poses: list[Pose2D], t0: float = 0.0) -> list:
    """Feed scans taken at the true ``poses`` with exact odometry (odom frame = map frame here)."""
    out = []
    for k, truth in enumerate(poses):
        t = t0 + 0.1 * k
        est = amcl.update(Odometry(t, truth), camera.scan(truth, t), t)
        out.append((truth, est))
    return out


def test_an_unmapped_box_in_front_of_the_camera_does_not_move_the_estimate():
    # Thesis 6.2.2.2's room: the robot has come round the partition and pivots towards the return
    # lane, where a box the map does not have fills much of the 58 deg view, then sets off. Before
    # the short-reading model, augmented MCL put the estimate 2-4 m away here (a place where the
    # box looks like a wall) and the robot drove on it.
    bundle = load_map(ROOT / "maps" / "test_room.yaml")
    camera = SimDepthSensor(World(bundle.grid, [Box(1.6, -2.1, 0.0, 0.5, 0.8)]), rng=np.random.default_rng(2))
    amcl = Amcl(bundle.grid, seed=2)  # the runtime's settings
    start = Pose2D(2.29, -0.71, math.radians(-80.0))
    amcl.set_initial_pose(start, TIGHT)
    yaws = np.radians(np.concatenate([np.linspace(-80, -135, 40), np.linspace(-135, -100, 20)]))
    poses = [Pose2D(start.x, start.y, float(a)) for a in yaws]
    heading = math.radians(-155.0)
    poses += [Pose2D(start.x + d * math.cos(heading), start.y + d * math.sin(heading), heading)
              for d in np.linspace(0.0, 0.5, 10)]
    rows = _track(amcl, camera, poses)
    errors = [truth.distance_to(est.pose) for truth, est in rows]
    yaw_errors = [abs(wrap_angle(truth.yaw - est.pose.yaw)) for truth, est in rows]
    assert max(errors) <= 0.05
    assert max(yaw_errors) <= math.radians(2.0)
    assert max(est.unexpected_beams for _, est in rows) > 10  # the box's beams were left out
    assert all(not est.jump_pending for _, est in rows)


def test_a_box_seen_then_beside_the_chassis_still_stops_a_pivot(hall):
    # The robot drives 1.6 m east; a box ahead-left is in view at first, and at the end stands beside
    # the left tine, 0.15 m from it: out of the 58 deg view and inside the 0.7 m blind range.
    end = Pose2D(6.0, 2.0, 0.0)
    box = Box(6.35, 2.6, 0.0, 0.4, 0.3)  # x 6.15..6.55, y 2.45..2.75; the left tine ends at y 2.25
    world = World(hall, [box])
    camera = SimDepthSensor(world, rng=np.random.default_rng(2))
    remembering = CollisionMonitor()
    forgetting = CollisionMonitor(config=CollisionMonitorConfig(memory=False))
    seen_at_some_point = False
    scan = None
    for k, x in enumerate(np.linspace(4.4, end.x, 33)):
        pose = Pose2D(float(x), end.y, 0.0)
        scan = camera.scan(pose, 0.05 * k)
        pts = pose.transform_points(scan.points_in_base())
        on_box = (np.abs(pts[:, 0] - box.x) < 0.25) & (np.abs(pts[:, 1] - box.y) < 0.2)
        seen_at_some_point |= bool(on_box.any())
        remembering.observe(scan, pose)
    assert scan is not None and seen_at_some_point
    now = scan.stamp
    here = end.transform_points(scan.points_in_base())
    assert not np.any((np.abs(here[:, 0] - box.x) < 0.3) & (np.abs(here[:, 1] - box.y) < 0.25))  # out of view
    assert world.in_collision(Pose2D(end.x, end.y, 0.5))  # a pivot of 0.5 rad to the left would hit it

    def pivot(monitor: CollisionMonitor) -> tuple[bool, float, str, LaserScan]:
        """Pivot left at 0.3 rad/s as far as the monitor lets (closed loop, a scan every 0.05 s)."""
        yaw, t, action, sc = 0.0, now, "", scan
        for _ in range(60):
            t += 0.05
            pose = Pose2D(end.x, end.y, yaw)
            sc = camera.scan(pose, t)
            monitor.observe(sc, pose)
            _, w, action = monitor.limit(0.0, 0.3, sc, t)
            yaw += w * 0.05
            if world.in_collision(Pose2D(end.x, end.y, yaw)):
                return True, yaw, action, sc
        return False, yaw, action, sc

    hit, _, _, _ = pivot(forgetting)
    assert hit  # the newest scan alone never sees the box: the pivot swings the tine into it
    hit, yaw, action, last = pivot(remembering)
    assert not hit and action == STOP and yaw > 0.02, action.reason  # it turned, then stopped short
    # Turning away from it (clockwise) is still allowed, and so is driving on.
    assert remembering.limit(0.0, -0.3, last, last.stamp).w < 0.0
    assert remembering.limit(0.3, 0.0, last, last.stamp).v > 0.0


def test_a_jump_without_motion_is_held_until_the_scans_confirm_or_reject_it(hall):
    truth = Pose2D(12.0, 2.6, 0.3)
    world = World(hall)
    camera = SimDepthSensor(world, rng=np.random.default_rng(3))
    amcl = _amcl(hall)
    amcl.set_initial_pose(truth, TIGHT)
    _track(amcl, camera, [truth] * 3)
    # A bad filter step: the whole set lands 0.8 m off (as a look-alike win would), standing still.
    amcl.particles = amcl.particles + np.array([0.0, 0.8, 0.0])
    amcl._force_update = True
    est = amcl.update(Odometry(1.0, truth), camera.scan(truth, 1.0), 1.0)
    assert est.jump_pending  # not trusted ...
    assert truth.distance_to(est.pose) <= 0.05  # ... the reported pose is the held one
    judged = judge_localization(est)
    assert judged.level == "lost" and "the estimate jumped" in judged.reason  # the robot stops
    rows = _track(amcl, camera, [truth] * 6, t0=1.1)
    est = rows[-1][1]
    assert not est.jump_pending  # rejected: the held pose explains the scan
    assert truth.distance_to(est.pose) <= 0.05
    assert np.median(np.hypot(amcl.particles[:, 0] - truth.x, amcl.particles[:, 1] - truth.y)) < 0.1
    assert judge_localization(est).level != "lost"
    # A real kidnap: carried 1.6 m away without the odometry knowing, and the filter has found the
    # new place. The held pose now reads beams through the hall's walls: that jump is taken at once.
    moved = Pose2D(12.5, 1.0, 0.0)
    rng = np.random.default_rng(5)
    amcl.particles = np.column_stack([rng.normal(moved.x, 0.01, 600), rng.normal(moved.y, 0.01, 600),
                                      rng.normal(0.0, 0.003, 600)])
    amcl.weights = np.full(600, 1.0 / 600)
    amcl._force_update = True
    for k in range(4):
        t = 2.0 + 0.1 * k
        est = amcl.update(Odometry(t, truth), camera.scan(moved, t), t)  # odometry: still at `truth`
        assert not est.jump_pending
    assert moved.distance_to(est.pose) <= 0.05
