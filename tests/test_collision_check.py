"""FootprintChecker: conservative (no false negatives) and tight (false positives only within the
documented half-cell slack) against a brute-force test of the real footprint's area."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.footprint import circumscribed_radius, footprint_parts, sample_footprint_points
from robot.geometry import Pose2D
from robot.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from robot.nav.collision import FootprintChecker, inscribed_radius

PTS = sample_footprint_points(spacing_m=0.004)


def brute_force(lethal, res, origin, pose, outside_lethal=True, dilate=0.0):
    """Does the footprint (optionally grown by ``dilate``) touch a lethal cell? Dense point test."""
    pts = PTS
    if dilate > 0:
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.column_stack([np.cos(ang), np.sin(ang)])
        pts = np.vstack([pts] + [pts + dilate * f * r for r in ring for f in (0.5, 1.0)])
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    wx = x + c * pts[:, 0] - s * pts[:, 1]
    wy = y + s * pts[:, 0] + c * pts[:, 1]
    dx, dy = wx - origin.x, wy - origin.y
    co, so = math.cos(origin.yaw), math.sin(origin.yaw)
    col = np.floor((co * dx + so * dy) / res).astype(int)
    row = np.floor((-so * dx + co * dy) / res).astype(int)
    h, w = lethal.shape
    out = (col < 0) | (row < 0) | (col >= w) | (row >= h)
    if out.any() and outside_lethal:
        return True
    return bool(lethal[row[~out], col[~out]].any())


@pytest.mark.parametrize("res,origin,outside", [
    (0.05, Pose2D(), True),
    (0.03, Pose2D(-1.0, 2.0, 0.3), True),
    (0.05, Pose2D(0.5, -0.2, -2.0), False),
])
def test_no_false_negatives_and_slack_bounded(res, origin, outside):
    rng = np.random.default_rng(7)
    h, w = 120, 130
    lethal = rng.random((h, w)) < 0.002
    checker = FootprintChecker(lethal, res, origin, outside_is_lethal=outside)
    n = 1500
    g = np.column_stack([rng.uniform(0, w * res, n), rng.uniform(0, h * res, n), rng.uniform(-4, 4, n)])
    c, s = math.cos(origin.yaw), math.sin(origin.yaw)
    poses = np.column_stack([origin.x + c * g[:, 0] - s * g[:, 1], origin.y + s * g[:, 0] + c * g[:, 1],
                             g[:, 2] + origin.yaw])
    got = checker.collides_many(poses)
    truth = np.array([brute_force(lethal, res, origin, p, outside) for p in poses])
    assert truth.any() and (~truth).any()
    assert not (truth & ~got).any(), "false negative: a real collision was reported free"
    # every false positive is a real collision of the footprint grown by the documented slack
    slack = checker.masks.dilation_m + 0.006
    for p in poses[got & ~truth]:
        assert brute_force(lethal, res, origin, p, outside, dilate=slack)
    # the single-pose call agrees with the batch
    for i in range(0, n, 97):
        assert checker.collides(*poses[i]) == got[i]


def test_full_area_not_just_edges_and_tines():
    """An obstacle cell inside the chassis (not on its outline) and one under a tine are hits;
    one in the gap between the tines is free."""
    res = 0.02
    grid = OccupancyGrid.empty(6.0, 6.0, res)
    pose = (3.0, 3.0, 0.0)
    probe = {"chassis": (-0.4, 0.0), "tine": (0.6, 0.2), "gap": (0.5, 0.0)}
    results = {}
    for name, (px, py) in probe.items():
        g = grid.copy()
        col, row = g.world_to_cell(pose[0] + px, pose[1] + py)
        g.data[row, col] = OCCUPIED
        results[name] = FootprintChecker.from_grid(g).collides(*pose)
    assert results == {"chassis": True, "tine": True, "gap": False}


def test_heading_matters_and_rotation_is_exact_at_any_angle():
    """A post 0.8 m ahead of base_link: hit when the forks point at it, free when turned away."""
    res = 0.02
    grid = OccupancyGrid.empty(6.0, 6.0, res)
    col, row = grid.world_to_cell(3.0 + 0.65 * math.cos(1.1) - 0.2 * math.sin(1.1),
                                  3.0 + 0.65 * math.sin(1.1) + 0.2 * math.cos(1.1))
    grid.data[row, col] = OCCUPIED
    ch = FootprintChecker.from_grid(grid)
    assert ch.collides(3.0, 3.0, 1.1)  # left tine over the post
    assert not ch.collides(3.0, 3.0, 1.1 + math.pi / 2)
    # and the batch result matches brute force over a fine sweep of headings
    yaws = np.linspace(-math.pi, math.pi, 721)
    poses = np.column_stack([np.full_like(yaws, 3.0), np.full_like(yaws, 3.0), yaws])
    got = ch.collides_many(poses)
    truth = np.array([brute_force(ch.lethal, res, grid.origin, p) for p in poses])
    assert not (truth & ~got).any()
    assert got.sum() <= truth.sum() + 20  # within the slack: a few extra degrees at each edge


def test_unknown_is_lethal_by_default_and_outside_map():
    grid = OccupancyGrid.empty(4.0, 4.0, 0.05)
    grid.data[:, 70:] = UNKNOWN
    assert FootprintChecker.from_grid(grid).collides(2.8, 2.0, 0.0)
    assert not FootprintChecker.from_grid(grid, unknown_is_lethal=False).collides(2.8, 2.0, 0.0)
    assert FootprintChecker.from_grid(grid).collides(0.3, 2.0, 0.0)  # tail beyond the map edge
    assert not FootprintChecker.from_grid(grid, outside_is_lethal=False).collides(0.3, 2.0, 0.0)


def test_margin_grows_the_footprint():
    grid = OccupancyGrid.empty(4.0, 4.0, 0.02)
    col, row = grid.world_to_cell(2.0, 2.0 + 0.31 + 0.05)  # 5 cm beside the chassis' side
    grid.data[row, col] = OCCUPIED
    assert not FootprintChecker.from_grid(grid).collides(2.0, 2.0, 0.0)
    assert FootprintChecker.from_grid(grid, margin_m=0.08).collides(2.0, 2.0, 0.0)


def test_radii_and_any_collision():
    assert inscribed_radius() == pytest.approx(0.10)
    assert circumscribed_radius() == pytest.approx(max(np.hypot(*p.T).max() for p in footprint_parts()))
    grid = OccupancyGrid.empty(6.0, 3.0, 0.05)
    grid.data[:, 100] = OCCUPIED  # wall at x = 5.0
    ch = FootprintChecker.from_grid(grid)
    xs = np.linspace(1.5, 4.8, 50)
    sweep = np.column_stack([xs, np.full_like(xs, 1.5), np.zeros_like(xs)])
    assert ch.any_collision(sweep)
    assert not ch.any_collision(sweep[:10])


def test_bad_input_refused():
    with pytest.raises(ValueError, match="bool"):
        FootprintChecker(np.zeros((4, 4), dtype=np.int8), 0.05)
    with pytest.raises(ValueError, match="resolution"):
        FootprintChecker(np.zeros((4, 4), dtype=bool), 0.0)
    ch = FootprintChecker(np.zeros((40, 40), dtype=bool), 0.05)
    with pytest.raises(ValueError, match="shape"):
        ch.collides_many(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        ch.collides_many(np.array([[np.nan, 0.0, 0.0]]))


def test_incremental_distance_field_matches_full_transform():
    from robot.nav.collision import distance_field, update_distance_field

    rng = np.random.default_rng(11)
    res = 0.05
    old = rng.random((160, 220)) < 0.003
    d_old = distance_field(old, res)
    for _ in range(3):
        new = old.copy()
        r, c = rng.integers(0, 160), rng.integers(0, 220)
        new[max(r - 3, 0): r + 3, max(c - 2, 0): c + 2] ^= True  # add or remove a small obstacle
        got = update_distance_field(old, d_old, new, res, exact_m=1.0)
        want = distance_field(new, res)
        near = want <= 1.0
        np.testing.assert_allclose(got[near], want[near])
        assert np.all(got[~near] > 1.0)
    # and a checker updated this way gives the same answers as one built from scratch
    base = FootprintChecker(old, res)
    new = old.copy()
    new[60:70, 100:104] = True
    upd, full = base.updated(new), FootprintChecker(new, res)
    poses = np.column_stack([rng.uniform(0, 11, 3000), rng.uniform(0, 8, 3000), rng.uniform(-3, 3, 3000)])
    assert np.array_equal(upd.collides_many(poses), full.collides_many(poses))
