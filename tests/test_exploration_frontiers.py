"""Frontier detection, view-pose selection, the explorer's decisions and the map/trajectory
scores of ``forklift sim explore``: pure, on small hand-made grids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from robot.nav.collision import FootprintChecker
from robot.nav.explorer import COMPLETE, STUCK, TIME_LIMIT, Explorer, ExplorerConfig
from robot.nav.frontiers import (
    FrontierConfig,
    advance_pose,
    find_frontiers,
    frontier_mask,
    information_gain,
    mark_swept_free,
    travel_cost,
    view_candidates,
)
from robot.runtime.exploration_mode import no_return_free
from robot.scenario.map_score import ate_rmse, reachable_free, score_map, true_world_grid
from robot.slam.logs import ScanRecord

RES = 0.05


def room(width_m: float = 10.0, height_m: float = 6.0) -> OccupancyGrid:
    """A walled room (0.1 m walls), everything inside free, nothing outside."""
    g = OccupancyGrid.empty(width_m + 1.0, height_m + 1.0, RES, value=UNKNOWN, origin=Pose2D(-0.5, -0.5))
    g.fill_polygon(np.array([[-0.1, -0.1], [width_m + 0.1, -0.1], [width_m + 0.1, height_m + 0.1],
                             [-0.1, height_m + 0.1]]), OCCUPIED)
    g.fill_polygon(np.array([[0, 0], [width_m, 0], [width_m, height_m], [0, height_m]]), FREE)
    return g


def known_up_to(truth: OccupancyGrid, x_max: float) -> OccupancyGrid:
    """The room as seen so far: everything east of ``x_max`` unknown."""
    g = truth.copy()
    rr, cc = np.mgrid[:g.height, :g.width]
    x, _ = g.cell_to_world(cc, rr)
    g.data[x > x_max] = UNKNOWN
    return g


def test_frontier_is_the_free_edge_towards_unknown_space_and_walls_are_not_one():
    truth = room()
    seen = known_up_to(truth, 4.0)
    mask = frontier_mask(seen)
    rr, cc = np.nonzero(mask)
    x, y = seen.cell_to_world(cc, rr)
    assert np.all(np.abs(x - 3.975) < 0.03), "frontier cells lie on the last known column"
    assert y.min() > -0.01 and y.max() < 6.01
    fronts = find_frontiers(seen)
    assert len(fronts) == 1
    assert fronts[0].length_m == pytest.approx(6.0, abs=0.1)
    assert fronts[0].centroid[0] == pytest.approx(3.975, abs=0.03)
    assert frontier_mask(truth).sum() == 0, "a fully seen walled room has no frontier"


def test_short_frontiers_are_dropped():
    truth = room()
    seen = truth.copy()
    c, r = seen.world_to_cell(5.0, 3.0)
    seen.data[r - 1:r + 2, c - 1:c + 2] = UNKNOWN  # a 3 x 3 cell hole, ringed by 12 frontier cells
    assert frontier_mask(seen).sum() == 12
    assert find_frontiers(seen, FrontierConfig(min_frontier_m=0.7)) == []
    assert len(find_frontiers(seen, FrontierConfig(min_frontier_m=0.1))) == 1


def test_travel_cost_goes_round_walls_and_not_through_unknown():
    truth = room()
    # a partition with a 1.2 m gap at the top: x in [4.9, 5.1], y in [0, 4.8]
    truth.fill_polygon(np.array([[4.9, -0.1], [5.1, -0.1], [5.1, 4.8], [4.9, 4.8]]), OCCUPIED)
    cost = travel_cost(truth, Pose2D(2.0, 1.0))
    c, r = truth.world_to_cell(8.0, 1.0)
    straight = 6.0
    assert np.isfinite(cost[r, c])
    assert cost[r, c] > straight + 5.0, "the path goes up round the partition"
    seen = known_up_to(truth, 4.0)
    cost2 = travel_cost(seen, Pose2D(2.0, 1.0))
    c2, r2 = seen.world_to_cell(3.8, 1.0)
    assert not np.isfinite(cost2[r2, c2]), "cells next to unknown space are not travelled"


def test_view_pose_is_reachable_faces_the_frontier_and_fits_the_footprint_in_known_space():
    truth = room()
    seen = known_up_to(truth, 4.0)
    robot = Pose2D(1.5, 3.0, 0.0)
    cands = view_candidates(seen, robot, find_frontiers(seen))
    assert len(cands) == 1
    best = cands[0]
    cfg = FrontierConfig()
    dist_to_front = 3.975 - best.pose.x
    assert cfg.view_min_m - 0.05 <= dist_to_front <= cfg.view_max_m + 0.05
    assert abs(best.pose.yaw) < math.radians(61), "faces (roughly) east, towards the frontier"
    check = FootprintChecker.from_grid(seen, unknown_is_lethal=True)
    assert not check.collides(best.pose.x, best.pose.y, best.pose.yaw)
    assert best.pose.distance_to(robot) >= cfg.min_move_m - 0.05, "not where it stands (it sees from there)"
    assert best.gain_m2 > 5.0, "it would see a good part of the unknown half"
    assert best.path_m == pytest.approx(math.hypot(best.pose.x - robot.x, best.pose.y - robot.y), rel=0.15)


def test_gain_is_stopped_by_walls():
    truth = room()
    seen = known_up_to(truth, 4.0)
    g_open = information_gain(seen, 3.0, 3.0)
    walled = seen.copy()
    walled.fill_polygon(np.array([[3.5, -0.1], [3.6, -0.1], [3.6, 6.1], [3.5, 6.1]]), OCCUPIED)
    assert information_gain(walled, 3.0, 3.0) < 0.05 * g_open


def test_a_gap_too_narrow_for_the_forklift_is_looked_through_not_driven_through():
    truth = room(10.0, 6.0)
    # wall at x = 5 with a 0.5 m gap (the chassis is 0.62 m wide); the far side unknown beyond 5.6
    truth.fill_polygon(np.array([[4.9, -0.1], [5.1, -0.1], [5.1, 2.75], [4.9, 2.75]]), OCCUPIED)
    truth.fill_polygon(np.array([[4.9, 3.25], [5.1, 3.25], [5.1, 6.1], [4.9, 6.1]]), OCCUPIED)
    seen = known_up_to(truth, 5.6)
    fronts = find_frontiers(seen)
    assert fronts, "the frontier behind the gap is seen"
    cands = view_candidates(seen, Pose2D(2.0, 3.0), fronts)
    assert cands and all(c.pose.x < 4.9 - 0.3 for c in cands), "view poses stay on the robot's side"
    assert all(abs(c.pose.y - 3.0) < 0.6 for c in cands), "in line with the gap, to see through it"
    # nothing to see through the gap any more: explored as far as the forklift can go
    beyond = truth.copy()
    rr, cc = np.mgrid[:beyond.height, :beyond.width]
    x, _ = beyond.cell_to_world(cc, rr)
    beyond.data[(x > 5.1) & (beyond.data == FREE)] = UNKNOWN
    beyond.data[(x > 5.1) & (x < 9.0)] = FREE  # seen through the gap up to x = 9
    ex = Explorer(0.0)
    d = ex.decide(beyond, Pose2D(2.0, 3.0), 1.0)
    assert d.goal is None and d.outcome == COMPLETE, d


def test_explorer_prefers_the_near_frontier_blacklists_failures_and_ends():
    truth = room(14.0, 6.0)
    seen = truth.copy()
    rr, cc = np.mgrid[:seen.height, :seen.width]
    x, _ = seen.cell_to_world(cc, rr)
    seen.data[(x < 2.0) | (x > 12.0)] = UNKNOWN  # two frontiers: x = 2 and x = 12
    ex = Explorer(0.0, ExplorerConfig(max_failures=3))
    robot = Pose2D(9.5, 3.0, 0.0)
    d = ex.decide(seen, robot, 1.0)
    assert d.goal is not None and d.goal.x > 8.0, "the east frontier is nearer"
    ex.goal_done(False, "no plan")
    d2 = ex.decide(seen, robot, 2.0)
    assert d2.goal is not None and d2.goal.distance_to(d.goal) > 0.6, "the failed pose is not tried again"
    ex.goal_done(True)
    assert ex.failures == 0
    d3 = ex.decide(truth, robot, 3.0)
    assert d3.outcome == COMPLETE and d3.goal is None
    assert ex.decide(seen, robot, 4.0).outcome == COMPLETE, "an ended exploration stays ended"


def test_explorer_time_limit_and_stuck():
    truth = room()
    seen = known_up_to(truth, 4.0)
    ex = Explorer(10.0, ExplorerConfig(time_limit_s=5.0))
    assert ex.decide(seen, Pose2D(1.5, 3.0), 12.0).goal is not None
    assert ex.decide(seen, Pose2D(1.5, 3.0), 15.0).outcome == TIME_LIMIT
    ex2 = Explorer(0.0, ExplorerConfig(max_failures=2))
    for _ in range(2):
        assert ex2.decide(seen, Pose2D(1.5, 3.0), 1.0).goal is not None
        ex2.goal_done(False, "stuck: no motion")
    assert ex2.outcome == STUCK and "stuck: no motion" in ex2.reason


def test_map_scores_perfect_partial_shifted():
    truth = room()
    start = Pose2D(1.0, 1.0)
    s = score_map(truth, truth, start)
    assert s.coverage == pytest.approx(1.0)
    assert s.occupied_f1 == pytest.approx(1.0)
    half = known_up_to(truth, 5.0)
    sh = score_map(half, truth, start)
    assert sh.coverage == pytest.approx(0.5, abs=0.02)
    assert sh.occupied_precision == pytest.approx(1.0)
    assert 0.4 < sh.occupied_recall < 0.65
    # shifted by one cell: still matched; by four cells: walls no longer match
    one = OccupancyGrid(truth.data, RES, Pose2D(truth.origin.x + RES, truth.origin.y))
    assert score_map(one, truth, start).occupied_f1 == pytest.approx(1.0)
    four = OccupancyGrid(truth.data, RES, Pose2D(truth.origin.x + 4 * RES, truth.origin.y))
    assert score_map(four, truth, start).occupied_f1 < 0.7  # the walls across the shift still match


def test_obstacles_count_as_occupied_and_sealed_space_as_no_free_area():
    truth = room()
    box = np.array([[6.0, 2.0], [7.0, 2.0], [7.0, 3.0], [6.0, 3.0]])
    world = true_world_grid(truth, [box])
    free = reachable_free(world, Pose2D(1.0, 1.0))
    c, r = world.world_to_cell(6.5, 2.5)
    assert not free[r, c]
    # the drawn map without the box: the box's cells are no free area it covers, and its walls are missed
    s = score_map(truth, world, Pose2D(1.0, 1.0))
    assert s.coverage == pytest.approx(1.0)
    assert s.occupied_recall < 1.0
    with pytest.raises(ValueError, match="not on a free cell"):
        reachable_free(world, Pose2D(6.5, 2.5))


def test_ate_after_rigid_alignment():
    t = np.linspace(0, 2 * math.pi, 50)
    ref = np.column_stack([3 * np.cos(t), 2 * np.sin(t)])
    a = 0.3
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    est = ref @ rot.T + [5.0, -1.0]
    assert ate_rmse(est, ref) == pytest.approx(0.0, abs=1e-9)
    noisy = est + np.random.default_rng(1).normal(0, 0.02, est.shape)
    assert 0.01 < ate_rmse(noisy, ref) < 0.03
    with pytest.raises(ValueError):
        ate_rmse(est[:3], ref)


def test_swept_footprint_is_free_but_walls_stay():
    g = OccupancyGrid.empty(4.0, 3.0, RES, value=UNKNOWN)
    g.fill_polygon(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.1], [0.0, 0.1]]), OCCUPIED)
    out = mark_swept_free(g, [Pose2D(2.0, 0.6, 0.0)])
    assert out.value_at(2.0, 0.6) == FREE and out.value_at(1.2, 0.6) == FREE, "under the chassis (to -0.85 m)"
    assert out.value_at(2.0, 1.2) == UNKNOWN, "beside the robot: not swept"
    assert out.value_at(2.0, 0.05) == OCCUPIED
    assert g.value_at(2.0, 0.6) == UNKNOWN, "the input is not changed"


def test_no_return_beams_clear_unknown_cells_only():
    g = OccupancyGrid.empty(12.0, 4.0, RES, value=UNKNOWN)
    r, c = 40, 100  # a known wall cell on the beam straight ahead... is left occupied
    g.data[r, c] = OCCUPIED
    g.data[r, 30] = FREE
    angles = np.linspace(-0.05, 0.05, 11)
    rec = ScanRecord(timestamp=0.0, ranges=np.full(11, 8.0), angle_min=float(angles[0]),
                     angle_increment=float(angles[1] - angles[0]), range_max=8.0, odom=Pose2D())
    out = no_return_free(g, [rec], [Pose2D(1.0, 2.025, 0.0)])
    assert out.value_at(6.0, 2.025) == FREE and out.value_at(8.9, 2.025) == FREE
    assert out.value_at(9.2, 2.025) == UNKNOWN, "not beyond the laser's range"
    assert out.data[r, c] == OCCUPIED
    assert out.value_at(6.0, 3.5) == UNKNOWN, "not beside the beams"
    hit = ScanRecord(timestamp=0.0, ranges=np.full(11, 3.0), angle_min=float(angles[0]),
                     angle_increment=float(angles[1] - angles[0]), range_max=8.0, odom=Pose2D())
    assert np.array_equal(no_return_free(g, [hit], [Pose2D(1.0, 2.025, 0.0)]).data, g.data), \
        "returns are the map's business"


def test_advance_moves_straight_ahead_only_into_known_free_space():
    truth = room()
    seen = known_up_to(truth, 3.0)
    robot = Pose2D(1.0, 3.0, 0.0)
    ahead = advance_pose(seen, robot)
    assert ahead is not None and ahead.yaw == 0.0 and ahead.y == pytest.approx(3.0)
    assert ahead.x == pytest.approx(2.0), "1 m ahead: forks at 2.7 m, still in known space"
    assert advance_pose(known_up_to(truth, 1.9), robot) is None or \
        advance_pose(known_up_to(truth, 1.9), robot).x + 0.70 < 1.9
