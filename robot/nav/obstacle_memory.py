"""What the sensor has seen around the robot, kept after it leaves the field of view.

Why: the depth camera sees 58 deg ahead and nothing closer than 0.7 m, so the fork tines and the
chassis' sides are always in its blind zone, and a pivot swings the rear through space it is not
looking at. A collision monitor that trusts only the newest scan lets the robot turn into a box it
saw a second ago. This memory keeps, in the odometry frame (smooth and locally exact, independent
of AMCL's jumps), two things around the robot:

- obstacle points: every return, one per ``cell_m`` cell, kept until a later beam passes through
  the point (re-observed free) or the robot is more than ``radius_m`` away. A beam that reads
  nothing (too close: NaN) or a point outside the view never clears anything: decay happens only
  where the sensor looks again and sees free space;
- observed cells: cells some beam has passed through or ended in, plus the cells under the
  footprint (the robot stands there, so they are free). Motion whose swept footprint leaves the
  observed cells goes into space no sensor has seen; the collision monitor slows it.

Plain numpy; the odometry pose comes in with each scan, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D
from robot.messages import LaserScan

_KEY_OFFSET = 1 << 20  # cell indices are offset so that packed keys stay non-negative


def _keys(xy: np.ndarray, cell: float) -> np.ndarray:
    """int64 key of the cell of each (N, 2) point."""
    ij = np.floor(np.asarray(xy, dtype=float) / cell).astype(np.int64) + _KEY_OFFSET
    return ij[:, 0] * (2 * _KEY_OFFSET) + ij[:, 1]


def _sorted_union(known: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """``np.union1d(known, keys)`` for a sorted unique ``known``: only the keys not in it yet are
    sorted and inserted (most samples of a scan fall in cells already observed; sorting them all
    every scan was a sixth of a depth-camera trial's time)."""
    if len(known) == 0:
        return np.unique(keys)
    pos = np.searchsorted(known, keys)
    new = np.unique(keys[known[np.minimum(pos, len(known) - 1)] != keys])
    if len(new) == 0:
        return known
    return np.insert(known, np.searchsorted(known, new), new)


def _centres(keys: np.ndarray, cell: float) -> np.ndarray:
    i = keys // (2 * _KEY_OFFSET) - _KEY_OFFSET
    j = keys % (2 * _KEY_OFFSET) - _KEY_OFFSET
    return np.column_stack([(i + 0.5) * cell, (j + 0.5) * cell])


@dataclass(frozen=True)
class ObstacleMemoryConfig:
    radius_m: float = 3.0  # kept within this distance of base_link
    cell_m: float = 0.05  # one remembered point per cell of this size
    clear_margin_m: float = 0.10  # a beam clears a point only if it reaches this much beyond it
    observed_cell_m: float = 0.10  # resolution of the observed-space record
    observed_range_m: float = 4.0  # beams record observed space this far (a sweep at 1 m/s reaches 3 m)

    def __post_init__(self) -> None:
        for name in ("radius_m", "cell_m", "clear_margin_m", "observed_cell_m", "observed_range_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"obstacle memory {name} must be positive and finite, got {v!r}")


class ObstacleMemory:
    """Obstacle points and observed cells in the odometry frame; see the module docstring."""

    def __init__(self, config: ObstacleMemoryConfig | None = None) -> None:
        self.config = config or ObstacleMemoryConfig()
        self._points = np.zeros((0, 2))  # odom frame
        self._seen = np.zeros(0, dtype=np.float64)  # stamp each point was last returned
        self._observed = np.zeros(0, dtype=np.int64)  # sorted keys of observed cells
        self.odom_pose: Pose2D | None = None  # base_link in odom at the newest observation
        self.stamp = -math.inf

    def __len__(self) -> int:
        return len(self._points)

    def clear(self) -> None:
        self._points = np.zeros((0, 2))
        self._seen = np.zeros(0)
        self._observed = np.zeros(0, dtype=np.int64)

    # --- updates ----------------------------------------------------------------------------
    def observe(self, scan: LaserScan, odom_pose: Pose2D, footprint_base: np.ndarray | None = None) -> None:
        """Add one scan taken with base_link at ``odom_pose`` (odometry frame).

        ``footprint_base``: (K, 2) points covering the footprint in base_link (marked observed:
        the robot stands there).
        """
        c = self.config
        sensor = odom_pose.compose(scan.sensor_pose)
        r = np.asarray(scan.ranges, dtype=float)
        ang = scan.angles
        hit = np.isfinite(r) & (r >= scan.range_min) & (r < scan.range_max)
        no_return = ~np.isnan(r) & ~hit & ((r >= scan.range_max) | np.isinf(r))
        reach = np.where(hit, r, np.where(no_return, scan.range_max, np.nan))  # how far each beam saw
        self._clear_seen_free(sensor, scan, reach)
        # new returns, one per cell
        pts = sensor.transform_points(np.column_stack([r[hit] * np.cos(ang[hit]), r[hit] * np.sin(ang[hit])]))
        if len(pts):
            allp = np.vstack([self._points, pts])
            seen = np.concatenate([self._seen, np.full(len(pts), float(scan.stamp))])
            keys = _keys(allp, c.cell_m)
            # the newest point of each cell wins (unique keeps the first: reverse first)
            _, idx = np.unique(keys[::-1], return_index=True)
            idx = len(keys) - 1 - idx
            self._points, self._seen = allp[idx], seen[idx]
        # drop what is out of reach
        if len(self._points):
            near = np.hypot(self._points[:, 0] - odom_pose.x, self._points[:, 1] - odom_pose.y) <= c.radius_m
            self._points, self._seen = self._points[near], self._seen[near]
        self._observe_cells(sensor, ang, reach, odom_pose, footprint_base, scan.angle_increment)
        self.odom_pose = odom_pose
        self.stamp = float(scan.stamp)

    def _clear_seen_free(self, sensor: Pose2D, scan: LaserScan, reach: np.ndarray) -> None:
        """Drop remembered points a beam of this scan passed through (re-observed free)."""
        if len(self._points) == 0 or len(reach) == 0:
            return
        local = sensor.inverse().transform_points(self._points)
        rho = np.hypot(local[:, 0], local[:, 1])
        beta = np.arctan2(local[:, 1], local[:, 0])
        i = np.rint((beta - scan.angle_min) / scan.angle_increment).astype(np.int64)
        inside = (i >= 0) & (i < len(reach))
        free = np.zeros(len(rho), dtype=bool)
        ii = i[inside]
        free[inside] = rho[inside] + self.config.clear_margin_m < reach[ii]  # NaN reach: never
        keep = ~free
        self._points, self._seen = self._points[keep], self._seen[keep]

    def _observe_cells(self, sensor: Pose2D, ang: np.ndarray, reach: np.ndarray, odom_pose: Pose2D,
                       footprint_base: np.ndarray | None, increment: float) -> None:
        c = self.config
        step = 0.7 * c.observed_cell_m  # samples along a beam
        # every k-th beam: neighbours at most a cell apart at the recorded range
        k = max(1, int(c.observed_cell_m / max(abs(increment) * c.observed_range_m, 1e-9)))
        ang, reach = ang[::k], np.minimum(reach[::k], c.observed_range_m)
        ok = np.isfinite(reach)
        rr = reach[ok]
        a = ang[ok] + sensor.yaw
        if rr.size:
            t = np.arange(int(np.ceil(rr.max() / step)) + 1) * step  # samples along every beam
            t = np.minimum(t[None, :], rr[:, None])  # each beam's own end last (repeats are harmless)
            xy = np.column_stack([(sensor.x + t * np.cos(a)[:, None]).ravel(),
                                  (sensor.y + t * np.sin(a)[:, None]).ravel()])
        else:
            xy = np.zeros((0, 2))
        if footprint_base is not None and len(footprint_base):
            xy = np.vstack([xy, odom_pose.transform_points(footprint_base)])
        keys = _sorted_union(self._observed, _keys(xy, c.observed_cell_m))
        if len(keys) > 4 * len(self._observed) + 20000 or len(keys) > 200000:
            centres = _centres(keys, c.observed_cell_m)
            near = np.hypot(centres[:, 0] - odom_pose.x, centres[:, 1] - odom_pose.y) <= c.radius_m + 1.0
            keys = keys[near]
        self._observed = keys

    # --- queries ----------------------------------------------------------------------------
    def points_in_base(self, older_than: float | None = None) -> np.ndarray:
        """Remembered points in base_link at the newest observation's pose; with ``older_than``
        only those not returned since that stamp (out of view, or in the blind zone)."""
        if self.odom_pose is None or len(self._points) == 0:
            return np.zeros((0, 2))
        pts = self._points if older_than is None else self._points[self._seen < older_than]
        return self.odom_pose.inverse().transform_points(pts)

    def unobserved(self, points_base: np.ndarray) -> np.ndarray:
        """Per (N, 2) base_link point: has no beam ever looked at its cell (nor the footprint covered it)?"""
        pts = np.asarray(points_base, dtype=float).reshape(-1, 2)
        if self.odom_pose is None:
            return np.ones(len(pts), dtype=bool)
        keys = _keys(self.odom_pose.transform_points(pts), self.config.observed_cell_m)
        if len(self._observed) == 0:
            return np.ones(len(pts), dtype=bool)
        pos = np.clip(np.searchsorted(self._observed, keys), 0, len(self._observed) - 1)
        return self._observed[pos] != keys
