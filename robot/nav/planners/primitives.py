"""Motion primitives of the forklift for the lattice search, derived from its kinematics.

Every primitive starts at a heading-bin centre and ends on one (heading changes are whole bins),
so search states carry exact headings. Families:
- forward / reverse straight segments,
- forward / reverse arcs at a few curvatures (steering angle ``phi = atan(-l * kappa)``, the same
  wheel angle in either gear, robot.kinematics.curvature_to_steering),
- pivots about base_link (rear wheel at +-90 deg, ``v = 0``), which only this robot can do.
Each primitive carries its swept poses, sampled so that no footprint point moves more than one map
cell between two samples; the planner's FootprintChecker adds half a cell of margin, so the check
covers the whole swept area, not just the sampled poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.footprint import circumscribed_radius
from robot.kinematics import curvature_to_steering
from robot.params import DEFAULT_PARAMS, RobotParams

GEAR_FORWARD = 1
GEAR_REVERSE = -1
GEAR_PIVOT = 0


@dataclass(frozen=True)
class PrimitiveSet:
    heading_bins: int
    samples: np.ndarray  # (P, S, 3) poses relative to the start at heading 0 (x, y, dyaw); padded
    n_samples: np.ndarray  # (P,) samples used, the last one is the end pose
    order: np.ndarray  # (P, S) sample indices in checking order: end pose first, then bisection
    max_shift: np.ndarray  # (P,) largest distance of a sample's base_link from the start
    dk: np.ndarray  # (P,) heading change in bins
    gear: np.ndarray  # (P,) +1 forward, -1 reverse, 0 pivot
    phi: np.ndarray  # (P,) steering angle (rad); pivots: +pi/2 (the planner picks the nearer sign)
    length: np.ndarray  # (P,) signed distance travelled by base_link (0 for pivots)
    wheel_length: np.ndarray  # (P,) distance rolled by the rear wheel (what the speed limit bounds)


def arc_poses(length: float, dyaw: float, n: int) -> np.ndarray:
    """(n+1, 3) poses from the origin along a constant-curvature motion (signed length)."""
    s = np.linspace(0.0, 1.0, n + 1)
    th = dyaw * s
    if abs(dyaw) < 1e-12:
        return np.column_stack([length * s, np.zeros_like(s), th])
    r = length / dyaw
    return np.column_stack([r * np.sin(th), r * (1.0 - np.cos(th)), th])


def n_samples_for(length: float, dyaw: float, resolution: float, params: RobotParams) -> int:
    """Steps so that no footprint point moves more than one cell per step."""
    reach = abs(length) + circumscribed_radius(params) * abs(dyaw)
    return max(1, math.ceil(reach / resolution))


def bisection_order(n: int) -> np.ndarray:
    """Indices 0..n-1 with n-1 first, then midpoints of ever finer halvings (finds collisions early)."""
    out = [n - 1]
    seen = {n - 1}
    spans = [(-1, n - 1)]
    while spans:
        nxt = []
        for a, b in spans:
            if b - a < 2:
                continue
            m = (a + b) // 2
            if m not in seen:
                out.append(m)
                seen.add(m)
            nxt += [(a, m), (m, b)]
        spans = nxt
    out += [i for i in range(n) if i not in seen]
    return np.asarray(out, dtype=np.int64)


def build_primitives(params: RobotParams = DEFAULT_PARAMS, resolution: float = 0.05, heading_bins: int = 72,
                     step_m: float = 0.3, arc_bins: tuple[int, ...] = (1, 2, 4),
                     pivot_bins: tuple[int, ...] = (1, 3, 9, 18), allow_reverse: bool = True) -> PrimitiveSet:
    if step_m <= 0:
        raise ValueError(f"step_m must be positive, got {step_m}")
    dth = 2.0 * math.pi / heading_bins
    l = params.wheelbase_m
    specs: list[tuple[float, int, int]] = []  # (signed length, dk, gear)
    gears = (GEAR_FORWARD, GEAR_REVERSE) if allow_reverse else (GEAR_FORWARD,)
    for g in gears:
        specs.append((g * step_m, 0, g))
        for b in arc_bins:
            for sgn in (1, -1):
                specs.append((g * step_m, sgn * b, g))
    for b in pivot_bins:
        for sgn in (1, -1):
            specs.append((0.0, sgn * b, GEAR_PIVOT))
    poses, dks, gs, phis, lens, wls = [], [], [], [], [], []
    for length, dk, g in specs:
        dyaw = dk * dth
        n = n_samples_for(length, dyaw, resolution, params)
        if g == GEAR_PIVOT:
            p = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), np.linspace(0.0, dyaw, n + 1)])
            phi = math.pi / 2
            wl = l * abs(dyaw)
        else:
            p = arc_poses(length, dyaw, n)
            kappa = dyaw / length
            phi = curvature_to_steering(kappa, params)
            if abs(phi) > params.steering_limit_rad:
                raise ValueError(f"arc of curvature {kappa:.2f} 1/m exceeds the steering limit")
            wl = abs(length) * math.sqrt(1.0 + (l * kappa) ** 2)
        poses.append(p[1:])  # the start pose is the parent's end pose, already checked
        dks.append(dk)
        gs.append(g)
        phis.append(phi)
        lens.append(length)
        wls.append(wl)
    smax = max(len(p) for p in poses)
    samples = np.zeros((len(poses), smax, 3))
    for i, p in enumerate(poses):
        samples[i, : len(p)] = p
    order = np.zeros((len(poses), smax), dtype=np.int64)
    for i, p in enumerate(poses):
        order[i, : len(p)] = bisection_order(len(p))
    return PrimitiveSet(
        heading_bins=heading_bins, samples=samples, n_samples=np.array([len(p) for p in poses], np.int64),
        order=order, max_shift=np.array([float(np.hypot(p[:, 0], p[:, 1]).max()) for p in poses]),
        dk=np.array(dks, np.int64), gear=np.array(gs, np.int64), phi=np.array(phis),
        length=np.array(lens), wheel_length=np.array(wls),
    )
