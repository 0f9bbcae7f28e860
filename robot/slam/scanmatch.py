"""Correlative scan matching against a likelihood field (Olson 2009; Cartographer, Karto).

Why correlative: a laser scan has to be placed in a map with only a rough prior (odometry that
drifts, or a loop-closure guess metres off); gradient methods (ICP) fall into the nearest local
optimum, an exhaustive search over a window does not. The search is made fast in two levels:

1. ``LikelihoodField``: every map point splats ``exp(-d^2 / 2 sigma^2)`` into the cells around it
   (the likelihood that a beam ending there hit the map); a scan's score at a pose is the mean
   likelihood of its points, in [0, 1].
2. Coarse-to-fine: on the coarse level the field is max-pooled over ``pool`` cells, so a score
   evaluated every ``pool`` cells is an upper bound of the fine scores around it (as in
   Cartographer's precomputation grids); only the best coarse candidates are searched at full
   resolution, and the best fine pose is refined to sub-cell precision by Gauss-Newton on the
   bilinearly interpolated field (Cartographer's Ceres matcher, written out for three unknowns).

All kernels are numba-compiled and single-threaded, so a match is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from robot.geometry import Pose2D, wrap_angle


@numba.njit(cache=True)
def _splat(points: np.ndarray, ox: float, oy: float, res: float, w: int, h: int,
           sigma: float, radius: int) -> np.ndarray:
    field = np.zeros((h, w), dtype=np.float32)
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    for k in range(points.shape[0]):
        fx = (points[k, 0] - ox) / res
        fy = (points[k, 1] - oy) / res
        cx = math.floor(fx)
        cy = math.floor(fy)
        for j in range(cy - radius, cy + radius + 1):
            if j < 0 or j >= h:
                continue
            dy = (j + 0.5 - fy) * res
            for i in range(cx - radius, cx + radius + 1):
                if i < 0 or i >= w:
                    continue
                dx = (i + 0.5 - fx) * res
                v = math.exp(-(dx * dx + dy * dy) * inv2s2)
                if v > field[j, i]:
                    field[j, i] = v
    return field


@numba.njit(cache=True)
def _max_pool(field: np.ndarray, size: int) -> np.ndarray:
    """Max over the ``size`` x ``size`` block centred on each cell (separable, zero outside)."""
    h, w = field.shape
    half = size // 2
    tmp = np.zeros_like(field)
    for j in range(h):
        for i in range(w):
            m = 0.0
            for d in range(max(0, i - half), min(w, i + half + 1)):
                if field[j, d] > m:
                    m = field[j, d]
            tmp[j, i] = m
    out = np.zeros_like(field)
    for j in range(h):
        lo = max(0, j - half)
        hi = min(h, j + half + 1)
        for i in range(w):
            m = 0.0
            for d in range(lo, hi):
                if tmp[d, i] > m:
                    m = tmp[d, i]
            out[j, i] = m
    return out


@numba.njit(cache=True)
def _score_window(field: np.ndarray, px: np.ndarray, py: np.ndarray, ix0: int, iy0: int,
                  nx: int, ny: int, stride: int) -> np.ndarray:
    """Sum of field values at the (integer cell) points shifted by (ix0 + a*stride, iy0 + b*stride)."""
    h, w = field.shape
    out = np.zeros((ny, nx), dtype=np.float64)
    n = px.shape[0]
    for b in range(ny):
        sy = iy0 + b * stride
        for a in range(nx):
            sx = ix0 + a * stride
            s = 0.0
            for k in range(n):
                i = px[k] + sx
                j = py[k] + sy
                if 0 <= i < w and 0 <= j < h:
                    s += field[j, i]
            out[b, a] = s
    return out


@numba.njit(cache=True)
def _search_angles(field: np.ndarray, pts: np.ndarray, ox: float, oy: float, res: float, x: float,
                   y: float, thetas: np.ndarray, nwin: int) -> np.ndarray:
    """For each heading: best summed score over offsets -nwin..nwin cells, and that offset.

    Returns rows (score, ix, iy) per theta."""
    h, w = field.shape
    n = pts.shape[0]
    out = np.zeros((thetas.shape[0], 3))
    px = np.empty(n, dtype=np.int64)
    py = np.empty(n, dtype=np.int64)
    for t in range(thetas.shape[0]):
        c = math.cos(thetas[t])
        s = math.sin(thetas[t])
        for k in range(n):
            wx = x + c * pts[k, 0] - s * pts[k, 1]
            wy = y + s * pts[k, 0] + c * pts[k, 1]
            px[k] = math.floor((wx - ox) / res)
            py[k] = math.floor((wy - oy) / res)
        best = -1.0
        bi = 0
        bj = 0
        for b in range(-nwin, nwin + 1):
            for a in range(-nwin, nwin + 1):
                sc = 0.0
                for k in range(n):
                    i = px[k] + a
                    j = py[k] + b
                    if 0 <= i < w and 0 <= j < h:
                        sc += field[j, i]
                if sc > best:
                    best = sc
                    bi = a
                    bj = b
        out[t, 0] = best
        out[t, 1] = bi
        out[t, 2] = bj
    return out


@numba.njit(cache=True)
def _bilinear(field: np.ndarray, fx: np.ndarray, fy: np.ndarray):
    """Values and gradients (per cell) of the field at fractional cell coordinates (cell centres at k+0.5)."""
    h, w = field.shape
    n = fx.shape[0]
    val = np.zeros(n)
    gx = np.zeros(n)
    gy = np.zeros(n)
    for k in range(n):
        x = fx[k] - 0.5
        y = fy[k] - 0.5
        i = math.floor(x)
        j = math.floor(y)
        if i < 0 or j < 0 or i + 1 >= w or j + 1 >= h:
            continue
        ax = x - i
        ay = y - j
        f00 = field[j, i]
        f10 = field[j, i + 1]
        f01 = field[j + 1, i]
        f11 = field[j + 1, i + 1]
        val[k] = (f00 * (1 - ax) * (1 - ay) + f10 * ax * (1 - ay) + f01 * (1 - ax) * ay + f11 * ax * ay)
        gx[k] = (f10 - f00) * (1 - ay) + (f11 - f01) * ay
        gy[k] = (f01 - f00) * (1 - ax) + (f11 - f10) * ax
    return val, gx, gy


class LikelihoodField:
    """The likelihood field of a point map over a rectangle, with its max-pooled coarse level."""

    def __init__(self, points: np.ndarray, resolution: float = 0.05, sigma: float = 0.06,
                 margin: float = 1.0, bounds: tuple[float, float, float, float] | None = None,
                 pool: int = 5) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        if bounds is None:
            lo = pts.min(axis=0) - margin
            hi = pts.max(axis=0) + margin
        else:
            lo = np.array(bounds[:2], dtype=float)
            hi = np.array(bounds[2:], dtype=float)
            keep = np.all((pts >= lo) & (pts <= hi), axis=1)
            pts = np.ascontiguousarray(pts[keep])
        self.resolution = resolution
        self.origin = (float(lo[0]), float(lo[1]))
        self.width = math.ceil((hi[0] - lo[0]) / resolution) + 1
        self.height = math.ceil((hi[1] - lo[1]) / resolution) + 1
        radius = math.ceil(3.0 * sigma / resolution)
        self.field = _splat(pts, self.origin[0], self.origin[1], resolution, self.width, self.height,
                            sigma, radius)
        self.pool = pool
        self._coarse: np.ndarray | None = None

    @property
    def coarse(self) -> np.ndarray:
        """The field max-pooled over ``pool`` x ``pool`` cells centred on each cell (lazy)."""
        if self._coarse is None:
            self._coarse = _max_pool(self.field, self.pool)
        return self._coarse

    def cells(self, pts_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional cell coordinates of world points."""
        return ((pts_world[:, 0] - self.origin[0]) / self.resolution,
                (pts_world[:, 1] - self.origin[1]) / self.resolution)

    def score(self, pts_base: np.ndarray, pose: Pose2D) -> float:
        """Mean likelihood of the scan's points at ``pose`` (nearest cell)."""
        fx, fy = self.cells(pose.transform_points(pts_base))
        i = np.floor(fx).astype(np.int64)
        j = np.floor(fy).astype(np.int64)
        ok = (i >= 0) & (i < self.width) & (j >= 0) & (j < self.height)
        vals = np.zeros(len(pts_base))
        vals[ok] = self.field[j[ok], i[ok]]
        return float(vals.mean()) if len(vals) else 0.0


