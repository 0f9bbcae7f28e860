"""Global planners on synthetic maps: what navfn and lattice can and cannot do for this forklift.

Every lattice path is checked pose by pose with an independent FootprintChecker (no margin),
for exact goal poses, for kinematic feasibility (no sideways motion of base_link, pivots only in
place, curvature within the steering the planner allows) and for the thesis' door behaviour.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.footprint import circumscribed_radius
from robot.geometry import Pose2D, wrap_angle, wrap_angles
from robot.grid import OCCUPIED, OccupancyGrid
from robot.nav.collision import FootprintChecker
from robot.nav.planners import (
    GOAL_IN_COLLISION,
    NO_PATH,
    START_IN_COLLISION,
    TIMEOUT,
    PlanResult,
    available_planners,
    make_planner,
)
from robot.params import DEFAULT_PARAMS

RES = 0.05


def box(grid: OccupancyGrid, x0: float, y0: float, x1: float, y1: float) -> None:
    grid.fill_polygon(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), OCCUPIED)


def walls(grid: OccupancyGrid, t: float = 0.1) -> None:
    w, h = grid.size_m
    box(grid, 0, 0, w, t)
    box(grid, 0, h - t, w, h)
    box(grid, 0, 0, t, h)
    box(grid, w - t, 0, w, h)


def corridor_map() -> OccupancyGrid:
    g = OccupancyGrid.empty(10.0, 2.2, RES)
    walls(g)
    return g


def door_map(door_m: float = 0.90, corridor_m: float = 1.6) -> OccupancyGrid:
    """A corridor (1.6 m: y 0.1..1.7) under a lab (to y = 6 + shift), joined by a door in a 0.1 m wall."""
    shift = corridor_m - 1.6
    g = OccupancyGrid.empty(8.0, 6.0 + shift, RES)
    walls(g)
    box(g, 0.0, 1.7 + shift, 3.6, 1.8 + shift)
    box(g, 3.6 + door_m, 1.7 + shift, 8.0, 1.8 + shift)
    return g


DOOR_START = Pose2D(1.2, 0.9, 0.0)  # in the corridor, driving along it
DOOR_GOAL = Pose2D(4.05, 3.6, math.radians(120))  # in the lab: the door is taken at an acute angle


def dead_end_map() -> OccupancyGrid:
    """A 1.3 m wide dead-end bay off an open room: no room to pivot (0.91 m swing radius) in it."""
    g = OccupancyGrid.empty(7.0, 5.0, RES)
    walls(g)
    box(g, 3.5, 0.0, 7.0, 1.85)  # below the bay
    box(g, 3.5, 3.15, 7.0, 5.0)  # above the bay
    return g


BAY_START = Pose2D(6.0, 2.5, 0.0)  # nose 0.2 m from the bay's end wall
BAY_GOAL = Pose2D(1.5, 2.5, math.pi)  # back in the room, turned round


@pytest.fixture(scope="module")
def lattice():
    return make_planner("lattice")


def check_lattice_path(res: PlanResult, goal: Pose2D, grid: OccupancyGrid, start: Pose2D) -> np.ndarray:
    assert res.ok, res.reason
    p = res.path.poses
    # start and goal exactly met
    np.testing.assert_allclose(p[0, :3], start.as_tuple(), atol=1e-9)
    assert abs(p[-1, 0] - goal.x) < 1e-9 and abs(p[-1, 1] - goal.y) < 1e-9
    assert abs(wrap_angle(p[-1, 2] - goal.yaw)) < 1e-9
    # every pose is collision-free for the real footprint (independent checker, no margin)
    checker = FootprintChecker.from_grid(grid)
    assert not checker.collides_many(p).any()
    # kinematic feasibility of every step
    d = np.diff(p[:, :3], axis=0)
    step = np.hypot(d[:, 0], d[:, 1])
    dyaw = wrap_angles(d[:, 2])
    dirs = p[1:, 3]
    assert set(np.unique(dirs)) <= {-1.0, 0.0, 1.0}
    piv = dirs == 0
    assert np.all(step[piv] < 1e-9), "a pivot moved base_link"
    mov = ~piv & (step > 1e-6)
    mid = p[:-1, 2][mov] + dyaw[mov] / 2  # a circular arc's chord points along the mean heading
    chord = np.arctan2(d[mov, 1], d[mov, 0])
    heading = np.where(dirs[mov] > 0, mid, mid + math.pi)
    assert np.abs(wrap_angles(chord - heading)).max() < 1e-3, "base_link slid sideways"
    # curvature within the steering the planner uses (tightest arc 0.86 m: 39 deg)
    kappa = np.abs(dyaw[mov]) / step[mov]
    phi = np.degrees(np.arctan(DEFAULT_PARAMS.wheelbase_m * kappa))
    assert phi.max() <= 40.0
    assert np.degrees(DEFAULT_PARAMS.steering_limit_rad) >= phi.max()
    assert res.path.length_m > 0 or np.any(piv)
    return p


def lattice_ok(grid, start, goal) -> bool:
    r = make_planner("lattice").plan(start, goal, grid, time_budget_s=5.0)
    if r.ok:
        check_lattice_path(r, goal, grid, start)
    return r.ok


def test_registry():
    assert {"navfn", "lattice"} <= set(available_planners())
    assert make_planner("navfn").name == "navfn"
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("carrot")
    with pytest.raises(ValueError, match="unknown lattice option"):
        make_planner("lattice", heading_bin=72)
    with pytest.raises(ValueError, match="start"):
        make_planner("lattice").plan(Pose2D(math.nan, 0, 0), Pose2D(), corridor_map())


def test_straight_corridor_both_planners(lattice):
    g = corridor_map()
    s, goal = Pose2D(1.2, 1.1, 0.0), Pose2D(8.8, 1.1, 0.0)
    r = lattice.plan(s, goal, g)
    p = check_lattice_path(r, goal, g, s)
    assert r.path.cusps == 0 and np.all(p[1:, 3] == 1.0)
    assert r.path.length_m == pytest.approx(7.6, abs=0.01)
    n = make_planner("navfn").plan(s, goal, g)
    assert n.ok and n.path.length_m == pytest.approx(7.6, abs=0.1)


def test_door_at_acute_angle_lattice_succeeds(lattice):
    g = door_map()
    r = lattice.plan(DOOR_START, DOOR_GOAL, g, time_budget_s=5.0)
    p = check_lattice_path(r, DOOR_GOAL, g, DOOR_START)
    assert r.stats["expansions"] > 0  # a real search, not one analytic shot
    # it really went through the door
    crossing = p[(p[:, 1] > 1.7) & (p[:, 1] < 1.8)]
    assert len(crossing) and np.all((crossing[:, 0] > 3.6) & (crossing[:, 0] < 4.5))


def test_navfn_fails_at_the_door_as_in_the_thesis():
    g = door_map()
    safe = make_planner("navfn", robot_radius_m=circumscribed_radius())  # the farthest footprint point
    assert safe.robot_radius_m == pytest.approx(math.hypot(0.85, 0.31), abs=0.01)
    # the circle does not even fit the 1.6 m corridor (thesis 6.2.1.1) ...
    r = safe.plan(DOOR_START, DOOR_GOAL, g)
    assert not r.ok and r.reason == START_IN_COLLISION
    # ... and with room on both sides the 90 cm door blocks it (thesis fig. 5.15)
    wide = door_map(corridor_m=2.4)
    r = safe.plan(Pose2D(1.5, 1.3, 0.0), Pose2D(4.05, 4.4, math.radians(120)), wide)
    assert not r.ok and r.reason == NO_PATH
    assert lattice_ok(wide, Pose2D(1.5, 1.3, 0.0), Pose2D(4.05, 4.4, math.radians(120)))
    # with Nav2's radius (inscribed in the outline: half the chassis width) or any circle small
    # enough to pass the door, the plan drives the real footprint into the walls
    for navfn in (make_planner("navfn"), make_planner("navfn", robot_radius_m=0.40, inflation_radius_m=0.2)):
        r2 = navfn.plan(DOOR_START, DOOR_GOAL, g)
        assert r2.ok
        assert FootprintChecker.from_grid(g).collides_many(r2.path.poses).any()
    assert make_planner("navfn").robot_radius_m == pytest.approx(0.31)


def test_turn_impossible_without_reversing(lattice):
    g = dead_end_map()
    checker = FootprintChecker.from_grid(g)
    assert not checker.collides(*BAY_START.as_tuple())
    # no pivot in place and no forward move is possible from the start
    yaws = np.linspace(0, 2 * math.pi, 73)
    assert checker.collides_many(np.column_stack([np.full(73, 6.0), np.full(73, 2.5), yaws])).any()
    assert checker.collides(6.3, 2.5, 0.0)
    r = lattice.plan(BAY_START, BAY_GOAL, g, time_budget_s=5.0)
    p = check_lattice_path(r, BAY_GOAL, g, BAY_START)
    assert p[1, 3] == -1.0, "the first move must be in reverse"
    assert np.any(p[:, 3] == -1.0)
    fwd_only = make_planner("lattice", allow_reverse=False)
    r2 = fwd_only.plan(BAY_START, BAY_GOAL, g, time_budget_s=5.0)
    assert not r2.ok and r2.reason == NO_PATH


def test_goal_met_exactly_from_many_starts(lattice):
    g = OccupancyGrid.empty(8.0, 8.0, RES)
    walls(g)
    box(g, 3.5, 2.0, 4.5, 6.0)  # a block in the middle
    rng = np.random.default_rng(3)
    checker = FootprintChecker.from_grid(g)
    done = 0
    while done < 6:
        s = Pose2D(*rng.uniform([1.2, 1.2, -3], [6.8, 6.8, 3]))
        goal = Pose2D(*rng.uniform([1.2, 1.2, -3], [6.8, 6.8, 3]))
        if checker.collides(*s.as_tuple()) or checker.collides(*goal.as_tuple()):
            continue
        r = lattice.plan(s, goal, g, time_budget_s=5.0)
        check_lattice_path(r, goal, g, s)
        done += 1


def test_docking_final_approach_is_straight_and_slow(lattice):
    g = OccupancyGrid.empty(8.0, 6.0, RES)
    walls(g)
    box(g, 6.9, 2.2, 7.9, 2.3)  # a station's side rails: the forks go in between
    box(g, 6.9, 3.7, 7.9, 3.8)
    start, goal = Pose2D(1.5, 1.5, math.pi / 2), Pose2D(7.1, 3.0, 0.0)
    r = lattice.plan(start, goal, g, docking=True, time_budget_s=5.0)
    p = check_lattice_path(r, goal, g, start)
    i = int(r.path.info["approach_start_index"])
    tail = p[i:]
    assert r.path.info["approach_speed_mps"] <= 0.2
    assert np.all(tail[1:, 3] == 1.0)
    np.testing.assert_allclose(tail[:, 2], goal.yaw, atol=1e-9)
    np.testing.assert_allclose(tail[:, 1], goal.y, atol=1e-9)
    assert np.all(np.diff(tail[:, 0]) > 0) and tail[0, 0] == pytest.approx(goal.x - 0.8)
    # no overshoot: nothing in the path goes beyond the goal along the approach line
    assert p[:, 0].max() <= goal.x + 1e-9


def test_failure_reasons(lattice):
    g = door_map()
    r = lattice.plan(Pose2D(0.3, 0.9, 0.0), DOOR_GOAL, g)  # tail through the west wall
    assert not r.ok and r.reason == START_IN_COLLISION
    r = lattice.plan(DOOR_START, Pose2D(3.7, 1.75, 0.0), g)
    assert r.reason == GOAL_IN_COLLISION
    closed = door_map(door_m=0.5)  # the forklift is 0.62 m wide
    r = lattice.plan(DOOR_START, DOOR_GOAL, closed, time_budget_s=5.0)
    assert r.reason == NO_PATH
    # a clock that jumps 10 s per reading: the search gives up after its first chunk
    t = iter(range(0, 10_000, 10))
    hard = make_planner("lattice", chunk_expansions=5)
    r = hard.plan(DOOR_START, DOOR_GOAL, door_map(), time_budget_s=15.0, clock=lambda: float(next(t)))
    assert r.reason == TIMEOUT and r.path is None


def test_cost_model_charges_gear_changes_steering_and_reverse():
    from robot.nav.planners.analytic import CostModel, pivot_straight_pivot

    cm = CostModel()
    fwd, _, _ = cm.sequence_cost([(1, 2.0, 0.0)], 0.0, 0, DEFAULT_PARAMS)
    assert fwd == pytest.approx(2.0 / cm.speed_mps)
    rev, _, _ = cm.sequence_cost([(-1, -2.0, 0.0)], 0.0, 0, DEFAULT_PARAMS)
    assert rev == pytest.approx(cm.reverse_weight * fwd)
    cusp, _, gear = cm.sequence_cost([(1, 1.0, 0.0), (-1, -1.0, 0.0)], 0.0, 0, DEFAULT_PARAMS)
    assert gear == -1
    assert cusp == pytest.approx((1.0 + cm.reverse_weight) / cm.speed_mps + cm.gear_change_s)
    # a pivot from straight: the wheel swings 90 deg (1.5 s) there and back
    piv, phi, _ = cm.sequence_cost([(0, 0.0, math.pi / 2), (1, 1.0, 0.0)], 0.0, 1, DEFAULT_PARAMS)
    l = DEFAULT_PARAMS.wheelbase_m
    assert piv == pytest.approx(l * math.pi / 2 / cm.speed_mps + 2 * 1.5 + 1.0 / cm.speed_mps)
    assert phi == 0.0
    # pivot-straight-pivot words end exactly at the goal heading
    for word in pivot_straight_pivot((0.0, 0.0, 0.0), (2.0, 1.0, 2.0)):
        assert wrap_angle(sum(s[2] for s in word)) == pytest.approx(2.0)


def test_heuristic_never_closes_a_place_the_forklift_fits():
    """The 2-D heuristic's passable cells are a relaxation: every collision-free pose's chassis
    centre lies in a passable cell (else the search would prune reachable states)."""
    from robot.nav.planners.heuristics import chassis_centre, obstacle_heuristic

    g = dead_end_map()
    checker = FootprintChecker.from_grid(g)
    dist, _, inv = obstacle_heuristic(checker, 1.5, 2.5, 0.1)
    cx, _ = chassis_centre(DEFAULT_PARAMS)
    rng = np.random.default_rng(5)
    n = 20000
    poses = np.column_stack([rng.uniform(0, 7, n), rng.uniform(0, 5, n), rng.uniform(-3.2, 3.2, n)])
    free = poses[~checker.collides_many(poses)]
    assert len(free) > 1000
    px = free[:, 0] + cx * np.cos(free[:, 2])
    py = free[:, 1] + cx * np.sin(free[:, 2])
    assert np.isfinite(dist[np.floor(py * inv).astype(int), np.floor(px * inv).astype(int)]).all()
    # and a 0.4 m door (0.62 m chassis, minus the quantisation slack of 1.5 cells) is closed in it
    narrow = FootprintChecker.from_grid(door_map(door_m=0.4))
    d2, _, inv2 = obstacle_heuristic(narrow, 4.0, 3.5, 0.1)
    assert not np.isfinite(d2[int(0.9 * inv2), int(1.2 * inv2)])


def test_navfn_path_shape():
    g = corridor_map()
    s, goal = Pose2D(1.2, 1.1, 0.5), Pose2D(8.8, 1.1, -1.0)
    p = make_planner("navfn").plan(s, goal, g).path.poses
    np.testing.assert_allclose(p[0, :3], s.as_tuple())
    np.testing.assert_allclose(p[-1, :3], goal.as_tuple(), atol=1e-9)
    assert p[1, 3] == 0.0 and p[-1, 3] == 0.0  # turns in place at start and goal, as navfn leaves it
    assert set(np.unique(p[:, 3])) == {0.0, 1.0}
