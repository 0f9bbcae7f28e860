"""The committed maps: they load, carry their stations, are drawn to the thesis' sizes, and the
forklift's real footprint fits where the scenarios send it (the 90 cm door, the rack and shelf
slots, the warehouse aisles), while a circular robot at a safe radius cannot pass the door."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from robot.footprint import circumscribed_radius, sample_footprint_points
from robot.geometry import Pose2D
from robot.grid import points_in_polygon
from robot.mapfile import MapBundle, load_map

MAPS = Path(__file__).resolve().parents[1] / "maps"
NAMES = ("institute_floor", "test_room", "service_station", "warehouse", "turning_bays")
FOOT = sample_footprint_points(spacing_m=0.02)


def _padded_footprint(pad: float) -> np.ndarray:
    """Footprint sample points pushed outwards by ``pad`` (a safety margin around the shape)."""
    if pad == 0:
        return FOOT
    x0, x1 = FOOT[:, 0].min(), FOOT[:, 0].max()
    y0, y1 = FOOT[:, 1].min(), FOOT[:, 1].max()
    # The padded shape's boundary: the footprint's bounding outline points shifted outwards.
    edge = FOOT[(FOOT[:, 0] <= x0 + 1e-9) | (FOOT[:, 0] >= x1 - 1e-9) | (FOOT[:, 1] <= y0 + 1e-9)
                | (FOOT[:, 1] >= y1 - 1e-9)]
    shifted = [FOOT]
    for dx, dy in ((pad, 0), (-pad, 0), (0, pad), (0, -pad)):
        shifted.append(edge + np.array([dx, dy]))
    return np.vstack(shifted)


@pytest.fixture(scope="module")
def maps() -> dict[str, MapBundle]:
    return {n: load_map(MAPS / f"{n}.yaml") for n in NAMES}


def collides(bundle: MapBundle, pose: Pose2D, pad: float = 0.0, zones: bool = True) -> bool:
    """Does the footprint at ``pose`` touch an occupied or unknown cell (or a keep-out zone)?"""
    pts = pose.transform_points(_padded_footprint(pad))
    g = bundle.grid
    col, row = g.world_to_cell(pts[:, 0], pts[:, 1])
    if not np.all(g.in_bounds(col, row)):
        return True
    vals = g.data[row, col]
    if np.any((vals >= 65) | (vals < 0)):
        return True
    if zones:
        for z in bundle.zones_of("keepout"):
            if np.any(points_in_polygon(pts, z.polygon)):
                return True
    return False


def straight_is_free(bundle, a: Pose2D, b: Pose2D, pad: float = 0.0, step: float = 0.01) -> bool:
    n = max(2, math.ceil(a.distance_to(b) / step) + 1)
    for t in np.linspace(0.0, 1.0, n):
        p = Pose2D(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y), a.yaw)
        if collides(bundle, p, pad):
            return False
    return True


def can_pivot(bundle, p: Pose2D, pad: float = 0.05) -> bool:
    """A full turn on the spot (steering at 90 deg turns the robot about base_link)."""
    angles = np.radians(np.arange(0, 360, 5))
    return not any(collides(bundle, Pose2D(p.x, p.y, p.yaw + a), pad) for a in angles)


@pytest.mark.parametrize("name", NAMES)
def test_map_loads_with_start_and_every_station_fits(maps, name):
    b = maps[name]
    assert b.name == name and b.meta.stations_from_file
    assert "start" in b.stations
    for key, pose in b.stations.items():
        assert b.grid.value_at(pose.x, pose.y) == 0, f"{name}:{key} not on a free cell"
        assert not collides(b, pose), f"{name}:{key} footprint collides"


def test_resolutions_and_sizes_follow_the_thesis(maps):
    for name in ("institute_floor", "test_room", "service_station"):
        assert maps[name].grid.resolution == 0.05
    assert maps["warehouse"].grid.resolution == 0.03

    def free_extent(b):
        rows, cols = np.nonzero(b.grid.data == 0)
        r = b.grid.resolution
        return (cols.max() - cols.min() + 1) * r, (rows.max() - rows.min() + 1) * r

    w, h = free_extent(maps["institute_floor"])
    assert 14.0 <= w <= 16.0 and 10.0 <= h <= 12.0  # fig. 6.2: about 15 m breadth, 11 m height
    w, h = free_extent(maps["test_room"])
    assert 4.0 < w <= 6.0 and 4.0 < h <= 6.0  # the 4 m x 4 m tracked square inside a bigger room
    w, h = free_extent(maps["warehouse"])
    assert w == pytest.approx(30.0, abs=0.1) and h == pytest.approx(50.0, abs=0.1)


def test_institute_floor_has_the_thesis_stations(maps):
    assert {"lab_start", "lab_goal", "door_north", "door_south", "room_a", "room_b",
            "corridor_east", "corridor_west"} <= set(maps["institute_floor"].stations)


def test_test_room_starts_at_the_vicon_origin(maps):
    b = maps["test_room"]
    assert b.stations["start"] == Pose2D(0.0, 0.0, 0.0)
    # The tracked 4 m x 4 m square x in [-0.8, 3.2], y in [-2, 2] is inside the room's walls.
    g = b.grid
    for x, y in ((-0.8, -2.0), (3.2, -2.0), (3.2, 2.0), (-0.8, 1.5)):
        assert g.value_at(x, y) == 0


def _door(maps):
    b = maps["institute_floor"]
    return b, b.stations["door_south"], b.stations["door_north"]


def test_the_90cm_door_is_90cm(maps):
    b, s, _ = _door(maps)
    g = b.grid
    wall_y = 2.525  # the lab wall's centre line (y in [2.45, 2.6])
    assert g.value_at(s.x - 1.0, wall_y) == 100 and g.value_at(s.x + 1.0, wall_y) == 100
    # Walk along the wall line through the door and measure the free gap.
    xs = np.arange(s.x - 2.0, s.x + 2.0, 0.01)
    free = np.array([g.value_at(x, wall_y) == 0 for x in xs])
    assert free[len(xs) // 2]
    i = len(xs) // 2
    lo, hi = i, i
    while free[lo - 1]:
        lo -= 1
    while free[hi + 1]:
        hi += 1
    assert (hi - lo + 1) * 0.01 == pytest.approx(0.90, abs=0.011)


def test_forklift_drives_straight_through_the_door_both_ways(maps):
    b, s, n = _door(maps)
    assert abs(s.x - n.x) < 1e-9 and s.yaw == n.yaw == pytest.approx(math.pi / 2)
    assert straight_is_free(b, s, n, pad=0.08)  # 8 cm margin each side of the 62 cm wide body
    back = Pose2D(s.x, s.y, -math.pi / 2)
    assert straight_is_free(b, Pose2D(n.x, n.y, -math.pi / 2), back, pad=0.08)
    # ... but not when it is 15 cm off the door's axis, nor across it at an angle.
    assert not straight_is_free(b, Pose2D(s.x + 0.15, s.y, s.yaw), Pose2D(n.x + 0.15, n.y, n.yaw))
    assert not straight_is_free(b, Pose2D(s.x, s.y, s.yaw + 0.35), Pose2D(n.x, n.y, n.yaw + 0.35))
    # It can line up for the door on either side: a full turn on the spot is free at both poses.
    assert can_pivot(b, s) and can_pivot(b, n)


def _components(b: MapBundle, radius: float) -> np.ndarray:
    """Connected regions a circular robot of ``radius`` can reach (labels; 0 = blocked)."""
    occupied = (b.grid.data >= 65) | (b.grid.data < 0)
    dist = ndimage.distance_transform_edt(~occupied) * b.grid.resolution
    labels, _ = ndimage.label(dist > radius)
    return labels


def test_the_door_blocks_a_circular_robot_at_a_safe_radius(maps):
    b, s, n = _door(maps)
    g = b.grid

    def label_at(labels, p):
        col, row = g.world_to_cell(p.x, p.y)
        return labels[row, col]

    small = _components(b, 0.30)  # a robot narrower than the door: lab and corridor connected
    assert label_at(small, s) != 0 and label_at(small, s) == label_at(small, n)
    for radius in (0.46, circumscribed_radius()):  # just over half the door, and the thesis' 0.91 m
        lab = _components(b, radius)
        assert label_at(lab, s) != 0 and label_at(lab, n) != 0  # both poses have room to turn ...
        assert label_at(lab, s) != label_at(lab, n)  # ... but the door separates them


def test_service_station_docking_moves_are_feasible(maps):
    b = maps["service_station"]
    st = b.stations
    assert {"bay_1", "bay_1_dock", "bay_2", "bay_3", "rack_1", "rack_4", "shelf_1", "shelf_3",
            "charger"} <= set(st)
    for i in (1, 2, 3):
        assert straight_is_free(b, st[f"bay_{i}"], st[f"bay_{i}_dock"], pad=0.05)
        assert can_pivot(b, st[f"bay_{i}"])
    for kind, count in (("rack", 4), ("shelf", 3)):
        for i in range(1, count + 1):
            entry, dock = st[f"{kind}_{i}_entry"], st[f"{kind}_{i}"]
            assert straight_is_free(b, entry, dock, pad=0.08), f"{kind}_{i}"
            assert can_pivot(b, entry), f"{kind}_{i}_entry"
            # The slot is a narrow aisle: 20 cm off its axis the forklift hits the rack.
            off = Pose2D(dock.x + 0.2 * math.sin(dock.yaw), dock.y - 0.2 * math.cos(dock.yaw), dock.yaw)
            assert collides(b, off, zones=False)
            # And it cannot turn on the spot inside the slot.
            assert not can_pivot(b, dock, pad=0.0)
    assert can_pivot(b, st["start"])
    assert straight_is_free(b, st["start"], st["charger"], pad=0.05)


def test_service_station_zones(maps):
    b = maps["service_station"]
    keepout = b.zones_of("keepout")
    speed = b.zones_of("speed")
    assert {z.name for z in keepout} >= {"van_1", "van_2", "van_3"}
    assert speed and all(z.max_speed_mps is not None and 0 < z.max_speed_mps < 1.0 for z in speed)
    # The docking pose stops before the van's keep-out zone; 15 cm further it would be inside.
    dock = b.stations["bay_1_dock"]
    assert not collides(b, dock) and collides(b, dock.compose(Pose2D(0.15, 0, 0)))


def test_warehouse_aisles_are_drivable(maps):
    b = maps["warehouse"]
    st = b.stations
    for k in range(0, 5):
        assert straight_is_free(b, st[f"aisle_{k}_south"], st[f"aisle_{k}_north"], pad=0.1, step=0.05)
    assert straight_is_free(b, st["narrow_south"], st["narrow_north"], pad=0.1, step=0.05)
    assert can_pivot(b, st["start"]) and can_pivot(b, st["goal_far"])


def turn_is_free(bundle, x: float, y: float, yaw0: float, yaw1: float, pad: float) -> bool:
    """Turning on the spot from yaw0 to yaw1 the shorter way, checked every 2 degrees."""
    delta = math.remainder(yaw1 - yaw0, 2 * math.pi)
    n = max(2, math.ceil(abs(delta) / math.radians(2.0)) + 1)
    return not any(collides(bundle, Pose2D(x, y, yaw0 + t * delta), pad) for t in np.linspace(0, 1, n))


def route_is_free(bundle, waypoints: list[Pose2D], pad: float = 0.05) -> bool:
    """Turn-on-the-spot and straight-line moves through the waypoints (forwards or in reverse,
    whichever needs the smaller turn), ending at each waypoint's heading: a route the forklift can
    drive with its steering at 0 or 90 deg, i.e. what a careful kinematic planner can always find."""
    for a, b in itertools.pairwise(waypoints):
        if a.distance_to(b) > 1e-9:
            heading = math.atan2(b.y - a.y, b.x - a.x)
            if abs(math.remainder(heading - a.yaw, 2 * math.pi)) > math.pi / 2:
                heading += math.pi  # reverse
            if not turn_is_free(bundle, a.x, a.y, a.yaw, heading, pad):
                return False
            if not straight_is_free(bundle, Pose2D(a.x, a.y, heading), Pose2D(b.x, b.y, heading), pad, 0.02):
                return False
            a = Pose2D(b.x, b.y, heading)
        if not turn_is_free(bundle, b.x, b.y, a.yaw, b.yaw, pad):
            return False
    return True


def test_institute_floor_routes_are_drivable(maps):
    b = maps["institute_floor"]
    st = b.stations
    s = st["door_south"]
    # The door challenge (section 6.2.1.2): along the corridor, line up, through the door, to the goal.
    assert route_is_free(b, [st["corridor_east"], Pose2D(s.x, st["corridor_east"].y, math.pi), s,
                             st["door_north"], st["lab_goal"]])
    # Goal and start exchanged (section 6.2.1.3).
    assert route_is_free(b, [st["lab_start"], st["door_north"], s, Pose2D(s.x, 1.3, 0.0),
                             st["corridor_west"]])
    # Round the corner into the right corridor and into both offices through their 1.2 m doors.
    assert route_is_free(b, [st["corridor_east"], st["corridor_corner"], st["corridor_north"]])
    assert route_is_free(b, [st["corridor_west"], Pose2D(10.0, 1.3, 0.0), Pose2D(10.0, 3.9, math.pi / 2),
                             st["room_a"]])
    assert route_is_free(b, [st["corridor_north"], Pose2D(13.8, 8.8, math.pi), Pose2D(11.0, 8.8, math.pi),
                             st["room_b"]])
    # The same door route for a robot 15 cm wider on each side is blocked (the door is what limits).
    assert not route_is_free(b, [s, st["door_north"]], pad=0.15)


def test_service_station_mission_route_is_drivable(maps):
    b = maps["service_station"]
    st = b.stations
    names = ["start", "bay_1", "bay_1_dock", "bay_1", "rack_1_entry", "rack_1", "rack_1_entry",
             "rack_4_entry", "shelf_1_entry", "shelf_1", "shelf_1_entry", "shelf_3_entry", "shelf_3",
             "shelf_3_entry", "bay_3", "bay_3_dock", "bay_3", "bay_2", "start", "charger"]
    assert route_is_free(b, [st[n] for n in names])


def test_test_room_course_is_drivable(maps):
    b = maps["test_room"]
    st = b.stations
    assert route_is_free(b, [st["start"], Pose2D(st["room_turn"].x, 0.0, 0.0), st["room_turn"],
                             Pose2D(st["room_turn"].x, st["room_goal"].y, -math.pi / 2), st["room_goal"]])


def test_turning_bays_are_just_larger_than_the_pivot_circle(maps):
    """Each bay leaves a few cm around the footprint's sweep at its centre, and none 0.2 m off it;
    the aisles are 0.9 m and too narrow to turn in."""
    b = maps["turning_bays"]
    for bay in ("round", "square"):
        centre = b.station(f"{bay}_bay")
        assert can_pivot(b, centre, pad=0.03), bay
        assert not can_pivot(b, centre, pad=0.07), bay
        assert not can_pivot(b, Pose2D(centre.x - 0.2, centre.y, 0.0), pad=0.0), bay
        aisle = b.station(f"{bay}_aisle_in")
        assert not can_pivot(b, aisle, pad=0.0)
        col, row = b.grid.world_to_cell(aisle.x, aisle.y)
        column = b.grid.data[row - 12: row + 12, col]  # 1.2 m across the aisle
        assert np.count_nonzero(column == 0) * b.grid.resolution == pytest.approx(0.9)
        assert straight_is_free(b, aisle, Pose2D(centre.x, centre.y, 0.0))
