"""Shortcut smoothing that never leaves the feasible set.

Hybrid-A* paths zig-zag between primitive curvatures and carry heading steps of whole bins. The
smoother replaces stretches between two path poses with the cheapest analytic connection
(Reeds-Shepp at the analytic turning radius, or pivot-straight-pivot) when that connection is
collision-free under the same footprint checker and cheaper under the same cost model. Every
replacement is itself kinematically feasible (curvature at most 1 / radius, pivots only in
place), so the smoothed path is too; poses that are not replaced are untouched.
"""

from __future__ import annotations

import math

import numpy as np

from robot.nav.collision import FootprintChecker
from robot.nav.planners.analytic import (
    CostModel,
    pivot_straight_pivot,
    reeds_shepp_candidates,
    rows_to_segments,
    segments_free,
    segments_to_rows,
)
from robot.params import RobotParams


def segment_boundaries(rows: np.ndarray) -> np.ndarray:
    """Row indices where a piece of constant gear and curvature starts, plus the last row."""
    if len(rows) < 2:
        return np.array([0], dtype=np.int64)
    d = np.diff(rows[:, :3], axis=0)
    gear = rows[1:, 3]
    dyaw = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    step = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(step > 1e-12, dyaw / np.where(step > 1e-12, step, 1.0), 0.0)
    new = np.ones(len(gear), dtype=bool)
    new[1:] = (gear[1:] != gear[:-1]) | (np.abs(kappa[1:] - kappa[:-1]) > 1e-3 * (1.0 + np.abs(kappa[1:])))
    return np.concatenate([np.flatnonzero(new), [len(rows) - 1]]).astype(np.int64)


def smooth_path(rows: np.ndarray, checker: FootprintChecker, cost: CostModel, params: RobotParams,
                radius: float, resolution: float, phi_start: float = 0.0, max_attempts: int = 30,
                spans: tuple[int, ...] = (16, 8, 4, 2)) -> np.ndarray:
    """Greedy shortcutting over the path's pieces (constant gear and curvature): from each piece
    boundary, replace the next 16, 8, 4 or 2 pieces by the cheapest analytic connection when it
    is collision-free and cheaper; otherwise keep the piece and move on."""
    n = len(rows)
    if n < 4:
        return rows
    bounds = segment_boundaries(rows)
    # cost to reach each boundary along the original path, and the steering / gear there
    cum = np.zeros(len(bounds))
    entry: list[tuple[float, int]] = [(phi_start, 0)]
    phi, gear = phi_start, 0
    for k in range(len(bounds) - 1):
        segs = rows_to_segments(rows[bounds[k]: bounds[k + 1] + 1])
        c, phi, gear = cost.sequence_cost(segs, phi, gear, params)
        cum[k + 1] = cum[k] + c
        entry.append((phi, gear))
    out = [rows[:1]]
    b = 0
    attempts = 0
    while b < len(bounds) - 1:
        jumped = False
        if attempts < max_attempts:
            i = int(bounds[b])
            phi_i, gear_i = entry[b]
            for k in spans:
                e = min(b + k, len(bounds) - 1)
                if e - b < 2 or attempts >= max_attempts:
                    continue
                j = int(bounds[e])
                attempts += 1
                new = _shortcut(rows, i, j, phi_i, gear_i, float(cum[e] - cum[b]), checker, cost, params,
                                radius, resolution)
                if new is not None:
                    out.append(new[1:])
                    b = e
                    jumped = True
                    break
        if not jumped:
            out.append(rows[int(bounds[b]) + 1: int(bounds[b + 1]) + 1])
            b += 1
    res = np.vstack(out)
    res[0, 3] = res[1, 3] if len(res) > 1 else res[0, 3]
    return res


def _shortcut(rows: np.ndarray, i: int, j: int, phi_i: float, gear_i: int, old: float,
              checker: FootprintChecker, cost: CostModel, params: RobotParams, radius: float,
              resolution: float) -> np.ndarray | None:
    """The cheapest collision-free analytic connection from row i to row j costing less than ``old``."""
    p0 = tuple(rows[i, :3])
    p1 = tuple(rows[j, :3])
    scored = []
    for segs in pivot_straight_pivot(p0, p1) + reeds_shepp_candidates(p0, p1, radius):
        if segs:
            c = cost.sequence_cost(segs, phi_i, gear_i, params)[0]
            if c < old - 1e-6:
                scored.append((c, segs))
    scored.sort(key=lambda t: t[0])
    for _, segs in scored[:3]:
        if not segments_free(p0, segs, checker, skip_last=True):
            continue
        new = segments_to_rows(p0, segs, resolution, params)
        if math.hypot(new[-1, 0] - p1[0], new[-1, 1] - p1[1]) < 0.02:
            new[-1, :3] = p1
            if not checker.any_collision(new[:-1]):  # row j is already on the path
                return new
    return None
