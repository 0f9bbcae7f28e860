"""Scoring a built map and trajectory against the simulator's truth (``forklift sim explore``).

- ``coverage``: the share of the true free area that the built map marks free. The true free
  area is the true map's free cells (less the scenario's obstacles) connected to the start:
  space sealed off from where the robot starts (behind a closed wall) is no part of the station.
- ``occupied_f1``: occupied cells matched within one cell (8-neighbourhood). Precision: built
  occupied cells with a true occupied cell within one cell. Recall: true occupied cells that
  face the true free area (the surface a laser can see; a wall's inside and back cannot be
  mapped) with a built occupied cell within one cell. F1 = their harmonic mean.
- ``ate_rmse_m``: RMSE of the trajectory's positions against the true ones at the same instants,
  after the best rigid alignment (Horn/Umeyama without scale, as ``slam_score`` judges SLAM).

The built map is compared in the true map's frame as it is (no alignment): the robot starts
where the scenario says and the map must be right where the robot will use it. Both grids are
sampled at the true map's cell centres (nearest built cell), so resolutions and origins may differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, UNKNOWN, OccupancyGrid

OCC = 65


@dataclass(frozen=True)
class MapScore:
    coverage: float
    occupied_precision: float
    occupied_recall: float
    occupied_f1: float
    true_free_m2: float
    built_free_m2: float


def true_world_grid(grid: OccupancyGrid, obstacle_polygons: list[np.ndarray]) -> OccupancyGrid:
    """The true map with the obstacles (map-frame polygons) burnt in as occupied cells."""
    out = grid.copy()
    for poly in obstacle_polygons:
        out.fill_polygon(np.asarray(poly, dtype=float), OCCUPIED)
    return out


def reachable_free(truth: OccupancyGrid, start: Pose2D) -> np.ndarray:
    """True free cells 8-connected to the start cell."""
    free = (truth.data >= 0) & (truth.data < OCC)
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=int))
    col, row = truth.world_to_cell(start.x, start.y)
    if not (0 <= row < truth.height and 0 <= col < truth.width) or labels[row, col] == 0:
        raise ValueError(f"the start ({start.x:.2f}, {start.y:.2f}) is not on a free cell of the true map")
    return labels == labels[row, col]


def _sample(built: OccupancyGrid, truth: OccupancyGrid) -> np.ndarray:
    """The built map's value at every true cell centre (UNKNOWN outside it)."""
    rr, cc = np.mgrid[:truth.height, :truth.width]
    x, y = truth.cell_to_world(cc, rr)
    bc, br = built.world_to_cell(x, y)
    inside = built.in_bounds(bc, br)
    out = np.full(truth.data.shape, UNKNOWN, dtype=np.int16)
    out[inside] = built.data[br[inside], bc[inside]]
    return out


def score_map(built: OccupancyGrid, truth: OccupancyGrid, start: Pose2D) -> MapScore:
    """Coverage and occupied-cell F1 of ``built`` against ``truth`` (see the module doc)."""
    free_true = reachable_free(truth, start)
    b = _sample(built, truth)
    b_free = (b >= 0) & (b < OCC)
    b_occ = b >= OCC
    res2 = truth.resolution**2
    coverage = float(np.count_nonzero(free_true & b_free) / max(np.count_nonzero(free_true), 1))
    eight = np.ones((3, 3), dtype=bool)
    t_occ = truth.data >= OCC
    surface = t_occ & ndimage.binary_dilation(free_true, eight)
    # precision over the built map's own cells (not resampled: a finer map is not counted twice)
    bo_r, bo_c = np.nonzero(built.data >= OCC)
    bx, by = built.cell_to_world(bo_c.astype(float), bo_r.astype(float))
    tc, tr = truth.world_to_cell(bx, by)
    t_near = ndimage.binary_dilation(t_occ, eight)
    inside = truth.in_bounds(tc, tr)
    hits = np.zeros(len(bo_r), dtype=bool)
    hits[inside] = t_near[tr[inside], tc[inside]]
    precision = float(hits.mean()) if len(hits) else 0.0
    b_near = ndimage.binary_dilation(b_occ, eight)
    n_surface = np.count_nonzero(surface)
    recall = float(np.count_nonzero(surface & b_near) / n_surface) if n_surface else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return MapScore(coverage, precision, recall, f1, float(np.count_nonzero(free_true) * res2),
                    float(np.count_nonzero((built.data >= 0) & (built.data < OCC)) * built.resolution**2))


def rigid_align(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (2x2) and translation t with R @ est + t closest to ref (least squares)."""
    est = np.asarray(est, dtype=float)[:, :2]
    ref = np.asarray(ref, dtype=float)[:, :2]
    me, mr = est.mean(axis=0), ref.mean(axis=0)
    h = (est - me).T @ (ref - mr)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, mr - r @ me


def rigid_transform(est: np.ndarray, ref: np.ndarray) -> Pose2D:
    """``rigid_align`` as a pose: ``pose.transform_points(est)`` is closest to ``ref``."""
    r, t = rigid_align(est, ref)
    return Pose2D(float(t[0]), float(t[1]), math.atan2(r[1, 0], r[0, 0]))


def ate_rmse(est: np.ndarray, ref: np.ndarray) -> float:
    """Position RMSE of ``est`` against ``ref`` ((N, 2+) each, the same instants) after alignment."""
    est = np.asarray(est, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if len(est) != len(ref) or len(est) == 0:
        raise ValueError(f"ATE needs equally long non-empty trajectories, got {len(est)} and {len(ref)}")
    if len(est) < 3:
        return float(np.sqrt(np.mean(np.sum((est[:, :2] - ref[:, :2]) ** 2, axis=1))))
    r, t = rigid_align(est, ref)
    moved = est[:, :2] @ r.T + t
    return float(math.sqrt(np.mean(np.sum((moved - ref[:, :2]) ** 2, axis=1))))
