"""Costmap layers: static walls and unknown space, obstacle marking from scans and ray-traced
clearing when the object leaves, Nav2 inflation values, keep-out zones, windows, expiry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid, points_in_polygon
from robot.mapfile import MapBundle, MapMeta, Zone, load_map
from robot.messages import LaserScan
from robot.nav.costmap import (
    INSCRIBED,
    LETHAL,
    NO_INFORMATION,
    Costmap,
    CostmapConfig,
    footprint_inscribed_radius,
)

MAPS = Path(__file__).resolve().parents[1] / "maps"
RES = 0.05


def room_bundle(size: float = 10.0, yaw: float = 0.0, origin_xy=(0.0, 0.0), zones=()) -> MapBundle:
    """A free square room with a one-cell wall ring and a band of unknown at the top."""
    n = round(size / RES)
    data = np.zeros((n, n), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[-6:-1, 1:-1] = -1
    grid = OccupancyGrid(data, RES, Pose2D(origin_xy[0], origin_xy[1], yaw))
    return MapBundle(grid, {"start": Pose2D(1.0, 1.0, 0.0)}, list(zones), MapMeta(), "room")


FOV = math.radians(270.0)


def scan_towards(points_sensor: list[tuple[float, float]], n: int = 541, fov: float = FOV,
                 range_max: float = 8.0) -> LaserScan:
    """A scan whose beams return at the given sensor-frame points; all other beams have no return."""
    angle_min = -fov / 2
    inc = fov / (n - 1)
    ranges = np.full(n, np.inf)
    for x, y in points_sensor:
        i = round((math.atan2(y, x) - angle_min) / inc)
        ranges[i] = math.hypot(x, y)
    return LaserScan(stamp=0.0, angle_min=angle_min, angle_increment=inc, ranges=ranges, range_min=0.2,
                     range_max=range_max)


def beam_point(scan: LaserScan, i: int, r: float, sensor: Pose2D) -> tuple[float, float]:
    a = sensor.yaw + scan.angle_min + i * scan.angle_increment
    return sensor.x + r * math.cos(a), sensor.y + r * math.sin(a)


def test_static_layer_walls_lethal_unknown_kept():
    cm = Costmap.from_bundle(room_bundle())
    assert cm.cost[0, 10] == LETHAL and cm.cost[50, 0] == LETHAL
    assert cm.cost[-6, 50] == NO_INFORMATION  # unknown, 0.25 m from the wall
    assert cm.cost[-3, 50] == INSCRIBED  # unknown but within the inscribed radius of the wall (Nav2)
    assert cm.cost[100, 100] == 0
    assert cm.lethal_mask()[0, 10] and not cm.lethal_mask()[-6, 50]
    assert cm.lethal_mask(unknown_is_lethal=True)[-6, 50]
    no_track = Costmap.from_bundle(room_bundle(), track_unknown=False)
    assert no_track.cost[-6, 50] < NO_INFORMATION
    assert cm.resolution == RES and cm.origin == Pose2D(0.0, 0.0, 0.0)


def test_inflation_follows_nav2_formula():
    bundle = room_bundle()
    bundle.grid.data[100, 100] = 100  # a single lethal cell in the middle (5.025, 5.025)
    k, radius, inscribed = 3.0, 0.55, 0.10
    cm = Costmap.from_bundle(bundle, inflation_radius_m=radius, cost_scaling=k, inscribed_radius_m=inscribed)
    assert cm.cost[100, 100] == LETHAL
    assert cm.cost[100, 102] == INSCRIBED  # 0.10 m away: inscribed
    for dc, dr in ((3, 0), (4, 3), (7, 0), (10, 0), (6, 8)):
        d = math.hypot(dc, dr) * RES
        expect = int(252 * math.exp(-k * (d - inscribed)))
        assert cm.cost[100 + dr, 100 + dc] == expect, (dc, dr)
        assert 0 < expect < INSCRIBED
    assert cm.cost[100, 100 + 12] == 0  # 0.60 m > inflation radius
    # Costs fall monotonically with distance along a row.
    row = cm.cost[100, 100:112].astype(int)
    assert np.all(np.diff(row) <= 0)


def test_inscribed_radius_from_the_footprint():
    # base_link is on the front axle: the nearest outline edge is the chassis front at x = 0.10.
    assert footprint_inscribed_radius() == pytest.approx(0.10)
    cm = Costmap.from_bundle(room_bundle())
    assert cm.inscribed_radius_m == pytest.approx(0.10)
    with pytest.raises(ValueError, match="inflation_radius_m"):
        Costmap.from_bundle(room_bundle(), inflation_radius_m=0.05)
    with pytest.raises(ValueError, match="cost_scaling"):
        CostmapConfig(cost_scaling=0.0)


def test_marking_and_clearing_when_the_object_leaves():
    bundle = room_bundle()
    cm = Costmap.from_bundle(bundle, inflation_radius_m=0.55)
    sensor = Pose2D(2.0, 2.0, 0.3)
    # An object 3 m ahead of the sensor.
    scan = scan_towards([(3.0, 0.0)])
    cm.update_from_scan(scan, sensor, now=1.0)
    ox, oy = sensor.x + 3.0 * math.cos(0.3), sensor.y + 3.0 * math.sin(0.3)
    assert cm.cost_at(ox, oy) == LETHAL
    assert cm.lethal_mask().sum() == Costmap.from_bundle(bundle).lethal_mask().sum() + 1
    assert 0 < cm.cost_at(ox - 0.2 * math.cos(0.3), oy - 0.2 * math.sin(0.3)) < LETHAL  # inflated
    # The object moves away: the same beam now returns from 6 m and clears the old cell.
    scan2 = scan_towards([(6.0, 0.0)])
    cm.update_from_scan(scan2, sensor, now=2.0)
    assert cm.cost_at(ox, oy) < INSCRIBED
    far = (sensor.x + 6.0 * math.cos(0.3), sensor.y + 6.0 * math.sin(0.3))
    assert cm.cost_at(*far) == LETHAL
    # Gone entirely: a beam with no return clears up to the range limit as well.
    cm.update_from_scan(scan_towards([]), sensor, now=3.0)
    assert not cm.obstacles.any()
    np.testing.assert_array_equal(cm.cost, Costmap.from_bundle(bundle).cost)


def test_no_return_beams_clear_only_up_to_range_max():
    cm = Costmap.from_bundle(room_bundle())
    sensor = Pose2D(1.0, 5.0, 0.0)
    cm.update_from_scan(scan_towards([(7.0, 0.0)]), sensor, now=0.0)
    assert cm.cost_at(8.0, 5.0) == LETHAL
    cm.update_from_scan(scan_towards([], range_max=5.0), sensor, now=1.0)
    assert cm.cost_at(8.0, 5.0) == LETHAL  # 7 m is beyond this scan's 5 m reach
    off = Costmap.from_bundle(room_bundle(), clear_on_no_return=False)
    off.update_from_scan(scan_towards([(3.0, 0.0)]), sensor, now=0.0)
    off.update_from_scan(scan_towards([]), sensor, now=1.0)
    assert off.cost_at(4.0, 5.0) == LETHAL  # the thesis' ROS behaviour: nothing clears it


def test_clearing_never_removes_walls_and_marks_beyond_max_range_ignored():
    bundle = room_bundle()
    cm = Costmap.from_bundle(bundle, obstacle_max_range_m=4.0)
    sensor = Pose2D(1.0, 5.0, 0.0)
    # Beam straight at the east wall (x = 9.95..10) from 9 m away: clears through, marks nothing.
    cm.update_from_scan(scan_towards([(5.0, 0.0)], range_max=20.0), sensor, now=0.0)
    assert not cm.obstacles.any()
    cm.update_from_scan(scan_towards([(3.0, 0.0)]), sensor, now=0.0)
    assert cm.cost_at(4.0, 5.0) == LETHAL
    cm.update_from_scan(scan_towards([(8.5, 0.0)], range_max=20.0), sensor, now=1.0)
    assert cm.cost_at(4.0, 5.0) < LETHAL  # cleared by a beam passing through
    assert cm.cost[100, -1] == LETHAL and cm.cost[0, 0] == LETHAL  # static walls untouched


def test_marking_on_a_rotated_map():
    yaw = math.radians(30.0)
    bundle = room_bundle(yaw=yaw, origin_xy=(3.0, -2.0))
    cm = Costmap.from_bundle(bundle)
    # A map-frame point inside the rotated room.
    inside = bundle.grid.cell_to_world(60, 40)
    sensor = Pose2D(float(inside[0]), float(inside[1]), 1.0)
    cm.update_from_scan(scan_towards([(2.0, 0.0)]), sensor, now=0.0)
    px, py = sensor.x + 2.0 * math.cos(1.0), sensor.y + 2.0 * math.sin(1.0)
    col, row = cm.world_to_cell(px, py)
    assert cm.obstacles[row, col] and cm.obstacles.sum() == 1
    assert cm.cost_at(px, py) == LETHAL


def test_keepout_zone_is_lethal_and_inflated():
    zone = Zone("keepout", np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]]), name="k")
    speed = Zone("speed", np.array([[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]]), name="s",
                 max_speed_mps=0.3)
    cm = Costmap.from_bundle(room_bundle(zones=[zone, speed]))
    assert cm.cost_at(5.0, 5.0) == LETHAL and cm.lethal_mask()[100, 100]
    assert cm.keepout[100, 100] and not cm.keepout[50, 50]
    assert 0 < cm.cost_at(6.2, 5.0) < LETHAL and cm.cost_at(7.0, 5.0) == 0
    assert cm.speed_limit_at(2.0, 2.0) == pytest.approx(0.3) and cm.speed_limit_at(5.0, 8.0) is None
    # Scans do not clear keep-out cells.
    cm.update_from_scan(scan_towards([]), Pose2D(2.0, 5.0, 0.0), now=0.0)
    assert cm.cost_at(5.0, 5.0) == LETHAL
    flat = Costmap.from_bundle(room_bundle(zones=[zone]), inflate_keepout=False)
    assert flat.cost_at(5.0, 5.0) == LETHAL and flat.cost_at(6.2, 5.0) == 0
    cm.set_zones([])
    assert cm.cost_at(5.0, 5.0) == 0


def test_window_is_a_grid_aligned_copy():
    cm = Costmap.from_bundle(room_bundle())
    cm.update_from_scan(scan_towards([(1.0, 0.0)]), Pose2D(5.0, 5.0, 0.0), now=0.0)
    w = cm.window(Pose2D(5.5, 5.0, 0.0), 2.0)
    assert w.cost.shape == (40, 40)
    col, row = w.world_to_cell(6.0, 5.0)
    assert w.cost[row, col] == LETHAL and w.lethal_mask()[row, col]
    # Every window cell equals the costmap's cost at the same map-frame point.
    cc, rr = np.meshgrid(np.arange(40), np.arange(40))
    wx, wy = w.cell_to_world(cc, rr)
    gc, gr = cm.world_to_cell(wx, wy)
    np.testing.assert_array_equal(w.cost, cm.cost[gr, gc])
    edge = cm.window((0.2, 0.2), 2.0)  # partly outside the map: unknown there
    assert edge.cost[0, 0] == NO_INFORMATION and edge.lethal_mask(unknown_is_lethal=True)[0, 0]


def test_marks_expire_after_the_timeout():
    cm = Costmap.from_bundle(room_bundle(), obstacle_timeout_s=2.0)
    sensor = Pose2D(2.0, 5.0, 0.0)
    cm.update_from_scan(scan_towards([(3.0, 0.0)]), sensor, now=10.0)
    assert cm.cost_at(5.0, 5.0) == LETHAL
    # Later scans looking the other way (90 deg field of view, facing west) do not clear it ...
    away = Pose2D(2.0, 5.0, math.pi)
    back = scan_towards([(1.0, 0.0)], fov=math.radians(90.0))
    cm.update_from_scan(back, away, now=11.0)
    assert cm.cost_at(5.0, 5.0) == LETHAL and cm.cost_at(1.0, 5.0) == LETHAL
    # ... but the mark expires 2 s after it was last seen; the fresh one stays.
    cm.update_from_scan(back, away, now=12.5)
    assert cm.cost_at(5.0, 5.0) < LETHAL and cm.cost_at(1.0, 5.0) == LETHAL


def test_clear_obstacles_and_version():
    cm = Costmap.from_bundle(room_bundle())
    v0 = cm.version
    cm.mark_points(np.array([[3.0, 3.0], [50.0, 50.0]]), now=0.0)  # the outside point is ignored
    assert cm.cost_at(3.0, 3.0) == LETHAL and cm.version > v0
    cm.clear_obstacles()
    assert cm.cost_at(3.0, 3.0) == 0
    with pytest.raises(ValueError):
        cm.cost.__setitem__((0, 0), 1)


def test_service_station_costmap_from_a_full_scan():
    bundle = load_map(MAPS / "service_station.yaml")
    cm = Costmap.from_bundle(bundle)
    start = bundle.stations["start"]
    static = cm.cost.copy()
    # A 541-beam scan from the start pose: a box 2 m ahead (not on the map), open space elsewhere.
    sensor = start.compose(Pose2D(0.12, 0.0, 0.0))
    scan = scan_towards([(2.0, y) for y in np.linspace(-0.3, 0.3, 13)])
    cm.update_from_scan(scan, sensor, now=0.0)
    hit = sensor.transform_points(np.array([[2.0, 0.0]]))[0]
    assert cm.cost_at(*hit) == LETHAL
    assert cm.cost_at(start.x, start.y) < INSCRIBED
    cm.update_from_scan(scan_towards([]), sensor, now=0.1)
    np.testing.assert_array_equal(cm.cost, static)
    # The docking slots stay narrow: the rack's slot walls are lethal, its middle is not.
    rack = bundle.stations["rack_1"]
    assert cm.cost_at(rack.x, rack.y) < LETHAL
    assert cm.cost_at(rack.x + 0.55, rack.y) == LETHAL


def test_clear_footprint_drops_marks_under_the_robot():
    cm = Costmap.from_bundle(room_bundle())
    robot = Pose2D(5.0, 5.0, 0.4)
    cm.mark_points(np.array([robot.transform_points(np.array([[0.5, 0.2]]))[0], [2.0, 8.0]]), now=0.0)
    assert cm.obstacles.sum() == 2
    cm.clear_footprint(robot)
    assert cm.obstacles.sum() == 1 and cm.cost_at(2.0, 8.0) == LETHAL  # the mark off the robot stays


def test_against_the_simulated_laser_and_ground_truth():
    """Scans from the simulator's LMS100 (noise, dropouts): an obstacle that is not on the map is
    marked where the truth has it and nowhere else; once it is taken away it is cleared."""
    from robot.sim.sensors import SimLaser
    from robot.sim.world import Box, World

    bundle = load_map(MAPS / "service_station.yaml")
    box = Box(5.6, 7.5, 0.0, 0.6, 0.8)  # 2.5 m ahead of the start pose
    world = World(bundle.grid, [box])
    laser = SimLaser(world, rng=np.random.default_rng(3))
    cm = Costmap.from_bundle(bundle)
    poses = [bundle.stations["start"].compose(Pose2D(0.0, dy, dyaw))
             for dy, dyaw in ((0.0, 0.0), (0.1, 0.05), (-0.1, -0.05))]
    for i, p in enumerate(poses):
        cm.update_from_scan(laser.scan(p, stamp=i * 0.04), p.compose(laser.mount), now=i * 0.04)
    marked = np.argwhere(cm.obstacles)
    assert len(marked) >= 10  # the box's face towards the laser, 0.8 m wide, at 5 cm cells
    # Every mark is within 2 cells (10 cm) of something truly there: the box or a wall.
    truth = world.truth
    wx, wy = cm.cell_to_world(marked[:, 1], marked[:, 0])
    tc, tr = truth.world_to_cell(wx, wy)
    dist = ndimage.distance_transform_edt(~world.truth_mask) * truth.resolution
    assert np.all(dist[tr, tc] <= 0.1 + 1e-9)
    near_box = Box(box.x, box.y, box.yaw, box.length + 0.2, box.width + 0.2).polygon()
    assert points_in_polygon(np.column_stack([wx, wy]), near_box).sum() >= 10
    # The box leaves: a few scans later nothing is marked where it stood.
    world.clear_obstacles()
    for i, p in enumerate(poses * 2, start=10):
        cm.update_from_scan(laser.scan(p, stamp=i * 0.04), p.compose(laser.mount), now=i * 0.04)
    wx, wy = cm.cell_to_world(*np.argwhere(cm.obstacles)[:, ::-1].T)
    near_box = Box(box.x, box.y, box.yaw, box.length + 0.2, box.width + 0.2).polygon()
    assert not points_in_polygon(np.column_stack([wx, wy]), near_box).any()
    assert cm.cost_at(box.x, box.y) == 0


def test_returns_next_to_a_wall_are_taken_for_the_wall():
    sensor = Pose2D(5.0, 5.0, 0.0)
    # The east wall is the column x in [9.95, 10.0]; a return at x = 9.93 lands in the free cell before it.
    scan = scan_towards([(4.93, 0.0)])
    cm = Costmap.from_bundle(room_bundle())
    cm.update_from_scan(scan, sensor, now=0.0)
    assert not cm.obstacles.any()
    nav2 = Costmap.from_bundle(room_bundle(), static_tolerance_m=0.0)
    nav2.update_from_scan(scan, sensor, now=0.0)
    assert nav2.obstacles.sum() == 1


def test_the_door_stays_open_under_noise_and_a_pose_error():
    """The simulator's laser looks through the 90 cm door while the pose the costmap is given is
    off by 3 cm and 1 deg: no mark lands in the door, so the footprint still fits."""
    from robot.sim.sensors import SimLaser
    from robot.sim.world import World

    bundle = load_map(MAPS / "institute_floor.yaml")
    laser = SimLaser(World(bundle.grid), rng=np.random.default_rng(5))
    cm = Costmap.from_bundle(bundle)
    south = bundle.stations["door_south"]
    for i in range(20):
        true = Pose2D(south.x, south.y + 0.03 * i, south.yaw)
        believed = true.compose(Pose2D(0.03, -0.03, math.radians(1.0)))
        cm.update_from_scan(laser.scan(true, stamp=i * 0.04), believed.compose(laser.mount), now=i * 0.04)
    # The door gap x in [4.05, 4.95] in the wall y in [2.45, 2.6]: nothing lethal inside it.
    xs = np.arange(4.075, 4.95, 0.05)
    for y in (2.475, 2.525, 2.575):
        assert all(cm.cost_at(x, y) < LETHAL for x in xs), y


def test_inflation_distances_equal_scipy_distance_transform() -> None:
    """The compiled capped squared distances are scipy's EDT squared and rounded, capped: exact."""
    from robot.nav.costmap import capped_sq_distance

    rng = np.random.default_rng(11)
    for _ in range(200):
        sources = rng.random((int(rng.integers(1, 120)), int(rng.integers(1, 120)))) < rng.choice(
            [0.001, 0.01, 0.1, 0.6, 1.0])
        if not sources.any():
            continue
        cap = int(rng.integers(1, 300))
        want = np.rint(np.minimum(ndimage.distance_transform_edt(~sources) ** 2, cap)).astype(np.int64)
        assert np.array_equal(capped_sq_distance(sources, cap), want)
