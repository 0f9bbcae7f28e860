"""Refine a rough initial pose by matching one scan against the map (correlative scan matching).

An operator's initial pose (console, API, a scenario's estimate) can be a metre and 30 degrees
off; AMCL, spread around it, then scores the scan badly, reports ``lost`` and the navigator stops.
So before the robot moves, ``PoseRefiner.refine`` searches a window of x, y and yaw around the
pose for the placement of the scan that fits the map best (Olson's correlative matching, as
Cartographer's and Karto's, on the distance field AMCL's likelihood field already holds):

1. coarse: every 0.1 m and 2 deg over +-1.2 m and +-35 deg, base_link only where the map is
   free, each pose scored by the mean of exp(-d^2 / 2 sigma^2) over the beam end points (d: the
   end point's distance to the nearest mapped obstacle), with a wide sigma (0.2 m) so that the
   true pose, at most half a step away, still scores high;
2. the best few distinct coarse poses are searched again finer (2.5 cm, 0.5 deg, sigma 0.08 m) and
   the best of them finest (5 mm, 0.1 deg, sigma 0.03 m, every valid beam; the window moved
   until the best lies inside it);
3. judgement: the match must explain the scan (``min_score`` of the beams' fit with AMCL's
   sigma) and no other distinct place in the window may fit almost as well (a look-alike: the
   scan cannot tell them apart). If the search fails but the pose as given already fits, it is
   kept (the operator's pose plus a scan that agrees). Else the robot cannot localize there.

Pure numpy, no state beyond the map's tables; time is not involved. About 20-60 ms per call for a
541-beam scan on this machine (``benchmarks/bench_pose_refine.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OccupancyGrid
from robot.messages import LaserScan
from robot.nav.amcl_sensor import _GridFrame


@dataclass(frozen=True)
class RefineConfig:
    window_xy_m: float = 1.2  # +- around the given pose (the issue asks for 1 m)
    window_yaw_rad: float = math.radians(35.0)  # +- (the issue asks for 30 deg)
    coarse_xy_m: float = 0.10
    coarse_yaw_rad: float = math.radians(2.0)
    coarse_sigma_m: float = 0.20
    coarse_beams: int = 60
    candidates: int = 6  # distinct coarse poses searched again finer
    distinct_xy_m: float = 0.4  # poses farther apart than this (or distinct_yaw) are different places
    distinct_yaw_rad: float = math.radians(8.0)
    fine_xy_m: float = 0.025
    fine_yaw_rad: float = math.radians(0.5)
    fine_sigma_m: float = 0.08
    fine_beams: int = 180
    finest_xy_m: float = 0.005
    finest_yaw_rad: float = math.radians(0.1)
    finest_sigma_m: float = 0.03
    score_sigma_m: float = 0.08  # the fit judged (AMCL's sigma_hit, as the localization score)
    # At least this fit: correct matches fit 0.99 on the drawn maps with the simulated laser; a wrong
    # corridor 1.3 m from the right one fitted 0.79 (localization's CONFIDENT_MIN_SCORE is 0.75).
    min_score: float = 0.8
    ambiguity_margin: float = 0.06  # another place within this much of the best fit: ambiguous
    min_clearance_m: float = 0.10  # base_link this far from any wall (as global localization)
    min_beams: int = 20  # fewer valid returns: no evidence, nothing is refined

    def __post_init__(self) -> None:
        for name in ("window_xy_m", "window_yaw_rad", "coarse_xy_m", "coarse_yaw_rad", "fine_xy_m",
                     "fine_yaw_rad", "finest_xy_m", "finest_yaw_rad", "coarse_sigma_m", "fine_sigma_m",
                     "finest_sigma_m", "score_sigma_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"pose refinement: {name} must be positive")
        if not 0 < self.min_score <= 1:
            raise ValueError("pose refinement: min_score must be in (0, 1]")


@dataclass(frozen=True)
class Refinement:
    """What the search found. ``ok``: ``pose`` may be used; else ``reason`` says why not."""

    ok: bool
    pose: Pose2D  # the refined pose (or the given one, when kept or when nothing was found)
    score: float  # fit of the scan at ``pose`` (0..1, sigma ``score_sigma_m``)
    prior_score: float  # fit at the pose as given
    runner_up: float  # fit of the best other distinct place in the window (0: none)
    reason: str
    beams: int  # valid beams used


def _axis(half: float, step: float) -> np.ndarray:
    n = math.floor(half / step + 1e-9)
    return np.arange(-n, n + 1) * step


class PoseRefiner:
    """Correlative scan matching of one scan against one map; see the module docstring."""

    def __init__(self, grid: OccupancyGrid, config: RefineConfig | None = None,
                 frame: _GridFrame | None = None) -> None:
        self.config = config or RefineConfig()
        self.grid = grid
        self.frame = frame if frame is not None else _GridFrame(grid)
        self._tables: dict[float, np.ndarray] = {}
        # base_link may stand where the map is known free and clear of walls
        f = self.frame
        ok = np.zeros((f.height + 2, f.width + 2), dtype=bool)
        up = f.height // grid.height
        free = np.repeat(np.repeat(grid.data == 0, up, axis=0), up, axis=1)
        ok[1:-1, 1:-1] = free & (f.dist > self.config.min_clearance_m)
        self._standable = ok.ravel()

    def _table(self, sigma: float) -> np.ndarray:
        t = self._tables.get(sigma)
        if t is None:
            f = self.frame
            d = np.minimum(f.dist.astype(np.float64), 4.0 * sigma)
            pad = np.zeros((f.height + 2, f.width + 2), dtype=np.float32)
            pad[1:-1, 1:-1] = np.exp(-(d * d) / (2 * sigma * sigma))
            t = self._tables[sigma] = pad.ravel()
        return t

    def _index(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat indices into the padded tables of grid-frame points in metres (off-map: the pad)."""
        f = self.frame
        inv = 1.0 / f.res
        cx = np.clip(x * inv + 1.0, 0.0, f.width + 1).astype(np.int32)
        cy = np.clip(y * inv + 1.0, 0.0, f.height + 1).astype(np.int32)
        return cy * np.int32(f.width + 2) + cx

    def scores(self, poses: np.ndarray, points: np.ndarray, sigma: float) -> np.ndarray:
        """(N,) mean fit of ``points`` (B, 2 in base_link) placed at each of ``poses`` (N, 3, map)."""
        table = self._table(sigma)
        gx, gy, gth = self.frame.poses_to_grid(poses)
        out = np.empty(len(poses))
        chunk = max(1, 400_000 // max(1, len(points)))
        px, py = points[:, 0].astype(np.float32), points[:, 1].astype(np.float32)
        for i in range(0, len(poses), chunk):
            c = np.cos(gth[i:i + chunk]).astype(np.float32)[:, None]
            s = np.sin(gth[i:i + chunk]).astype(np.float32)[:, None]
            x = gx[i:i + chunk, None].astype(np.float32) + c * px - s * py
            y = gy[i:i + chunk, None].astype(np.float32) + s * px + c * py
            out[i:i + chunk] = table[self._index(x, y)].mean(axis=1)
        return out

    def _standable_mask(self, poses: np.ndarray) -> np.ndarray:
        gx, gy, _ = self.frame.poses_to_grid(poses)
        return self._standable[self._index(gx, gy)]

    @staticmethod
    def _grid(center: np.ndarray, half_xy: float, step_xy: float, half_yaw: float,
              step_yaw: float) -> np.ndarray:
        ax, ay = _axis(half_xy, step_xy), _axis(half_yaw, step_yaw)
        dx, dy, dth = np.meshgrid(ax, ax, ay, indexing="ij")
        return np.column_stack([center[0] + dx.ravel(), center[1] + dy.ravel(), center[2] + dth.ravel()])

    def _local_best(self, center: np.ndarray, half_xy: float, step_xy: float, half_yaw: float,
                    step_yaw: float, points: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
        cand = self._grid(center, half_xy, step_xy, half_yaw, step_yaw)
        keep = self._standable_mask(cand)
        if not keep.any():
            return center, 0.0
        cand = cand[keep]
        sc = self.scores(cand, points, sigma)
        i = int(np.argmax(sc))
        return cand[i], float(sc[i])

    def refine(self, scan: LaserScan, prior: Pose2D) -> Refinement:
        """Search the window around ``prior`` for the pose at which ``scan`` fits the map best."""
        c = self.config
        pts_all = scan.points_in_base()
        n = len(pts_all)
        p0 = np.array([prior.x, prior.y, prior.yaw])
        if n < c.min_beams:
            return Refinement(False, prior, 0.0, 0.0, 0.0,
                              f"the scan has {n} returns (fewer than {c.min_beams}): nothing to match", n)

        def subsample(k: int) -> np.ndarray:
            return pts_all if n <= k else pts_all[np.round(np.linspace(0, n - 1, k)).astype(np.int64)]

        coarse_pts, fine_pts = subsample(c.coarse_beams), subsample(c.fine_beams)
        prior_score = float(self.scores(p0[None, :], pts_all, c.score_sigma_m)[0])
        # 1. coarse
        cand = self._grid(p0, c.window_xy_m, c.coarse_xy_m, c.window_yaw_rad, c.coarse_yaw_rad)
        cand = cand[self._standable_mask(cand)]
        if len(cand) == 0:
            return Refinement(False, prior, prior_score, prior_score, 0.0,
                              f"no free place within {c.window_xy_m:g} m of the pose", n)
        sc = self.scores(cand, coarse_pts, c.coarse_sigma_m)
        # 2. the best distinct coarse poses, each refined
        picked: list[np.ndarray] = []
        for i in np.argsort(-sc):
            p = cand[i]
            if all(not self._same_place(p, q) for q in picked):
                picked.append(p)
                if len(picked) >= c.candidates:
                    break
        refined = []
        for p in picked:
            q, _ = self._local_best(p, c.coarse_xy_m, c.fine_xy_m, c.coarse_yaw_rad, c.fine_yaw_rad,
                                    fine_pts, c.fine_sigma_m)
            refined.append((float(self.scores(q[None, :], pts_all, c.score_sigma_m)[0]), q))
        refined.sort(key=lambda t: -t[0])
        _, best = refined[0]
        for _ in range(4):  # the finest window, moved until its best lies inside it (a hill climb)
            prev = best
            best, _ = self._local_best(best, c.fine_xy_m, c.finest_xy_m, c.fine_yaw_rad, c.finest_yaw_rad,
                                       pts_all, c.finest_sigma_m)
            if (abs(best[0] - prev[0]) < c.fine_xy_m - 1e-9 and abs(best[1] - prev[1]) < c.fine_xy_m - 1e-9
                    and abs(best[2] - prev[2]) < c.fine_yaw_rad - 1e-9):
                break
        score = float(self.scores(best[None, :], pts_all, c.score_sigma_m)[0])
        others = [s for s, q in refined[1:] if not self._same_place(q, best)]
        runner_up = max(others, default=0.0)
        pose = Pose2D(float(best[0]), float(best[1]), wrap_angle(float(best[2])))
        if score >= c.min_score and runner_up < score - c.ambiguity_margin:
            return Refinement(True, pose, score, prior_score, runner_up,
                              f"scan matched the map ({score:.0%} fit), "
                              f"{math.hypot(best[0] - p0[0], best[1] - p0[1]):.2f} m / "
                              f"{math.degrees(abs(wrap_angle(best[2] - p0[2]))):.1f} deg from the pose given",
                              n)
        if prior_score >= c.min_score:
            return Refinement(True, prior, prior_score, prior_score, runner_up,
                              f"kept the pose given: its scan fits ({prior_score:.0%}) and the search "
                              f"found no unique better place", n)
        if score >= c.min_score:
            why = (f"several places within {c.window_xy_m:g} m / {math.degrees(c.window_yaw_rad):.0f} deg "
                   f"fit the scan ({score:.0%} and {runner_up:.0%})")
        else:
            why = (f"the scan matches the map nowhere within {c.window_xy_m:g} m / "
                   f"{math.degrees(c.window_yaw_rad):.0f} deg of the pose (best fit {score:.0%}, "
                   f"{c.min_score:.0%} needed)")
        return Refinement(False, prior, score, prior_score, runner_up, why, n)

    def _same_place(self, a: np.ndarray, b: np.ndarray) -> bool:
        c = self.config
        return (math.hypot(a[0] - b[0], a[1] - b[1]) < c.distinct_xy_m
                and abs(wrap_angle(float(a[2] - b[2]))) < c.distinct_yaw_rad)
