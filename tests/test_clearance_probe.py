"""The grouped footprint probe skips outline points only where they cannot be the minimum: its
clearance equals reading every outline point of the field (capped at the reported cap)."""

from __future__ import annotations

import math

import numpy as np

from robot.geometry import Pose2D
from robot.nav.controllers.clearance import CLEARANCE_CAP_M, FootprintProbe, ObstacleField, outline_points
from robot.params import DEFAULT_PARAMS


def _every_point(lf, poses: np.ndarray, pts: np.ndarray) -> np.ndarray:
    o = lf.origin
    oc, osn = math.cos(o.yaw), math.sin(o.yaw)
    h, w = lf.field.shape
    out = np.empty(len(poses))
    for i, (x, y, yaw) in enumerate(poses):
        wp = Pose2D(x, y, yaw).transform_points(pts)
        dx, dy = wp[:, 0] - o.x, wp[:, 1] - o.y
        col = np.floor((oc * dx + osn * dy) / lf.resolution).astype(int) - lf.col0
        row = np.floor((-osn * dx + oc * dy) / lf.resolution).astype(int) - lf.row0
        ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        v = np.full(len(wp), CLEARANCE_CAP_M)
        v[ok] = np.minimum(lf.field[row[ok], col[ok]], CLEARANCE_CAP_M)
        out[i] = v.min()
    return out


def test_grouped_probe_equals_reading_every_outline_point() -> None:
    pts = outline_points(DEFAULT_PARAMS)
    probe = FootprintProbe.build(pts, DEFAULT_PARAMS)
    rng = np.random.default_rng(0)
    at_cap = below = 0
    for density in (0.0005, 0.003, 0.01, 0.05):
        lethal = rng.random((80, 80)) < density
        lethal[:, 10] = True  # a wall: poses from touching it to far from it
        lf = ObstacleField(lethal, 0.05, Pose2D(-1.0, -2.0, float(rng.uniform(-1, 1)))).local(1.0, 0.0, 1.5)
        poses = np.column_stack([rng.uniform(-0.5, 2.5, 400), rng.uniform(-1.5, 1.5, 400),
                                 rng.uniform(-4.0, 4.0, 400)])
        want = _every_point(lf, poses, pts)
        assert np.array_equal(lf.clearance(poses, probe), want)
        assert np.array_equal(lf.clearance(poses, pts), want)  # plain points: one group
        at_cap += int((want == CLEARANCE_CAP_M).sum())
        below += int((want < CLEARANCE_CAP_M).sum())
    assert at_cap > 50 and below > 50  # both the skipped (free) and the near-wall cases were tested
