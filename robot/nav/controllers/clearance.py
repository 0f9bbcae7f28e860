"""Footprint clearance of many poses against the lethal cells of a (local) costmap.

The controllers need two answers per rollout: does the real footprint (chassis and both fork
tines, not a circle) touch a lethal cell, and how far is it from the nearest one. A Euclidean
distance field is computed once per cycle on a crop around the robot; each pose then looks up the
field at points spaced along the footprint outline. Rollouts start from the current
(collision-free) pose and move less than a cell per step, so an obstacle can only enter the
footprint by crossing its outline: checking the outline is enough and about 3x cheaper than
covering the whole area. The current pose itself is checked over its full area.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from robot.footprint import footprint_outline, sample_footprint_points
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.nav.distance import nearest_sources
from robot.params import RobotParams

CLEARANCE_CAP_M = 0.45
"""Distances beyond this are reported as this (the crop is sized so values below it are exact)."""
FIELD_CAP_M = CLEARANCE_CAP_M + 0.35
"""The field itself is kept to this larger cap: a probe group's bound (the field at its centre less
its radius, up to 0.2 m, and the slack) can then reach ``CLEARANCE_CAP_M``, so groups in free space
are skipped. With the field capped at the reported cap no bound could, and every point was read."""


def outline_points(params: RobotParams, spacing_m: float = 0.03) -> np.ndarray:
    """Points along the footprint outline, at most ``spacing_m`` apart, (M, 2) in base_link."""
    poly = footprint_outline(params)
    pts = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing_m))
        t = np.arange(n)[:, None] / n
        pts.append(a + t * (b - a))
    return np.vstack(pts)


@dataclass(frozen=True)
class FootprintProbe:
    """Outline points grouped around a few centres, so most points are skipped far from obstacles.

    A group's points all lie within ``radii[g]`` of ``centres[g]``: if the field at the centre
    minus that radius (and a cell diagonal, the field's Lipschitz slack between cells) is not
    below the best clearance found so far, none of its points can be, and the group is skipped.
    """

    points: np.ndarray  # (M, 2) sorted by group
    offsets: np.ndarray  # (G + 1,) int64
    centres: np.ndarray  # (G, 2)
    radii: np.ndarray  # (G,)

    @classmethod
    def build(cls, pts: np.ndarray, params: RobotParams) -> FootprintProbe:
        x0 = min(params.chassis_x_m[0], params.tine_x_m[0])
        x1 = max(params.chassis_x_m[1], params.tine_x_m[1])
        yc = 0.5 * (params.chassis_y_m[1] - params.chassis_y_m[0]) / 2.0
        cx = np.linspace(x0 + 0.12, x1 - 0.12, 6)
        centres = np.array([(x, y) for x in cx for y in (-yc, yc)])
        d = np.hypot(pts[:, None, 0] - centres[None, :, 0], pts[:, None, 1] - centres[None, :, 1])
        g = np.argmin(d, axis=1)
        keep = [k for k in range(len(centres)) if np.any(g == k)]
        order, offsets, radii = [], [0], []
        for k in keep:
            idx = np.flatnonzero(g == k)
            order.append(idx)
            offsets.append(offsets[-1] + len(idx))
            radii.append(float(d[idx, k].max()))
        return cls(np.ascontiguousarray(pts[np.concatenate(order)]), np.array(offsets, dtype=np.int64),
                   np.ascontiguousarray(centres[keep]), np.array(radii))


@numba.njit(cache=True, fastmath=True, nogil=True)
def _lookup(field: np.ndarray, wx: float, wy: float, res: float, c0: int, r0: int, oc: float, osn: float,
            cap: float) -> float:
    col = math.floor((oc * wx + osn * wy) / res) - c0
    row = math.floor((-osn * wx + oc * wy) / res) - r0
    h, w = field.shape
    if 0 <= col < w and 0 <= row < h:
        return field[row, col]
    return cap


@numba.njit(cache=True, fastmath=True, nogil=True)
def _clearance(poses: np.ndarray, pts: np.ndarray, offsets: np.ndarray, centres: np.ndarray,
               radii: np.ndarray, field: np.ndarray, res: float, c0: int, r0: int,
               ox: float, oy: float, oc: float, osn: float, cap: float) -> np.ndarray:
    n = poses.shape[0]
    g_n = centres.shape[0]
    slack = 1.5 * res
    out = np.empty(n)
    lb = np.empty(g_n)
    for i in range(n):
        px, py, pyaw = poses[i, 0], poses[i, 1], poses[i, 2]
        c, s = math.cos(pyaw), math.sin(pyaw)
        lo = cap
        for g in range(g_n):
            wx = px + c * centres[g, 0] - s * centres[g, 1] - ox
            wy = py + s * centres[g, 0] + c * centres[g, 1] - oy
            # outside the crop the field is not Lipschitz (points there read as free): no bound
            lb[g] = _lookup(field, wx, wy, res, c0, r0, oc, osn, -1e9) - radii[g] - slack
            lo = min(lo, lb[g])
        best = cap
        if lo < cap:
            for _ in range(g_n):  # visit groups from the most promising bound up
                gi = -1
                gv = best
                for g in range(g_n):
                    if lb[g] < gv:
                        gv = lb[g]
                        gi = g
                if gi < 0:
                    break
                lb[gi] = cap + 1.0  # visited
                for j in range(offsets[gi], offsets[gi + 1]):
                    wx = px + c * pts[j, 0] - s * pts[j, 1] - ox
                    wy = py + s * pts[j, 0] + c * pts[j, 1] - oy
                    d = min(_lookup(field, wx, wy, res, c0, r0, oc, osn, cap), cap)
                    if d < best:
                        best = d
        out[i] = best
    return out


@numba.njit(cache=True, nogil=True)
def _capped_field(lethal: np.ndarray, res: float, cap: float) -> np.ndarray:  # pragma: no cover
    """``min(edt(~lethal, sampling=res) - res / 2, cap)``, computed only where it is below the cap.

    The nearest lethal cell within reach (``robot.nav.distance``), its distance in scipy's own
    expression ``sqrt((dr*res)**2 + (dc*res)**2)``: the values equal scipy's but where cells at the
    same integer distance tie (either may then be a last bit larger). A local crop costs a
    fraction of scipy's full feature transform.
    """
    h, w = lethal.shape
    reach = math.ceil(cap / res + 0.5) + 1
    dr, col = nearest_sources(lethal, reach)
    out = np.full((h, w), cap)
    for r in range(h):
        for c in range(w):
            q = col[r, c]
            if q < 0 or abs(c - q) > reach:
                continue
            a = dr[r, c] * res
            b = (q - c) * res
            out[r, c] = min(math.sqrt(a * a + b * b) - 0.5 * res, cap)
    return out


@dataclass
class LocalField:
    """A clearance field (metres, capped) on a crop of the grid; see ``ObstacleField.local``."""

    field: np.ndarray  # (h, w) float64: distance to the nearest lethal cell minus half a cell,
    # capped at FIELD_CAP_M (clearances are reported up to CLEARANCE_CAP_M)
    resolution: float
    col0: int
    row0: int
    origin: Pose2D

    def clearance(self, poses: np.ndarray, probe: FootprintProbe | np.ndarray) -> np.ndarray:
        """Minimum clearance of the footprint outline at each of ``poses`` (N, >=3), capped.

        ``probe``: a ``FootprintProbe`` (fast) or plain (M, 2) base_link points (one group).
        """
        poses = np.asarray(poses, dtype=float)
        poses = np.ascontiguousarray(poses.reshape(-1, poses.shape[-1])[:, :3])
        if not isinstance(probe, FootprintProbe):
            pts = np.ascontiguousarray(probe, dtype=float)
            probe = FootprintProbe(pts, np.array([0, len(pts)], dtype=np.int64), np.zeros((1, 2)),
                                   np.array([float(np.hypot(pts[:, 0], pts[:, 1]).max())]))
        o = self.origin
        return _clearance(poses, probe.points, probe.offsets, probe.centres, probe.radii, self.field,
                          self.resolution, self.col0, self.row0, o.x, o.y, math.cos(o.yaw), math.sin(o.yaw),
                          CLEARANCE_CAP_M)


class ObstacleField:
    """Lethal cells of a grid with its geometry: the controllers' view of the costmap."""

    def __init__(self, lethal: np.ndarray, resolution: float, origin: Pose2D | None = None) -> None:
        lethal = np.asarray(lethal, dtype=bool)
        if lethal.ndim != 2:
            raise ValueError(f"lethal mask must be 2-D, got shape {lethal.shape}")
        if not resolution > 0:
            raise ValueError("resolution must be positive")
        self.lethal = lethal
        self.resolution = float(resolution)
        self.origin = origin or Pose2D()

    @classmethod
    def from_any(cls, obj: object) -> ObstacleField | None:
        """Accept a costmap (``lethal_mask()`` plus a grid), an ``OccupancyGrid``, an ObstacleField,
        a ``(lethal, resolution, origin)`` tuple, or None (no obstacles known)."""
        if obj is None or isinstance(obj, ObstacleField):
            return obj
        if isinstance(obj, OccupancyGrid):
            return cls(obj.occupied_mask(), obj.resolution, obj.origin)
        if isinstance(obj, tuple) and len(obj) == 3:
            return cls(obj[0], obj[1], obj[2])
        mask_fn = getattr(obj, "lethal_mask", None)
        if callable(mask_fn):
            geom = obj
            if not hasattr(obj, "resolution"):
                geom = getattr(obj, "grid", None) or getattr(obj, "static", None)
            res = getattr(geom, "resolution", None)
            origin = getattr(geom, "origin", None)
            if res is None:
                raise ValueError(f"costmap {type(obj).__name__} has lethal_mask() but no resolution/origin")
            return cls(mask_fn(), res, origin)
        raise ValueError(f"cannot read obstacles from a {type(obj).__name__}: "
                         "pass a costmap, an OccupancyGrid, (lethal, resolution, origin) or None")

    def local(self, x: float, y: float, radius: float) -> LocalField:
        """The clearance field on a square crop of half-size ``radius`` (+ the cap) around (x, y)."""
        res = self.resolution
        o = self.origin
        dx, dy = x - o.x, y - o.y
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        gx, gy = c * dx + s * dy, -s * dx + c * dy
        half = math.ceil((radius + CLEARANCE_CAP_M) / res)
        cc, rc = math.floor(gx / res), math.floor(gy / res)
        h, w = self.lethal.shape
        c0, c1 = max(cc - half, 0), min(cc + half + 1, w)
        r0, r1 = max(rc - half, 0), min(rc + half + 1, h)
        if c0 >= c1 or r0 >= r1:
            return LocalField(np.full((1, 1), CLEARANCE_CAP_M), res, -(10**9), -(10**9), o)
        crop = self.lethal[r0:r1, c0:c1]
        field = _capped_field(np.ascontiguousarray(crop), res, FIELD_CAP_M)
        return LocalField(np.ascontiguousarray(field, dtype=float), res, c0, r0, o)

    def footprint_collides(self, pose: Pose2D, params: RobotParams, spacing_m: float | None = None) -> bool:
        """Full-area footprint test of one pose (area points at about half a cell)."""
        spacing = spacing_m or max(0.5 * self.resolution, 0.01)
        pts = sample_footprint_points(params, spacing)
        world = pose.transform_points(pts)
        grid = OccupancyGrid(np.zeros((1, 1), np.int8), self.resolution, self.origin)
        col, row = grid.world_to_cell(world[:, 0], world[:, 1])
        h, w = self.lethal.shape
        ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        return bool(self.lethal[row[ok], col[ok]].any())



def local_field(obstacles: object, x: float, y: float, radius: float) -> LocalField | None:
    """The clearance field around (x, y) from any obstacle source ``ObstacleField.from_any`` takes.

    A costmap with ``window(center, size_m)`` (``robot.nav.costmap.Costmap``) is cut to the
    window first, so a large map costs no more per cycle than a small one.
    """
    window = getattr(obstacles, "window", None)
    if callable(window) and callable(getattr(obstacles, "lethal_mask", None)):
        win = window((x, y), 2.0 * (radius + CLEARANCE_CAP_M) + 0.2)
        field = ObstacleField(win.lethal_mask(), win.resolution, win.origin)
    else:
        field = ObstacleField.from_any(obstacles)
    return None if field is None else field.local(x, y, radius)
