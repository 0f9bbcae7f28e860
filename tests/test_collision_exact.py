"""FootprintChecker's exact decision near walls of real maps, against an independent reference.

The reference below shares nothing with the kernel but the footprint's definition: it transforms
the parts to the grid frame, collects every lethal cell within reach, and decides overlap by
separating axes over both shapes' edge normals (numpy, brute force), and clearance as the smallest
vertex-to-edge distance between separated shapes. The checker must never call an overlapping pose
free, and must not refuse a pose that clears every lethal cell by 1 cm or more."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.footprint import footprint_parts
from robot.mapfile import load_map
from robot.nav.collision import FootprintChecker
from robot.nav.costmap import Costmap

MAPS = Path(__file__).resolve().parents[1] / "maps"
REACH = 0.05  # metres around the footprint searched for lethal cells (clearance beyond is "far")


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p (..., 2) to segments a-b (..., 2), broadcast."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.hypot(*np.moveaxis(a + ab * t[..., None] - p, -1, 0))


def reference(lethal: np.ndarray, res: float, pose_grid: tuple[float, float, float], margin: float = 0.0,
              outside_lethal: bool = True) -> tuple[bool, float]:
    """(overlaps, clearance in metres, capped at REACH) of the footprint's rectangles, each grown
    by ``margin`` on every side, at a grid-frame pose."""
    x, y, yaw = pose_grid
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    polys = []
    for part in footprint_parts():
        (x0, y0), (x1, y1) = part.min(axis=0) - margin, part.max(axis=0) + margin
        rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        polys.append(rect @ rot.T + [x, y])
    allv = np.vstack(polys)
    h, w = lethal.shape
    clearance = REACH
    if outside_lethal:
        border = np.minimum.reduce([allv[:, 0], allv[:, 1], w * res - allv[:, 0], h * res - allv[:, 1]])
        if border.min() <= 0:
            return True, 0.0
        clearance = min(clearance, float(border.min()))
    lo = np.floor((allv.min(axis=0) - REACH) / res).astype(int)
    hi = np.floor((allv.max(axis=0) + REACH) / res).astype(int)
    rows, cols = np.nonzero(lethal[max(lo[1], 0): hi[1] + 1, max(lo[0], 0): hi[0] + 1])
    if len(rows) == 0:
        return False, clearance
    cx = (cols + max(lo[0], 0)) * res
    cy = (rows + max(lo[1], 0)) * res
    cells = np.stack([np.column_stack([cx, cy]), np.column_stack([cx + res, cy]),
                      np.column_stack([cx + res, cy + res]), np.column_stack([cx, cy + res])], axis=1)
    for poly in polys:
        edges = np.roll(poly, -1, axis=0) - poly
        axes = np.vstack([np.column_stack([edges[:, 1], -edges[:, 0]]), [[1.0, 0.0], [0.0, 1.0]]])
        pp = poly @ axes.T  # (4, n_axes)
        pc = cells @ axes.T  # (n_cells, 4, n_axes)
        separated = ((pc.min(axis=1) > pp.max(axis=0)) | (pc.max(axis=1) < pp.min(axis=0))).any(axis=1)
        if not separated.all():
            return True, 0.0
        # separated convex shapes: the distance is reached at a vertex of one and an edge of the other
        nxt = np.roll(cells, -1, axis=1)
        d1 = _seg_dist(poly[None, :, None, :], cells[:, None, :, :], nxt[:, None, :, :])
        d2 = _seg_dist(cells[:, :, None, :], poly[None, None, :, :], np.roll(poly, -1, axis=0)[None, None])
        clearance = min(clearance, float(d1.min()), float(d2.min()))
    return False, clearance


@lru_cache(maxsize=4)
def _site(name: str) -> tuple[FootprintChecker, np.ndarray]:
    """The checker of a real map and the free cells whose centre is 0.5-1 m from a lethal cell
    (the footprint reaches 0.1-0.91 m from base_link: from there it comes near walls)."""
    cm = Costmap.from_bundle(load_map(MAPS / f"{name}.yaml"))
    checker = FootprintChecker(np.asarray(cm.lethal_mask(), dtype=bool), cm.resolution, cm.origin)
    rows, cols = np.nonzero((checker.clearance > 0.5) & (checker.clearance < 1.0))
    return checker, np.column_stack([rows, cols])


def _near_wall_poses(checker: FootprintChecker, cells: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pick = cells[rng.integers(0, len(cells), n)]
    res = checker.resolution
    return np.column_stack([(pick[:, 1] + rng.random(n)) * res, (pick[:, 0] + rng.random(n)) * res,
                            rng.uniform(-math.pi, math.pi, n)])


def _grid_to_map(checker: FootprintChecker, g: np.ndarray) -> np.ndarray:
    o = checker.origin
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    return np.column_stack([o.x + c * g[:, 0] - s * g[:, 1], o.y + s * g[:, 0] + c * g[:, 1],
                            g[:, 2] + o.yaw])


@pytest.mark.parametrize("name", ["institute_floor", "service_station"])
def test_exact_near_walls_no_false_free_and_free_poses_with_1cm_not_refused(name):
    checker, cells = _site(name)
    g = _near_wall_poses(checker, cells, 10000, seed=3)
    ref = np.array([reference(checker.lethal, checker.resolution, tuple(p)) for p in g])
    near = ref[:, 1] < REACH  # the footprint overlaps a lethal cell or comes within 5 cm of one
    g, ref = g[near], ref[near]
    got = checker.collides_many(_grid_to_map(checker, g))
    overlap = ref[:, 0] > 0
    roomy = ~overlap & (ref[:, 1] >= 0.01)
    assert overlap.sum() > 300 and roomy.sum() > 300  # the sample has both kinds near walls
    assert not (overlap & ~got).any(), "a pose overlapping a lethal cell was called free"
    false_collides = (got & roomy).mean() / roomy.mean()
    assert false_collides <= 0.005, f"{false_collides:.2%} of free poses with >= 1 cm clearance refused"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(i=st.integers(0, 10**9), fx=st.floats(0, 1), fy=st.floats(0, 1),
       yaw=st.floats(-math.pi, math.pi), swept=st.booleans())
def test_exact_decision_property_near_institute_walls(i, fx, fy, yaw, swept):
    """Any pose near a wall, with or without the planners' swept-motion margin (half a cell)."""
    base, cells = _site("institute_floor")
    res = base.resolution
    margin = 0.5 * res if swept else 0.0
    checker = base.with_margin(margin) if swept else base
    r, c = cells[i % len(cells)]
    g = ((c + fx) * res, (r + fy) * res, yaw)
    overlaps, clearance = reference(base.lethal, res, g, margin)
    got = checker.collides(*_grid_to_map(base, np.array([g]))[0])
    if overlaps:
        assert got, f"overlapping pose {g} called free"
    elif clearance >= 0.01:
        assert not got, f"pose {g} with {clearance * 100:.1f} cm clearance refused"


