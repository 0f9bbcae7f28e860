"""AMCL correction step: laser measurement models over the map (Thrun et al., chapter 6).

Two models, both vectorised over (particles x beams):

- ``LikelihoodFieldModel`` (the default, as in ROS/Nav2): each beam's end point is looked up in a
  precomputed table of ``z_hit * N(dist_to_nearest_obstacle; 0, sigma_hit) + z_rand / range_max``.
  The distance comes from scipy's Euclidean distance transform of the occupied cells, capped at
  ``max_dist``. Beams without a return carry no information here and are skipped (as in ROS).
- ``BeamModel``: the expected range of every particle's beam is found by sphere tracing over the
  same distance field (each step advances by the clearance to the nearest obstacle, so a ray
  needs tens of lookups rather than range/resolution), then the four-part mixture
  z_hit / z_short / z_max / z_rand scores the measured range. Slower; an option.

``RangeTracer`` (the sphere tracing) also serves AMCL's short-reading test at the estimate.

Both return ``log(p / p_best)`` per particle and beam: 0 for a perfectly explained beam, negative
otherwise. That keeps sums over beams in a sane numeric range and gives a per-beam "fit" that is
comparable across scans (used by the localization score and augmented MCL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.messages import LaserScan


@dataclass(frozen=True)
class Beams:
    """The beams of one scan that the filter uses (already subsampled), in the sensor frame."""

    sensor_pose: Pose2D  # sensor in base_link
    angles: np.ndarray  # (B,)
    ranges: np.ndarray  # (B,), range_max where there was no return
    valid: np.ndarray  # (B,) bool: a real return (not max range / invalid)
    range_max: float

    @property
    def endpoints_base(self) -> np.ndarray:
        """(B_valid, 2) end points of the valid beams in base_link."""
        a, r = self.angles[self.valid], self.ranges[self.valid]
        return self.sensor_pose.transform_points(np.column_stack([r * np.cos(a), r * np.sin(a)]))


def select_beams(scan: LaserScan, max_beams: int, valid_only: bool) -> Beams:
    """Evenly subsample a scan to at most ``max_beams`` beams.

    With ``valid_only`` the subsampling runs over the beams that have a return, so a scan with
    many max-range readings (open areas, the depth sensor) still uses ``max_beams`` informative
    beams; otherwise over all beams (the beam model also scores "no return").
    """
    if max_beams < 1:
        raise ValueError(f"max_beams must be >= 1, got {max_beams}")
    ranges = np.asarray(scan.ranges, dtype=float)
    if ranges.ndim != 1:
        raise ValueError("scan ranges must be a 1-D array")
    if not (math.isfinite(scan.range_max) and scan.range_max > 0):
        raise ValueError(f"scan range_max must be finite and positive, got {scan.range_max!r}")
    angles = scan.angles
    valid = scan.valid_mask()
    idx = np.flatnonzero(valid) if valid_only else np.arange(len(ranges))
    if len(idx) > max_beams:
        idx = idx[np.round(np.linspace(0, len(idx) - 1, max_beams)).astype(np.int64)]
    r = np.where(valid[idx], ranges[idx], scan.range_max)
    return Beams(scan.sensor_pose, angles[idx], r, valid[idx].copy(), float(scan.range_max))


class _GridFrame:
    """Shared map geometry: distance field and map-frame -> grid-frame conversion of poses.

    The distance field is sampled ``upsample`` times finer than the map and measures the distance
    to the nearest occupied cell's *boundary* (inside a wall: to the nearest free cell's boundary).
    A field from cell centre to cell centre, looked up at the map's own cells, puts every wall
    surface half a cell (2.5 cm at 5 cm cells) too deep; with one wall in view that biases the
    pose by the same amount. The finer field is unbiased to within a quarter cell.
    """

    def __init__(self, grid: OccupancyGrid, occupied_threshold: int = 65, upsample: int = 2) -> None:
        if not (isinstance(upsample, int) and upsample >= 1):
            raise ValueError(f"distance field upsample must be an integer >= 1, got {upsample!r}")
        self.grid = grid
        occ = grid.occupied_mask(occupied_threshold)
        if not occ.any():
            raise ValueError("the map has no occupied cells: a laser model cannot use it")
        if upsample > 1:
            occ = np.repeat(np.repeat(occ, upsample, axis=0), upsample, axis=1)
        self.res = float(grid.resolution) / upsample
        half = 0.5 * self.res
        d_free = distance_transform_edt(~occ, sampling=self.res)
        d_occ = distance_transform_edt(occ, sampling=self.res) if (~occ).any() else np.full(occ.shape, 1e3)
        self.dist = np.where(occ, d_occ - half, d_free - half).astype(np.float32)
        self.occupied = occ
        self.height, self.width = occ.shape
        o = grid.origin
        self._o = (o.x, o.y, math.cos(o.yaw), math.sin(o.yaw), o.yaw)

    def poses_to_grid(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ox, oy, c, s, oyaw = self._o
        dx, dy = poses[:, 0] - ox, poses[:, 1] - oy
        return c * dx + s * dy, -s * dx + c * dy, poses[:, 2] - oyaw

    def sensor_rays(self, poses: np.ndarray, beams: Beams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensor origin (N,) x, y and beam directions (N, B) in the grid frame."""
        gx, gy, gth = self.poses_to_grid(poses)
        sp = beams.sensor_pose
        c, s = np.cos(gth), np.sin(gth)
        sx = gx + c * sp.x - s * sp.y
        sy = gy + s * sp.x + c * sp.y
        return sx, sy, gth[:, None] + sp.yaw + beams.angles[None, :]

    def flat_index_padded(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Index into a table padded by one cell on each side; points off the map land on the pad."""
        col = np.clip(np.floor(x / self.res), -1, self.width).astype(np.int64) + 1
        row = np.clip(np.floor(y / self.res), -1, self.height).astype(np.int64) + 1
        return row * (self.width + 2) + col


class LikelihoodFieldModel:
    """Likelihood field ("end point") model; see the module docstring."""

    def __init__(self, grid: OccupancyGrid, z_hit: float = 0.95, z_rand: float = 0.05,
                 sigma_hit: float = 0.08, max_dist: float = 2.0, upsample: int = 2) -> None:
        if not (z_hit > 0 and z_rand >= 0 and sigma_hit > 0 and max_dist > 0):
            raise ValueError("likelihood field needs z_hit > 0, z_rand >= 0, sigma_hit > 0, max_dist > 0")
        self.z_hit, self.z_rand, self.sigma_hit, self.max_dist = z_hit, z_rand, sigma_hit, max_dist
        self.frame = _GridFrame(grid, upsample=upsample)
        d = np.minimum(self.frame.dist, max_dist)
        # exp(-d^2 / 2 sigma^2) padded with the off-map value (treated as max_dist away).
        hit = np.full((self.frame.height + 2, self.frame.width + 2),
                      math.exp(-max_dist**2 / (2 * sigma_hit**2)), dtype=np.float64)
        hit[1:-1, 1:-1] = np.exp(-(d.astype(np.float64) ** 2) / (2 * sigma_hit**2))
        self._hit = hit.ravel()
        self._tables: dict[float, np.ndarray] = {}

    def _log_table(self, range_max: float) -> np.ndarray:
        table = self._tables.get(range_max)
        if table is None:
            rand = self.z_rand / range_max
            table = np.log((self.z_hit * self._hit + rand) / (self.z_hit + rand)).astype(np.float32)
            if len(self._tables) > 4:  # a few sensors at most (laser, depth); keep memory bounded
                self._tables.clear()
            self._tables[range_max] = table
        return table

    def hit_fraction(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """Per pose, the mean of exp(-d^2 / 2 sigma^2) over valid beams: 1 = every beam on a wall."""
        idx = self._endpoint_index(poses, beams)
        if idx.shape[1] == 0:
            return np.zeros(len(poses))
        return self._hit[idx].mean(axis=1)

    def _endpoint_index(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """(N, B) flat indices of the beam end points in the padded table.

        The hot path of the filter (N x B points): computed in cell units and float32, with one
        clip (off-map points land on the pad) and a truncating cast (values are >= 0 there).
        """
        f = self.frame
        inv = 1.0 / f.res
        ep = (beams.endpoints_base * inv).astype(np.float32)  # (B, 2) in base_link, cells
        gx, gy, gth = f.poses_to_grid(poses)
        c = np.cos(gth).astype(np.float32)[:, None]
        s = np.sin(gth).astype(np.float32)[:, None]
        ex, ey = ep[None, :, 0], ep[None, :, 1]
        # +1: the pad; cells then run 1..W (or H) and the pad is 0 and W + 1.
        x = (gx * inv + 1.0).astype(np.float32)[:, None] + c * ex - s * ey
        y = (gy * inv + 1.0).astype(np.float32)[:, None] + s * ex + c * ey
        np.clip(x, 0.0, f.width + 1, out=x)
        np.clip(y, 0.0, f.height + 1, out=y)
        return y.astype(np.int32) * np.int32(f.width + 2) + x.astype(np.int32)

    def beam_log_likelihood(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """(N, B_valid) log(p / p_best) of the valid beams for each pose."""
        idx = self._endpoint_index(poses, beams)
        return np.take(self._log_table(beams.range_max), idx)


class RangeTracer:
    """Expected ranges over a map: sphere tracing on a ``_GridFrame``'s distance field.

    Each step advances a ray by the clearance to the nearest obstacle, so a ray needs tens of
    lookups rather than range / resolution. Shared by the beam model (every particle's beams) and
    AMCL's short-reading test (the beams at the estimate only).
    """

    def __init__(self, frame: _GridFrame, max_iterations: int = 64) -> None:
        self.frame = frame
        self.max_iterations = max_iterations
        pad = np.zeros((frame.height + 2, frame.width + 2), dtype=np.float32)
        pad[1:-1, 1:-1] = np.where(frame.occupied, -1.0, frame.dist)  # < 0: inside a wall
        self._dist = pad.ravel()
        inside = np.zeros_like(pad, dtype=bool)
        inside[1:-1, 1:-1] = True
        self._inside = inside.ravel()

    def expected_ranges(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """(N, B) range to the first occupied cell along each beam (range_max if none).

        Vectorised over all rays; each iteration only touches the rays still travelling (most
        end within a few steps), so the cost follows the open space in view.
        """
        f = self.frame
        sx, sy, th = f.sensor_rays(poses, beams)
        shape = th.shape
        c, s = np.cos(th).ravel(), np.sin(th).ravel()
        x0 = np.repeat(sx, shape[1])
        y0 = np.repeat(sy, shape[1])
        rmax = beams.range_max
        res = f.res
        t = np.zeros(c.size)
        active = np.arange(c.size)
        for _ in range(self.max_iterations):
            ta = t[active]
            idx = f.flat_index_padded(x0[active] + ta * c[active], y0[active] + ta * s[active])
            d = self._dist[idx]
            inside = self._inside[idx]
            finished = (d < 0.0) | ~inside | (ta >= rmax)
            t[active[~inside]] = rmax  # left the map: nothing there
            keep = ~finished
            # Safe step: the clearance less the field's cell quantisation, at least half a cell.
            active = active[keep]
            if active.size == 0:
                break
            t[active] = ta[keep] + np.maximum(d[keep] - 0.75 * res, 0.5 * res)
        return np.minimum(t, rmax).reshape(shape)


class BeamModel:
    """Beam ("ray cast") model with the z_hit / z_short / z_max / z_rand mixture."""

    def __init__(self, grid: OccupancyGrid, z_hit: float = 0.8, z_short: float = 0.05, z_max: float = 0.05,
                 z_rand: float = 0.1, sigma_hit: float = 0.08, lambda_short: float = 0.1,
                 max_iterations: int = 64, upsample: int = 2) -> None:
        if min(z_hit, z_short, z_max, z_rand) < 0 or z_hit <= 0 or sigma_hit <= 0 or lambda_short <= 0:
            raise ValueError("beam model weights must be >= 0 (z_hit > 0), sigma_hit and lambda_short > 0")
        self.z_hit, self.z_short, self.z_max, self.z_rand = z_hit, z_short, z_max, z_rand
        self.sigma_hit, self.lambda_short, self.max_iterations = sigma_hit, lambda_short, max_iterations
        self.frame = _GridFrame(grid, upsample=upsample)
        self.tracer = RangeTracer(self.frame, max_iterations)

    def expected_ranges(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """(N, B) range to the first occupied cell along each beam (range_max if none)."""
        return self.tracer.expected_ranges(poses, beams)

    def beam_log_likelihood(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """(N, B) log(p / p_best) of all selected beams for each pose."""
        zexp = self.expected_ranges(poses, beams)
        z = beams.ranges[None, :]
        rmax = beams.range_max
        norm = 1.0 / (math.sqrt(2 * math.pi) * self.sigma_hit)
        p = self.z_hit * norm * np.exp(-((z - zexp) ** 2) / (2 * self.sigma_hit**2))
        p = p + np.where(z < zexp, self.z_short * self.lambda_short * np.exp(-self.lambda_short * z), 0.0)
        p = p + np.where(~beams.valid[None, :], self.z_max, 0.0)
        p = p + self.z_rand / rmax
        best = self.z_hit * norm + self.z_short * self.lambda_short + self.z_rand / rmax
        return np.log(p / max(best, self.z_max + self.z_rand / rmax))

    def hit_fraction(self, poses: np.ndarray, beams: Beams) -> np.ndarray:
        """Per pose, the mean over beams with a return of exp(-(z - z_expected)^2 / 2 sigma^2)."""
        if not beams.valid.any():
            return np.zeros(len(poses))
        zexp = self.expected_ranges(poses, beams)[:, beams.valid]
        z = beams.ranges[beams.valid][None, :]
        return np.exp(-((z - zexp) ** 2) / (2 * self.sigma_hit**2)).mean(axis=1)
