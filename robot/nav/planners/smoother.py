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


def _rows_cost(rows: np.ndarray, cost: CostModel, params: RobotParams, phi0: float, gear0: int) -> float:
    return cost.sequence_cost(rows_to_segments(rows), phi0, gear0, params)[0]


def _entry_state(rows: np.ndarray, i: int, cost: CostModel, params: RobotParams,
                 phi_start: float) -> tuple[float, int]:
    """Steering angle and gear the robot has on arriving at row i."""
    if i == 0:
        return phi_start, 0
    segs = rows_to_segments(rows[: i + 1])
    _, phi, gear = cost.sequence_cost(segs, phi_start, 0, params)
    return phi, gear


def smooth_path(rows: np.ndarray, checker: FootprintChecker, cost: CostModel, params: RobotParams,
                radius: float, resolution: float, phi_start: float = 0.0, max_attempts: int = 12,
                anchor_every: int = 6) -> np.ndarray:
    """Greedy shortcutting from the start: from each anchor, jump to the farthest pose reachable by a
    cheaper, collision-free analytic connection (trying halving distances)."""
    n = len(rows)
    if n < 4:
        return rows
    out = [rows[:1]]
    i = 0
    attempts = 0
    while i < n - 1 and attempts < max_attempts:
        phi_i, gear_i = _entry_state(rows, i, cost, params, phi_start)
        span = n - 1 - i
        jumped = False
        while span >= 2 * anchor_every and attempts < max_attempts:
            j = i + span
            attempts += 1
            old = _rows_cost(rows[i : j + 1], cost, params, phi_i, gear_i)
            p0 = tuple(rows[i, :3])
            p1 = tuple(rows[j, :3])
            best = None
            for segs in pivot_straight_pivot(p0, p1) + reeds_shepp_candidates(p0, p1, radius):
                if not segs:
                    continue
                c = cost.sequence_cost(segs, phi_i, gear_i, params)[0]
                if c < old - 1e-6 and (best is None or c < best[0]):
                    best = (c, segs)
            if best is not None and segments_free(p0, best[1], checker, skip_last=True):
                new = segments_to_rows(p0, best[1], resolution, params)
                if math.hypot(new[-1, 0] - p1[0], new[-1, 1] - p1[1]) < 0.02:
                    new[-1, :3] = p1
                    if not checker.any_collision(new[:-1]):  # row j is already on the path
                        out.append(new[1:])
                        i = j
                        jumped = True
                        break
            span //= 2
        if not jumped:
            step = min(anchor_every, n - 1 - i)
            out.append(rows[i + 1 : i + step + 1])
            i += step
    if i < n - 1:
        out.append(rows[i + 1 :])
    res = np.vstack(out)
    res[0, 3] = res[1, 3] if len(res) > 1 else res[0, 3]
    return res
