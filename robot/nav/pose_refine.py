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
   The coarse stage and the choice among places that fit about as well weigh the fit less a
   slight pull towards the pose given (``prior_pull``), so where the scan cannot tell places apart
   the nearest one wins instead of an arbitrary one; the fine stages follow the fit alone;
3. judgement: the match must explain the scan (``min_score`` of the beams' fit with AMCL's
   sigma). ``unique`` says no other distinct place in the window fits almost as well (else the one
   nearest the pose given is taken, and AMCL keeps the uncertainty it was given). If no place
   fits but the pose as given does, it is kept; a scan with hardly any returns (nothing in range)
   keeps it too. Otherwise the robot cannot localize there.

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
    # Candidates are ranked by the fit less prior_pull x (distance / window + yaw offset / yaw
    # window): among places that fit equally the one nearest the pose given wins; a clearly better
    # fit farther away still does (1.2 m costs 0.03 of fit).
    prior_pull: float = 0.03
    keep_margin: float = 0.1  # a pose given that fits is kept unless a unique match fits this much better
    # A unique match must also be constrained: the fit drops at least min_drop within probe_xy_m
    # (either way) in x and in y and within probe_yaw_rad in yaw.
    probe_xy_m: float = 0.05
    probe_yaw_rad: float = math.radians(1.0)
    min_drop: float = 0.03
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
    # one place fits clearly best (AMCL may start tight there); False: the pose kept as given, or
    # one of several places that fit about as well (AMCL keeps the uncertainty it was given)
    unique: bool = True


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

    def _pull(self, poses: np.ndarray, p0: np.ndarray) -> np.ndarray:
        """The objective's preference for poses near the one given (see ``prior_pull``)."""
        c = self.config
        d = np.hypot(poses[:, 0] - p0[0], poses[:, 1] - p0[1]) / c.window_xy_m
        dyaw = np.abs(np.arctan2(np.sin(poses[:, 2] - p0[2]), np.cos(poses[:, 2] - p0[2]))) / c.window_yaw_rad
        return c.prior_pull * (d + dyaw)

    def _local_best(self, center: np.ndarray, half_xy: float, step_xy: float, half_yaw: float,
                    step_yaw: float, points: np.ndarray, sigma: float) -> np.ndarray:
        cand = self._grid(center, half_xy, step_xy, half_yaw, step_yaw)
        keep = self._standable_mask(cand)
        if not keep.any():
            return center
        cand = cand[keep]
        return cand[int(np.argmax(self.scores(cand, points, sigma)))]

    def refine(self, scan: LaserScan, prior: Pose2D) -> Refinement:
        """Search the window around ``prior`` for the pose at which ``scan`` fits the map best."""
        c = self.config
        pts_all = scan.points_in_base()
        n = len(pts_all)
        p0 = np.array([prior.x, prior.y, prior.yaw])
        if n < c.min_beams:
            return Refinement(True, prior, 0.0, 0.0, 0.0,
                              f"the scan has {n} returns (fewer than {c.min_beams}): nothing to match, "
                              "the pose is kept as given", n, unique=False)

        def subsample(k: int) -> np.ndarray:
            return pts_all if n <= k else pts_all[np.round(np.linspace(0, n - 1, k)).astype(np.int64)]

        def fit(q: np.ndarray) -> float:
            return float(self.scores(q[None, :], pts_all, c.score_sigma_m)[0])

        coarse_pts, fine_pts = subsample(c.coarse_beams), subsample(c.fine_beams)
        prior_score = fit(p0)
        # 1. coarse
        cand = self._grid(p0, c.window_xy_m, c.coarse_xy_m, c.window_yaw_rad, c.coarse_yaw_rad)
        cand = cand[self._standable_mask(cand)]
        if len(cand) == 0:
            if prior_score >= c.min_score:
                return Refinement(True, prior, prior_score, prior_score, 0.0, "kept the pose given: its "
                                  f"scan fits ({prior_score:.0%})", n, unique=False)
            return Refinement(False, prior, prior_score, prior_score, 0.0,
                              f"no free place within {c.window_xy_m:g} m of the pose", n)
        obj = self.scores(cand, coarse_pts, c.coarse_sigma_m) - self._pull(cand, p0)
        # 2. the best distinct coarse poses, each refined
        picked: list[np.ndarray] = []
        for i in np.argsort(-obj):
            q = cand[i]
            if all(not self._same_place(q, r) for r in picked):
                picked.append(q)
                if len(picked) >= c.candidates:
                    break
        refined = []
        for q in picked:
            r = self._local_best(q, c.coarse_xy_m, c.fine_xy_m, c.coarse_yaw_rad, c.fine_yaw_rad,
                                 fine_pts, c.fine_sigma_m)
            refined.append((fit(r), r))
        top = max(f for f, _ in refined)
        # places that fit about as well as the best: the one nearest the pose given is taken
        near_best = [(f, r) for f, r in refined if f >= top - c.ambiguity_margin]
        _, best = max(near_best, key=lambda t: t[0] - float(self._pull(t[1][None, :], p0)[0]))
        for _ in range(4):  # the finest window, moved until its best lies inside it (a hill climb)
            prev = best
            best = self._local_best(best, c.fine_xy_m, c.finest_xy_m, c.fine_yaw_rad, c.finest_yaw_rad,
                                    pts_all, c.finest_sigma_m)
            if (abs(best[0] - prev[0]) < c.fine_xy_m - 1e-9 and abs(best[1] - prev[1]) < c.fine_xy_m - 1e-9
                    and abs(best[2] - prev[2]) < c.fine_yaw_rad - 1e-9):
                break
        score = fit(best)
        others = [f for f, r in refined if not self._same_place(r, best)]
        runner_up = max(others, default=0.0)
        alone = runner_up < score - c.ambiguity_margin
        constrained = self._constrained(best, pts_all, score)
        unique = alone and constrained
        pose = Pose2D(float(best[0]), float(best[1]), wrap_angle(float(best[2])))
        moved = (f"{math.hypot(best[0] - p0[0], best[1] - p0[1]):.2f} m / "
                 f"{math.degrees(abs(wrap_angle(best[2] - p0[2]))):.1f} deg from the pose given")
        if prior_score >= c.min_score and (score - prior_score < c.keep_margin or not unique):
            # the pose given already fits and the search found nothing clearly and uniquely better: a
            # weak sensor (a depth camera) would otherwise slide it along the one wall it sees
            return Refinement(True, prior, prior_score, prior_score, runner_up,
                              f"kept the pose given: its scan fits ({prior_score:.0%}; best found "
                              f"{score:.0%})", n, unique=False)
        if score >= c.min_score:
            if unique:
                why = f"scan matched the map ({score:.0%} fit), {moved}"
            elif not alone:
                why = (f"several places fit the scan ({score:.0%} and {runner_up:.0%}): took the one "
                       f"nearest the pose given, {moved}")
            else:
                why = f"scan matched the map ({score:.0%} fit) but fixes the pose only loosely here, {moved}"
            return Refinement(True, pose, score, prior_score, runner_up, why, n, unique=unique)
        if prior_score >= c.min_score:
            return Refinement(True, prior, prior_score, prior_score, runner_up,
                              f"kept the pose given: its scan fits ({prior_score:.0%})", n, unique=False)
        why = (f"the scan matches the map nowhere within {c.window_xy_m:g} m / "
               f"{math.degrees(c.window_yaw_rad):.0f} deg of the pose (best fit {score:.0%}, "
               f"{c.min_score:.0%} needed)")
        return Refinement(False, prior, score, prior_score, runner_up, why, n)

    def _constrained(self, best: np.ndarray, points: np.ndarray, score: float) -> bool:
        """Does the fit fall off around ``best`` in x, y and yaw (``probe_xy_m``, ``probe_yaw_rad``)?
        Not along a corridor seen end-on or a single wall: there the match fixes no position."""
        c = self.config
        d = np.array([[c.probe_xy_m, 0, 0], [-c.probe_xy_m, 0, 0], [0, c.probe_xy_m, 0],
                      [0, -c.probe_xy_m, 0], [0, 0, c.probe_yaw_rad], [0, 0, -c.probe_yaw_rad]])
        drops = score - self.scores(best[None, :] + d, points, c.score_sigma_m)
        return bool(min(drops[0:2].max(), drops[2:4].max(), drops[4:6].max()) >= c.min_drop)

    def _same_place(self, a: np.ndarray, b: np.ndarray) -> bool:
        c = self.config
        return (math.hypot(a[0] - b[0], a[1] - b[1]) < c.distinct_xy_m
                and abs(wrap_angle(float(a[2] - b[2]))) < c.distinct_yaw_rad)
