"""Simulated LMS100 laser and Xtion pseudo scan: geometry, ray casting, measurement model."""

import math

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, OccupancyGrid
from robot.params import DEFAULT_PARAMS
from robot.sim.sensors import SimDepthSensor, SimLaser, cast_rays
from robot.sim.world import Box, Circle, World, make_hall_grid

MOUNT_X = DEFAULT_PARAMS.laser_x_m


def wall_world(wall_x=5.0, origin=None, obstacles=None):
    """Open 20 x 20 m area (origin (-10, -10)) with one wall whose face is at x = wall_x."""
    origin = origin or Pose2D(-10.0, -10.0, 0.0)
    g = OccupancyGrid.empty(20.0, 20.0, 0.05, origin=origin)
    poly = np.array([[wall_x, -10.0], [wall_x + 0.2, -10.0], [wall_x + 0.2, 10.0], [wall_x, 10.0]])
    g.fill_polygon(poly, OCCUPIED)
    return World(g, obstacles or [])


def test_lms100_geometry():
    laser = SimLaser(wall_world())
    assert laser.beam_angles.size == 541
    assert laser.angle_min == pytest.approx(math.radians(-135.0))
    assert laser.beam_angles[-1] == pytest.approx(math.radians(135.0))
    assert laser.angle_increment == pytest.approx(math.radians(0.5))
    assert (laser.range_min, laser.range_max, laser.rate_hz) == (0.2, 8.0, 25.0)
    scan = laser.scan(Pose2D(), 1.25)
    assert scan.stamp == 1.25 and scan.sensor_pose == Pose2D(MOUNT_X, 0.0, 0.0)
    assert np.allclose(scan.angles, laser.beam_angles)


def test_ray_cast_hits_a_wall_face_exactly():
    w = wall_world(5.0)
    angles = np.radians(np.linspace(-40.0, 40.0, 81))
    r = cast_rays(w, 0.0, 0.0, angles, 8.0)
    assert np.allclose(r, 5.0 / np.cos(angles), atol=1e-9)
    # away from the wall nothing is hit within range
    assert np.all(np.isinf(cast_rays(w, 0.0, 0.0, np.array([math.pi, math.pi / 2]), 8.0)))
    # from inside the wall the range is zero
    assert cast_rays(w, 5.1, 0.0, np.array([0.0]), 8.0)[0] == 0.0


def test_ray_cast_in_a_rotated_map():
    """The grid's origin may carry a yaw (map_server YAML): rays are cast in the grid's own frame."""
    origin = Pose2D(0.0, 0.0, 0.5)
    g = OccupancyGrid.empty(10.0, 10.0, 0.05, origin=origin)
    # a wall along the grid's own y axis, 4 m from its origin
    g.fill_polygon(origin.transform_points(np.array([[4.0, 0.0], [4.2, 0.0], [4.2, 10.0], [4.0, 10.0]])),
                   OCCUPIED)
    w = World(g)
    start = origin.transform_points(np.array([[1.0, 5.0]]))[0]
    r = cast_rays(w, start[0], start[1], np.array([0.5, 0.5 + 0.3]), 8.0)
    assert r[0] == pytest.approx(3.0, abs=1e-9)
    assert r[1] == pytest.approx(3.0 / math.cos(0.3), abs=1e-9)


def test_ray_cast_agrees_with_brute_force_marching():
    """Against dense point sampling along each ray in a cluttered hall (walls, pillars, obstacles)."""
    w = World(make_hall_grid(), [Box(3.0, 1.0, 0.3, 1.0, 0.5), Circle(6.0, -1.5, 0.35)])
    rng = np.random.default_rng(5)
    step = 0.002
    ts = np.arange(0.0, 8.0, step)
    for _ in range(10):
        x, y = rng.uniform(-3.0, 12.0), rng.uniform(-4.0, 8.0)
        if w.occupied_at(x, y):
            continue
        angles = rng.uniform(-math.pi, math.pi, 60)
        got = cast_rays(w, x, y, angles, 8.0)
        for a, r in zip(angles, got, strict=True):
            px, py = x + ts * math.cos(a), y + ts * math.sin(a)
            col, row = w.truth.world_to_cell(px, py)
            inside = w.truth.in_bounds(col, row)
            occ = np.zeros(ts.size, dtype=bool)
            occ[inside] = w.truth_mask[row[inside], col[inside]]
            if occ.any():
                assert r == pytest.approx(ts[np.argmax(occ)], abs=step + 1e-6)
            else:
                assert math.isinf(r)


def test_circle_obstacle_is_seen_at_its_surface():
    w = wall_world(9.0, obstacles=[Circle(3.0, 0.0, 0.4)])
    r = cast_rays(w, 0.0, 0.0, np.array([0.0]), 8.0)[0]
    assert r == pytest.approx(2.6, abs=w.truth.resolution)


