"""Global planners on the project's maps (maps/): the thesis' environments, the station, the warehouse.

Planning is on the costmap's lethal cells (walls and keep-out zones); every lattice path is
checked with an independent FootprintChecker and the kinematic checks of test_planners.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.footprint import circumscribed_radius
from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.nav.collision import FootprintChecker
from robot.nav.costmap import Costmap
from robot.nav.planners import NO_PATH, START_IN_COLLISION, make_planner
from tests.test_planners import check_lattice_path

MAPS = Path(__file__).resolve().parents[1] / "maps"


def world(name: str):
    bundle = load_map(MAPS / f"{name}.yaml")
    return bundle, Costmap.from_bundle(bundle)


@pytest.fixture(scope="module")
def lattice():
    return make_planner("lattice")


def check(res, start, goal, cm):
    grid = cm.geometry.copy()
    lethal = cm.lethal_mask()
    grid.data[lethal] = 100
    p = check_lattice_path(res, goal, grid, start)
    assert not FootprintChecker(lethal, cm.resolution, cm.origin).collides_many(p).any()
    return p


def test_institute_door_lattice_passes_navfn_does_not(lattice):
    b, cm = world("institute_floor")
    s, g = b.station("corridor_west"), b.station("lab_goal")
    r = lattice.plan(s, g, cm, time_budget_s=5.0)
    p = check(r, s, g, cm)
    door = b.station("door_south")
    assert np.any(np.hypot(p[:, 0] - door.x, p[:, 1] - (door.y + 1.35)) < 0.5)  # through the door
    safe = make_planner("navfn", robot_radius_m=circumscribed_radius()).plan(s, g, cm)
    assert not safe.ok and safe.reason in (NO_PATH, START_IN_COLLISION)
    # with Nav2's radius (half the chassis width) the circle passes; whether the forklift can
    # follow is for the scenarios to show (docs/evaluation.md), not this planner test
    assert make_planner("navfn").plan(s, g, cm).ok


def test_test_room_turning_manoeuvre_backs_out(lattice):
    _, cm = world("test_room")
    s, g = Pose2D(-0.1, -1.35, math.pi), Pose2D(2.9, 1.2, math.pi / 2)  # scenario 6.2.1.5
    r = lattice.plan(s, g, cm, time_budget_s=5.0)
    p = check(r, s, g, cm)
    moving = p[1:, 3][p[1:, 3] != 0]
    assert moving[0] == -1.0, "it must back out of the lane first"


@pytest.mark.parametrize("goal_name", ["bay_1_dock", "rack_2", "shelf_3", "charger"])
def test_service_station_docking(lattice, goal_name):
    b, cm = world("service_station")
    s, g = b.station("start"), b.station(goal_name)
    r = lattice.plan(s, g, cm, docking=True, time_budget_s=5.0)
    p = check(r, s, g, cm)
    tail = p[int(r.path.info["approach_start_index"]):]
    np.testing.assert_allclose(tail[:, 2], g.yaw, atol=1e-9)
    gear = 1.0 if goal_name != "charger" else -1.0  # the charger is backed into (wall behind it)
    assert np.all(tail[1:, 3] == gear)


def test_warehouse_across(lattice):
    b, cm = world("warehouse")
    s, g = b.station("start"), b.station("goal_far")
    r = lattice.plan(s, g, cm, time_budget_s=10.0)
    check(r, s, g, cm)
    assert r.path.length_m > 40.0
