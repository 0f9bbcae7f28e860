"""The occupancy grid of a mapped trajectory: log-odds ray casting of every scan at its pose.

Each beam lowers the log-odds of the cells it passes (free) and raises the cell it ends in
(occupied); beams without a return mark nothing (a no-return is not proof of free space: glass,
black surfaces). The result is trinary as ROS map_server writes: occupied where the occupancy
probability exceeds 0.65, free below 0.196, unknown otherwise (cells no beam reached).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from robot.slam.logs import ScanRecord

L_HIT = 1.2
L_MISS = -0.4
L_MIN, L_MAX = -4.0, 4.0
L_OCCUPIED = math.log(0.65 / 0.35)
L_FREE = math.log(0.196 / 0.804)


@numba.njit(cache=True)
def _cast(logodds: np.ndarray, ox: float, oy: float, res: float, sx: float, sy: float,
          ex: np.ndarray, ey: np.ndarray, hit: np.ndarray) -> None:
    h, w = logodds.shape
    for k in range(ex.shape[0]):
        x0 = (sx - ox) / res
        y0 = (sy - oy) / res
        x1 = (ex[k] - ox) / res
        y1 = (ey[k] - oy) / res
        i1 = math.floor(x1)
        j1 = math.floor(y1)
        n = int(max(abs(x1 - x0), abs(y1 - y0)) * 2.0) + 1
        li, lj = -1, -1
        for s in range(n):
            t = s / n
            i = math.floor(x0 + (x1 - x0) * t)
            j = math.floor(y0 + (y1 - y0) * t)
            if (i == li and j == lj) or (i == i1 and j == j1):
                continue
            li, lj = i, j
            if 0 <= i < w and 0 <= j < h:
                v = logodds[j, i] + L_MISS
                logodds[j, i] = v if v > L_MIN else L_MIN
        if hit[k] and 0 <= i1 < w and 0 <= j1 < h:
            v = logodds[j1, i1] + L_HIT
            logodds[j1, i1] = v if v < L_MAX else L_MAX


def scan_rays(rec: ScanRecord, pose: Pose2D,
              max_range: float = 30.0) -> tuple[Pose2D, np.ndarray, np.ndarray]:
    """The laser's pose, the (N, 2) ray ends in the map frame and which of them are hits, for the
    scan ``rec`` taken at base_link ``pose`` (hits beyond ``max_range`` cut there, counted free)."""
    ok = rec.valid()
    r = np.minimum(rec.ranges[ok], max_range)
    hit = rec.ranges[ok] < max_range
    a = rec.angles()[ok]
    laser = pose.compose(rec.laser_pose)
    ends = laser.transform_points(np.column_stack((r * np.cos(a), r * np.sin(a))))
    return laser, ends, hit


def cast_rays(logodds: np.ndarray, origin_xy: tuple[float, float], resolution: float, laser: Pose2D,
              ends: np.ndarray, hit: np.ndarray) -> None:
    """Add one scan's rays (``scan_rays``) to a log-odds array whose cell (0, 0) starts at ``origin_xy``."""
    _cast(logodds, float(origin_xy[0]), float(origin_xy[1]), resolution, laser.x, laser.y,
          np.ascontiguousarray(ends[:, 0]), np.ascontiguousarray(ends[:, 1]), hit)


def trinary(logodds: np.ndarray, resolution: float, origin_xy: tuple[float, float]) -> OccupancyGrid:
    """The map_server grid of a log-odds array: occupied, free or unknown."""
    data = np.full(logodds.shape, UNKNOWN, dtype=np.int8)
    data[logodds > L_OCCUPIED] = OCCUPIED
    data[logodds < L_FREE] = FREE
    return OccupancyGrid(data, resolution, Pose2D(float(origin_xy[0]), float(origin_xy[1]), 0.0))


def build_grid(records: list[ScanRecord], poses: list[Pose2D], resolution: float = 0.05,
               max_range: float = 30.0, margin: float = 1.0) -> OccupancyGrid:
    """The trinary occupancy grid of ``records`` seen from ``poses`` (base_link, one per record).

    Hits beyond ``max_range`` are cut there and count as free up to it (their far end is too
    uncertain to mark). The grid covers every ray end plus ``margin``.
    """
    if len(records) != len(poses):
        raise ValueError(f"{len(records)} scans but {len(poses)} poses")
    rays = []
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for rec, pose in zip(records, poses, strict=True):
        laser, ends, hit = scan_rays(rec, pose, max_range)
        rays.append((laser, ends, hit))
        if len(ends):
            lo = np.minimum(lo, ends.min(axis=0))
            hi = np.maximum(hi, ends.max(axis=0))
        lo = np.minimum(lo, [laser.x, laser.y])
        hi = np.maximum(hi, [laser.x, laser.y])
    lo = np.floor((lo - margin) / resolution) * resolution
    hi = hi + margin
    w = math.ceil((hi[0] - lo[0]) / resolution)
    h = math.ceil((hi[1] - lo[1]) / resolution)
    logodds = np.zeros((h, w), dtype=np.float32)
    for laser, ends, hit in rays:
        cast_rays(logodds, (lo[0], lo[1]), resolution, laser, ends, hit)
    return trinary(logodds, resolution, (lo[0], lo[1]))


def warm_up() -> None:
    """Load (or compile) the ray-casting kernel on a tiny problem."""
    _cast(np.zeros((4, 4), dtype=np.float32), 0.0, 0.0, 0.05, 0.05, 0.05, np.array([0.15]), np.array([0.1]),
          np.array([True]))


def picture(grid: OccupancyGrid, trajectory: list[Pose2D] | None = None) -> np.ndarray:
    """An RGB image of the grid (top row = highest y) with the trajectory drawn in blue."""
    d = grid.data[::-1]
    img = np.full((*d.shape, 3), 205, dtype=np.uint8)
    img[d == FREE] = 255
    img[d == OCCUPIED] = 0
    if trajectory:
        for p in trajectory:
            i = int((p.x - grid.origin.x) / grid.resolution)
            j = grid.height - 1 - int((p.y - grid.origin.y) / grid.resolution)
            img[max(j - 1, 0):j + 2, max(i - 1, 0):i + 2] = (40, 90, 220)
    return img