@dataclass(frozen=True)
class MatchResult:
    pose: Pose2D
    score: float  # mean likelihood of the scan's points at pose, 0..1
    ambiguity: float  # best score of a clearly different pose (>= 4 cells or 4 deg away), 0..1
    information: np.ndarray  # 3x3 Gauss-Newton information (J^T J) of the fit, in the pose's own frame


def _rotated_cells(lf: LikelihoodField, pts_base: np.ndarray, x: float, y: float, th: float):
    c, s = math.cos(th), math.sin(th)
    wx = x + c * pts_base[:, 0] - s * pts_base[:, 1]
    wy = y + s * pts_base[:, 0] + c * pts_base[:, 1]
    fx, fy = lf.cells(np.column_stack((wx, wy)))
    return np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)


def match(lf: LikelihoodField, pts_base: np.ndarray, prior: Pose2D, window_xy: float,
          window_th: float, coarse_step_th: float = math.radians(1.0), top_k: int = 12,
          refine: bool = True, prior_info: np.ndarray | None = None) -> MatchResult:
    """The best pose of the scan ``pts_base`` (base_link points) within the window around ``prior``.

    ``window_xy`` (m) and ``window_th`` (rad) are half-widths. Coarse: every ``coarse_step_th`` in
    angle and every ``pool`` cells on the max-pooled field; fine: the ``top_k`` coarse candidates
    searched cell by cell at a quarter of the coarse angle step; then Gauss-Newton refinement.

    ``prior_info`` (3x3, the prior's own frame): the prior is a measurement too (odometry), so the
    refinement minimises the scan misfit plus the prior's Mahalanobis term, and the result's
    information includes it. Along a corridor, where the scan pins nothing down, the pose then
    follows the prior instead of whichever near-equal cell the search happened to pick.
    """
    n = len(pts_base)
    if n == 0:
        return MatchResult(prior, 0.0, 0.0, np.zeros((3, 3)))
    res = lf.resolution
    pool = lf.pool
    half = pool // 2
    nwin = math.ceil(window_xy / res)
    n_th = math.ceil(window_th / coarse_step_th)
    if nwin <= 2 * pool:
        return _match_fine(lf, pts_base, prior, nwin, window_th, coarse_step_th / 4.0, refine, prior_info)
    thetas = prior.yaw + coarse_step_th * np.arange(-n_th, n_th + 1)
    # coarse level: offsets on a grid of stride `pool` cells, on the max-pooled field
    ncoarse = 2 * math.ceil(nwin / pool) + 1
    c0 = -(ncoarse // 2) * pool
    cands = []  # (upper bound, theta index, coarse ix, coarse iy)
    coarse = lf.coarse
    for t, th in enumerate(thetas):
        px, py = _rotated_cells(lf, pts_base, prior.x, prior.y, float(th))
        sc = _score_window(coarse, px, py, c0, c0, ncoarse, ncoarse, pool)
        flat = sc.ravel()
        k = min(top_k, flat.size)
        idx = np.argsort(-flat, kind="stable")[:k]
        for q in idx:
            b, a = divmod(int(q), ncoarse)
            cands.append((float(flat[q]), t, c0 + a * pool, c0 + b * pool))
    cands.sort(key=lambda c: (-c[0], c[1], c[2], c[3]))
    cands = cands[:top_k]
    # fine level around each coarse candidate
    fine_step = coarse_step_th / 4.0
    best: tuple[float, float, int, int] | None = None
    results: list[tuple[float, float, int, int]] = []
    for _, t, cx, cy in cands:
        for d in range(-2, 3):
            th = float(thetas[t]) + d * fine_step
            px, py = _rotated_cells(lf, pts_base, prior.x, prior.y, th)
            sc = _score_window(lf.field, px, py, cx - half, cy - half, pool, pool, 1)
            b, a = np.unravel_index(int(np.argmax(sc)), sc.shape)
            r = (float(sc[b, a]), th, cx - half + int(a), cy - half + int(b))
            results.append(r)
            if best is None or r[0] > best[0]:
                best = r
    assert best is not None
    _s_best, th, ix, iy = best
    # the best score of a clearly different pose: is the match unique?
    amb = 0.0
    for s, th2, ix2, iy2 in results:
        if (abs(ix2 - ix) >= 4 or abs(iy2 - iy) >= 4 or abs(wrap_angle(th2 - th)) >= math.radians(4.0)):
            amb = max(amb, s)
    pose = Pose2D(prior.x + ix * res, prior.y + iy * res, wrap_angle(th))
    return _finish(lf, pts_base, pose, amb / n, refine, prior, prior_info)


def _finish(lf, pts_base, pose, amb, refine, prior, prior_info) -> MatchResult:
    if refine:
        pose = refine_pose(lf, pts_base, pose, prior=prior if prior_info is not None else None,
                           prior_info=prior_info)
    info = information(lf, pts_base, pose)
    if prior_info is not None:
        info = info + prior_info
    return MatchResult(pose, lf.score(pts_base, pose), amb, info)


def _match_fine(lf: LikelihoodField, pts_base: np.ndarray, prior: Pose2D, nwin: int, window_th: float,
                step_th: float, refine: bool, prior_info: np.ndarray | None = None) -> MatchResult:
    """Exhaustive search cell by cell (small windows: the front end's)."""
    pts = np.ascontiguousarray(pts_base, dtype=np.float64)
    ox, oy = lf.origin
    coarse_step = 4 * step_th  # headings first every 4 steps, then every step around the best 3
    n_th = math.ceil(window_th / coarse_step)
    thetas = prior.yaw + coarse_step * np.arange(-n_th, n_th + 1)
    rows = _search_angles(lf.field, pts, ox, oy, lf.resolution, prior.x, prior.y, thetas, nwin)
    top = np.argsort(-rows[:, 0], kind="stable")[:3]
    fine = np.unique(np.concatenate([thetas[t] + step_th * np.arange(-3, 4) for t in top]))
    rows2 = _search_angles(lf.field, pts, ox, oy, lf.resolution, prior.x, prior.y, fine, nwin)
    t = int(np.argmax(rows2[:, 0]))
    th, ix, iy = float(fine[t]), int(rows2[t, 1]), int(rows2[t, 2])
    pose = Pose2D(prior.x + ix * lf.resolution, prior.y + iy * lf.resolution, wrap_angle(th))
    return _finish(lf, pts_base, pose, 0.0, refine, prior, prior_info)


def _jacobian(lf: LikelihoodField, pts_base: np.ndarray, x: float, y: float, th: float):
    """Residuals 1 - L(T p) and the Jacobian of L(T p) in world (x, y) and heading."""
    px, py = pts_base[:, 0], pts_base[:, 1]
    c, s = math.cos(th), math.sin(th)
    wx = x + c * px - s * py
    wy = y + s * px + c * py
    fx, fy = lf.cells(np.column_stack((wx, wy)))
    val, gx, gy = _bilinear(lf.field, fx, fy)
    gx = gx / lf.resolution
    gy = gy / lf.resolution
    jac = np.column_stack((gx, gy, gx * (-s * px - c * py) + gy * (c * px - s * py)))
    return 1.0 - val, jac


def information(lf: LikelihoodField, pts_base: np.ndarray, pose: Pose2D) -> np.ndarray:
    """J^T J of the fit at ``pose``, expressed in the pose's own frame (x forward, y left, yaw):
    large along directions the scan pins down, near zero along a corridor's axis."""
    _, jac = _jacobian(lf, pts_base, pose.x, pose.y, pose.yaw)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # world d(x, y) = R d(local)
    jl = jac @ m
    return jl.T @ jl


def refine_pose(lf: LikelihoodField, pts_base: np.ndarray, pose: Pose2D, iterations: int = 10,
                max_step: float = 0.1, prior: Pose2D | None = None,
                prior_info: np.ndarray | None = None, max_move: float = 0.3) -> Pose2D:
    """Gauss-Newton on sum (1 - L(T p))^2 (L bilinear), plus ``d^T prior_info d`` with ``d`` the
    pose's offset from ``prior`` in the prior's frame when given. Without a prior it is a local
    polish and keeps the correlative answer if it wanders more than two cells or 2 deg."""
    x, y, th = pose.x, pose.y, pose.yaw
    res = lf.resolution
    start = np.array([x, y, th])
    if prior is not None and prior_info is not None:
        c, s = math.cos(prior.yaw), math.sin(prior.yaw)
        jp = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world delta -> prior frame
        hp = jp.T @ prior_info @ jp
    for _ in range(iterations):
        r, jac = _jacobian(lf, pts_base, x, y, th)
        hmat = jac.T @ jac + 1e-6 * np.eye(3)
        g = jac.T @ r
        if prior is not None and prior_info is not None:
            d = np.array([x - prior.x, y - prior.y, wrap_angle(th - prior.yaw)])
            hmat = hmat + hp
            g = g - hp @ d
        step = np.linalg.solve(hmat, g)
        nrm = math.hypot(step[0], step[1])
        if nrm > max_step:
            step *= max_step / nrm
        step[2] = min(max(step[2], -math.radians(1.0)), math.radians(1.0))
        x, y, th = x + step[0], y + step[1], th + step[2]
        if nrm < 1e-4 and abs(step[2]) < 1e-5:
            break
    reach = 2 * res if prior is None else max_move
    if math.hypot(x - start[0], y - start[1]) > reach or abs(th - start[2]) > math.radians(2):
        return pose  # the polish wandered off: keep the correlative answer
    return Pose2D(x, y, wrap_angle(th))


def warm_up() -> None:
    """Load (or compile) every numba kernel on a tiny problem, so a caller timing scans does not
    charge the one-off load to its first scan."""
    pts = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.5], [0.5, -1.0]] * 5)
    lf = LikelihoodField(pts, 0.05, 0.05)
    match(lf, pts, Pose2D(), 0.5, math.radians(3.0))
    match(lf, pts, Pose2D(), 0.1, math.radians(3.0), prior_info=np.eye(3))


def voxel_filter(pts: np.ndarray, size: float) -> np.ndarray:
    """One point per ``size`` cell (the first in order), so dense walls do not outvote sparse ones."""
    if len(pts) == 0:
        return pts
    keys = np.floor(pts / size).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return pts[np.sort(first)]