def test_noise_free_scan_puts_points_on_the_wall():
    laser = SimLaser(wall_world(5.0), range_noise_std=0.0, dropout_prob=0.0)
    pose = Pose2D(1.0, 0.5, 0.2)
    scan = laser.scan(pose, 0.0)
    pts = pose.transform_points(scan.points_in_base())
    assert len(pts) > 50
    assert np.allclose(pts[:, 0], 5.0, atol=1e-6)  # the mount offset is accounted for


def test_max_range_returns_and_range_limits():
    laser = SimLaser(wall_world(5.0), range_noise_std=0.0, dropout_prob=0.0)
    scan = laser.scan(Pose2D(), 0.0)
    back = np.abs(scan.angles) > math.radians(90.0)
    assert np.all(scan.ranges[back] == laser.range_max)  # nothing behind: max-range readings
    assert not scan.valid_mask()[back].any()
    far = laser.scan(Pose2D(-6.0, 0.0, 0.0), 0.0)  # wall 10.88 m away: beyond 8 m
    assert np.all(far.ranges == 8.0)
    near = laser.scan(Pose2D(5.0 - MOUNT_X - 0.1, 0.0, 0.0), 0.0)  # 0.1 m from the wall
    front = np.abs(near.angles) < math.radians(5)
    assert np.all(near.ranges[front] < near.range_min) and not near.valid_mask()[front].any()


def test_range_noise_and_dropouts_are_seeded_and_as_configured():
    w = wall_world(5.0)
    ideal = SimLaser(w, range_noise_std=0.0, dropout_prob=0.0).scan(Pose2D(), 0.0).ranges
    hit = ideal < 8.0
    errs = []
    for seed in range(20):
        r = SimLaser(w, rng=np.random.default_rng(seed), range_noise_std=0.012, dropout_prob=0.0).scan(
            Pose2D(), 0.0).ranges
        errs.append(r[hit] - ideal[hit])
    errs = np.concatenate(errs)
    assert abs(errs.mean()) < 0.002 and np.std(errs) == pytest.approx(0.012, rel=0.1)
    a = SimLaser(w, rng=np.random.default_rng(1)).scan(Pose2D(), 0.0).ranges
    b = SimLaser(w, rng=np.random.default_rng(1)).scan(Pose2D(), 0.0).ranges
    c = SimLaser(w, rng=np.random.default_rng(2)).scan(Pose2D(), 0.0).ranges
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    drops = SimLaser(w, range_noise_std=0.0, dropout_prob=0.5).scan(Pose2D(), 0.0).ranges
    n_drop = np.count_nonzero(drops[hit] == 8.0)
    assert 0.3 * hit.sum() < n_drop < 0.7 * hit.sum()


def test_depth_pseudo_scan():
    w = wall_world(3.0)
    depth = SimDepthSensor(w, noise_a=0.0, noise_b=0.0)
    assert depth.beam_angles.size == DEFAULT_PARAMS.depth_beams
    assert depth.beam_angles[-1] - depth.beam_angles[0] == pytest.approx(math.radians(58.0))
    scan = depth.scan(Pose2D(), 0.0)
    assert np.allclose(scan.ranges, (3.0 - MOUNT_X) / np.cos(scan.angles), atol=1e-9)
    assert scan.frame_id == "depth" and scan.valid_mask().all()
    too_far = depth.scan(Pose2D(-3.0, 0.0, 0.0), 0.0)  # 5.88 m: beyond 4.5 m
    assert np.all(np.isinf(too_far.ranges)) and not too_far.valid_mask().any()
    too_near = depth.scan(Pose2D(3.0 - MOUNT_X - 0.5, 0.0, 0.0), 0.0)
    assert np.all(np.isnan(too_near.ranges)) and not too_near.valid_mask().any()


def test_depth_noise_grows_with_distance():
    def spread(dist):
        w = wall_world(dist + MOUNT_X)
        s = SimDepthSensor(w, rng=np.random.default_rng(0))
        ideal = (dist) / np.cos(s.beam_angles)
        return np.std(np.concatenate([s.scan(Pose2D(), 0.0).ranges - ideal for _ in range(10)]))

    near, far = spread(1.0), spread(3.8)
    assert far > 5 * near


def test_bad_sensor_config_refused():
    w = wall_world()
    with pytest.raises(ValueError):
        SimLaser(w, range_noise_std=-1.0)
    with pytest.raises(ValueError):
        SimLaser(w, dropout_prob=2.0)
    with pytest.raises(ValueError):
        SimDepthSensor(w, DEFAULT_PARAMS.with_(depth_beams=1))
