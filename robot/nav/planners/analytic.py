"""Analytic connections to the exact goal pose, and the cost model they share with the search.

A motion is a list of segments ``(gear, length, dyaw)``: ``gear`` +1 forward, -1 reverse, 0 pivot;
``length`` the signed distance base_link travels (0 for a pivot); ``dyaw`` the heading change.
Two families connect a search node to the goal:
- Reeds-Shepp curves (``rsplan``) at a turning radius the steering can hold comfortably, and
- pivot-straight-pivot (turn in place to face the goal or away from it, drive straight, turn in
  place to the goal heading), which only this robot can do.
Unlike Nav2 Smac, candidates are ranked by the same cost as the search, so the gear-change
penalty, the reverse weight and the steering swing time apply to analytic expansions too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from rsplan import planner as rs_planner

from robot.geometry import wrap_angle
from robot.kinematics import curvature_to_steering
from robot.nav.collision import FootprintChecker, pose_collides
from robot.nav.planners.primitives import arc_poses, n_samples_for
from robot.params import DEFAULT_PARAMS, RobotParams

Segment = tuple[int, float, float]


@dataclass(frozen=True)
class CostModel:
    """Costs in seconds of robot time (so they add up with the steering swing time)."""

    speed_mps: float = 0.5  # rear-wheel speed the plan is costed at (nominal navigation speed)
    reverse_weight: float = 1.5  # reversing is slower and blind (no sensors look backwards)
    gear_change_s: float = 4.0  # stop, swing, start again
    steering_rate_rad_s: float = DEFAULT_PARAMS.steering_rate_rad_s
    steering_weight: float = 1.0  # weight of the wheel's swing time
    steering_flip_s: float = 0.3  # extra for changing steering direction (left <-> right)
    pivot_weight: float = 1.0
    wheelbase_m: float = DEFAULT_PARAMS.wheelbase_m

    def segment_phi(self, seg: Segment, phi_prev: float, params: RobotParams) -> float:
        gear, length, dyaw = seg
        if gear == 0:
            return math.copysign(math.pi / 2, phi_prev if phi_prev != 0 else 1.0)
        return curvature_to_steering(dyaw / length, params) if abs(length) > 1e-12 else 0.0

    def sequence_cost(self, segs: list[Segment], phi0: float, gear0: int,
                      params: RobotParams) -> tuple[float, float, int]:
        """(cost, final steering angle, final gear) of driving ``segs`` from steering ``phi0``."""
        cost, phi, gear = 0.0, phi0, gear0
        l = self.wheelbase_m
        for seg in segs:
            g, length, dyaw = seg
            ph = self.segment_phi(seg, phi, params)
            if g == 0:
                move = self.pivot_weight * l * abs(dyaw) / self.speed_mps
            else:
                wheel = math.hypot(length, l * dyaw)
                move = wheel / self.speed_mps * (self.reverse_weight if g < 0 else 1.0)
            cost += move + self.steering_weight * abs(ph - phi) / self.steering_rate_rad_s
            if ph * phi < 0 and g != 0:
                cost += self.steering_flip_s
            if g != 0 and gear != 0 and g != gear:
                cost += self.gear_change_s
            phi = ph
            if g != 0:
                gear = g
        return cost, phi, gear


def segments_to_rows(start: tuple[float, float, float], segs: list[Segment], resolution: float,
                     params: RobotParams) -> np.ndarray:
    """(N, 4) rows x, y, yaw, direction sampled so no footprint point moves more than a cell per row.

    The first row is the start pose (direction of the first segment)."""
    x, y, yaw = start
    rows = [np.array([[x, y, yaw, segs[0][0] if segs else 0.0]])]
    for g, length, dyaw in segs:
        n = n_samples_for(length, dyaw, resolution, params)
        if g == 0:
            rel = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), np.linspace(0.0, dyaw, n + 1)])
        else:
            rel = arc_poses(length, dyaw, n)
        c, s = math.cos(yaw), math.sin(yaw)
        px = x + c * rel[1:, 0] - s * rel[1:, 1]
        py = y + s * rel[1:, 0] + c * rel[1:, 1]
        pyaw = yaw + rel[1:, 2]
        rows.append(np.column_stack([px, py, pyaw, np.full(n, float(g))]))
        x, y, yaw = float(px[-1]), float(py[-1]), float(pyaw[-1])
    out = np.vstack(rows)
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return out


@njit(cache=True, nogil=True)
def _segments_free(x, y, yaw, segs, res, reach, skip_last, o_x, o_y, o_yaw, prefix, dist, inv_res, cbins,
                   csub, runs, offs, free_d, hit_d, outside, discs, disc_d):
    """True when the footprint stays clear along the segments (sampled as segments_to_rows does)."""
    co = math.cos(o_yaw)
    so = math.sin(o_yaw)
    for k in range(segs.shape[0]):
        g = segs[k, 0]
        length = segs[k, 1]
        dyaw = segs[k, 2]
        n = max(1, math.ceil((abs(length) + reach * abs(dyaw)) / res))
        c = math.cos(yaw)
        s = math.sin(yaw)
        for i in range(1, n + 1):
            t = i / n
            th = dyaw * t
            if g == 0:
                rx = 0.0
                ry = 0.0
            elif abs(dyaw) < 1e-12:
                rx = length * t
                ry = 0.0
            else:
                r = length / dyaw
                rx = r * math.sin(th)
                ry = r * (1.0 - math.cos(th))
            px = x + c * rx - s * ry
            py = y + s * rx + c * ry
            dx = px - o_x
            dy = py - o_y
            if skip_last and k == segs.shape[0] - 1 and i == n:
                break
            if pose_collides(prefix, dist, co * dx + so * dy, -so * dx + co * dy, yaw + th - o_yaw, inv_res,
                             cbins, csub, runs, offs, free_d, hit_d, outside, discs, disc_d):
                return False
            if i == n:
                x = px
                y = py
                yaw = yaw + th
    return True


def segments_free(start: tuple[float, float, float], segs: list[Segment], checker: FootprintChecker,
                  skip_last: bool = False) -> bool:
    """Collision-free check of a segment list without building its rows (fast rejection).

    ``skip_last`` leaves the final pose out (the caller checks it, e.g. a goal, with another checker)."""
    if not segs:
        return skip_last or not checker.collides(*start)
    arr = np.asarray(segs, dtype=float).reshape(-1, 3)
    o = checker.origin
    return bool(_segments_free(start[0], start[1], start[2], arr, checker.resolution, checker.circumscribed_m,
                               skip_last, o.x, o.y, o.yaw, *checker.kernel_args))


def reeds_shepp_candidates(start: tuple[float, float, float], goal: tuple[float, float, float],
                           radius: float) -> list[list[Segment]]:
    """All Reeds-Shepp words rsplan finds between the poses, as segment lists."""
    solve = getattr(rs_planner, "_solve_path", None)
    try:
        if solve is not None:
            paths = solve(start, goal, radius, 0.1)
        else:  # public API: only the shortest
            paths = [rs_planner.path(start, goal, radius, 0.0, 0.1)]
    except (ValueError, ZeroDivisionError, IndexError):
        return []
    out = []
    for p in paths:
        segs: list[Segment] = []
        for sg in p.segments:
            d = int(sg.direction)
            length = abs(float(sg.length))
            if length < 1e-9:
                continue
            if sg.type == "straight":
                segs.append((d, d * length, 0.0))
            else:
                turn = length / radius
                dyaw = d * turn if sg.type == "left" else -d * turn
                segs.append((d, d * length, dyaw))
        if segs:
            out.append(segs)
    return out


def pivot_straight_pivot(start: tuple[float, float, float], goal: tuple[float, float, float],
                         min_pivot_rad: float = 1e-6) -> list[list[Segment]]:
    """Turn in place towards (or away from) the goal, drive straight, turn to the goal heading."""
    x0, y0, th0 = start
    x1, y1, th1 = goal
    dx, dy = x1 - x0, y1 - y0
    d = math.hypot(dx, dy)
    out = []
    if d < 1e-9:
        dth = wrap_angle(th1 - th0)
        return [[(0, 0.0, dth)]] if abs(dth) > min_pivot_rad else [[]]
    bearing = math.atan2(dy, dx)
    for gear, face in ((1, bearing), (-1, bearing + math.pi)):
        a = wrap_angle(face - th0)
        b = wrap_angle(th1 - face)
        segs: list[Segment] = []
        if abs(a) > min_pivot_rad:
            segs.append((0, 0.0, a))
        segs.append((gear, gear * d, 0.0))
        if abs(b) > min_pivot_rad:
            segs.append((0, 0.0, b))
        out.append(segs)
    return out


def rows_to_segments(rows: np.ndarray) -> list[Segment]:
    """The segments of a sampled path: consecutive steps of one gear and one curvature merged.

    Row i's direction is the gear of the step from row i-1 to row i (robot.nav.path)."""
    if len(rows) < 2:
        return []
    d = np.diff(rows[:, :3], axis=0)
    gear = rows[1:, 3].astype(np.int64)
    dyaw = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    length = np.where(gear == 0, 0.0, gear * np.hypot(d[:, 0], d[:, 1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(np.abs(length) > 1e-12, dyaw / length, 0.0)
    new = np.ones(len(gear), dtype=bool)
    new[1:] = (gear[1:] != gear[:-1]) | (np.abs(kappa[1:] - kappa[:-1]) > 1e-3 * (1.0 + np.abs(kappa[1:])))
    starts = np.flatnonzero(new)
    lens = np.add.reduceat(length, starts)
    dyaws = np.add.reduceat(dyaw, starts)
    return [(int(gear[k]), float(lens[n]), float(dyaws[n])) for n, k in enumerate(starts)]