def test_reference_agrees_with_hand_cases():
    """The reference itself: a cell 1 cm beside the chassis' side is clear by 1 cm; 1 cm inside, a hit."""
    res = 0.05
    lethal = np.zeros((80, 80), dtype=bool)
    lethal[50, 40] = True  # the square [2.0, 2.05] x [2.5, 2.55]
    hit, _ = reference(lethal, res, (2.0, 2.5 - 0.31 + 0.01, 0.0))
    free, clr = reference(lethal, res, (2.0, 2.5 - 0.31 - 0.01, 0.0))
    assert hit and not free and clr == pytest.approx(0.01)
    assert reference(lethal, res, (2.0, 2.5 - 0.31 - 0.02, 0.0), margin=0.025)[0]


def test_conservative_masks_alone_refuse_free_poses_the_exact_test_accepts():
    """Why the exact stage exists: the masks alone (``exact=False``) refuse a few % of the free
    near-wall poses, the exact checker none of those with >= 1 cm clearance."""
    checker, cells = _site("institute_floor")
    cons = FootprintChecker(checker.lethal, checker.resolution, checker.origin, exact=False)
    g = _near_wall_poses(checker, cells, 4000, seed=5)
    poses = _grid_to_map(checker, g)
    ref = [reference(checker.lethal, checker.resolution, tuple(p)) for p in g]
    roomy = np.array([not o and 0.01 <= c < REACH for o, c in ref])
    assert cons.collides_many(poses)[roomy].mean() > 0.01
    assert not checker.collides_many(poses)[roomy].any()
