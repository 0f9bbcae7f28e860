"""Simulated range sensors: the SICK LMS100 laser and an Xtion-like depth camera's pseudo scan.

Both cast rays from the sensor's TRUE pose against the world's truth raster (cell-exact grid
traversal with empty-space skipping, compiled with numba: a 541-beam scan costs about 0.1 ms)
and add their own measurement model, so what comes out is a ``robot.messages.LaserScan`` the
robot cannot tell from a real one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from robot.geometry import Pose2D
from robot.grid import points_in_polygon
from robot.messages import LaserScan
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.sim.world import World


@njit(cache=True)
def _cast_rays(mask: np.ndarray, clearance: np.ndarray, res: float, ox: float, oy: float,
               angles: np.ndarray, max_range: float, out: np.ndarray) -> None:  # pragma: no cover
    """Distance from (ox, oy) (grid frame, metres) to the first occupied cell along each angle.

    Cell-exact traversal (hits are the entry faces of occupied cells), with empty-space skipping:
    where the distance field says the nearest occupied cell is far, the ray jumps ahead by that
    distance less two cells (a safe bound for any point of the current cell).
    ``out[i]`` is inf when nothing is hit within ``max_range``; 0 when the origin is inside a wall.
    """
    h, w = mask.shape
    skip_min = 3.0 * res
    for i in range(angles.size):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        t = 0.0
        face = 0.0  # where the last cell-exact step entered the current cell
        hit = math.inf
        while t <= max_range:
            px = ox + t * dx
            py = oy + t * dy
            cx = int(math.floor(px / res))  # noqa: RUF046 (numba typing)
            cy = int(math.floor(py / res))  # noqa: RUF046 (numba typing)
            if 0 <= cx < w and 0 <= cy < h:
                if mask[cy, cx]:
                    hit = face  # a skip never lands in an occupied cell, so this is its entry face
                    break
                c = clearance[cy, cx]
                if c > skip_min:
                    t += c - 2.0 * res
                    continue
            # one cell-exact step: to where the ray leaves the current cell
            tx = math.inf
            ty = math.inf
            if dx > 0.0:
                tx = ((cx + 1) * res - ox) / dx
            elif dx < 0.0:
                tx = (cx * res - ox) / dx
            if dy > 0.0:
                ty = ((cy + 1) * res - oy) / dy
            elif dy < 0.0:
                ty = (cy * res - oy) / dy
            face = max(min(tx, ty), t)
            t = face + 1e-9
        out[i] = hit


def cast_rays(world: World, origin_x: float, origin_y: float, angles_map: np.ndarray,
              max_range: float) -> np.ndarray:
    """True ranges from a map point along map-frame angles (inf where nothing is within range)."""
    truth = world.truth
    gx, gy = truth.world_to_grid_frame(origin_x, origin_y)
    a = np.ascontiguousarray(np.asarray(angles_map, dtype=np.float64) - truth.origin.yaw)
    out = np.empty(a.size, dtype=np.float64)
    _cast_rays(world.truth_mask, world.truth_clearance, float(truth.resolution), float(gx), float(gy), a,
               float(max_range), out)
    angles = np.asarray(angles_map, dtype=np.float64)
    # exact outlines, not rasterised: docking measures the packs' faces; other forklifts move
    for poly in (*world.visible_packs, *world.visible_bodies):
        hit = ray_polygon_distance(origin_x, origin_y, angles, poly)
        out = np.where(hit <= max_range, np.minimum(out, hit), out)
    return out


def ray_polygon_distance(ox: float, oy: float, angles: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance along each ray from (ox, oy) to the outline of a convex polygon (inf: missed;
    0 when the origin is inside)."""
    if points_in_polygon(np.array([[ox, oy]]), poly)[0]:
        return np.zeros(angles.size)
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    p0 = poly
    e = np.roll(poly, -1, axis=0) - p0
    ex, ey = e[:, 0][None, :], e[:, 1][None, :]
    wx, wy = (p0[:, 0] - ox)[None, :], (p0[:, 1] - oy)[None, :]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / den
        u = (wx * dy - wy * dx) / den
    ok = (np.abs(den) > 1e-12) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.where(ok, t, np.inf).min(axis=1)


class SimLaser:
    """SICK LMS100: 270 deg field of view, 0.5 deg steps (541 beams), 25 Hz, usable 0.2 to 8 m.

    Returns beyond ``range_max`` (or a dropout, probability ``dropout_prob``) read ``range_max``
    exactly; every other return carries Gaussian range noise of ``range_noise_std`` metres.
    """

    def __init__(self, world: World, params: RobotParams = DEFAULT_PARAMS,
                 rng: np.random.Generator | None = None, range_noise_std: float = 0.012,
                 dropout_prob: float = 0.001, mount: Pose2D | None = None) -> None:
        if range_noise_std < 0 or not 0.0 <= dropout_prob <= 1.0:
            raise ValueError("range_noise_std must be >= 0 and dropout_prob in [0, 1]")
        self.world = world
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.range_noise_std = range_noise_std
        self.dropout_prob = dropout_prob
        self.mount = mount or Pose2D(params.laser_x_m, 0.0, 0.0)
        self.range_min, self.range_max = params.laser_range_m
        self.rate_hz = params.laser_rate_hz
        n = round(params.laser_fov_rad / params.laser_step_rad) + 1
        self.angle_increment = params.laser_step_rad
        self.angle_min = -params.laser_step_rad * (n - 1) / 2.0
        self.beam_angles = self.angle_min + self.angle_increment * np.arange(n)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def true_ranges(self, base_pose: Pose2D) -> np.ndarray:
        """Noise-free ranges (inf: nothing within ``range_max``) from the sensor at ``base_pose``."""
        sensor = base_pose.compose(self.mount)
        return cast_rays(self.world, sensor.x, sensor.y, sensor.yaw + self.beam_angles, self.range_max)

    def scan(self, base_pose: Pose2D, stamp: float) -> LaserScan:
        """One scan taken with base_link at its TRUE ``base_pose``."""
        r = self.true_ranges(base_pose)
        hit = np.isfinite(r)
        if self.range_noise_std > 0:
            r = np.where(hit, r + self.rng.normal(0.0, self.range_noise_std, r.size), r)
        r = np.maximum(r, 0.0)
        no_return = ~hit | (r >= self.range_max)
        if self.dropout_prob > 0:
            no_return |= self.rng.random(r.size) < self.dropout_prob
        r = np.where(no_return, self.range_max, r)
        return LaserScan(stamp, self.angle_min, self.angle_increment, r, self.range_min, self.range_max,
                         self.mount, "laser")


class SimDepthSensor:
    """Asus Xtion PRO LIVE as a pseudo laser scan: 58 deg, reliable from 0.7 to 4.5 m, 30 Hz.

    Structured-light depth noise grows with the square of the distance; nothing is reported
    closer than ``range_min`` (NaN, the camera sees no pattern) or beyond ``range_max`` (inf).
    Ranges are along each beam (depth / cos(beam angle)), as depth-image-to-scan converters do.
    """

    def __init__(self, world: World, params: RobotParams = DEFAULT_PARAMS,
                 rng: np.random.Generator | None = None, noise_a: float = 0.0012, noise_b: float = 0.0019,
                 mount: Pose2D | None = None) -> None:
        if noise_a < 0 or noise_b < 0:
            raise ValueError("depth noise coefficients must be >= 0")
        if params.depth_beams < 2:
            raise ValueError("depth_beams must be at least 2")
        self.world = world
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.noise_a, self.noise_b = noise_a, noise_b
        self.mount = mount or Pose2D(params.laser_x_m, 0.0, 0.0)
        self.range_min, self.range_max = params.depth_range_m
        self.rate_hz = params.depth_rate_hz
        n = params.depth_beams
        self.angle_increment = params.depth_fov_rad / (n - 1)
        self.angle_min = -params.depth_fov_rad / 2.0
        self.beam_angles = self.angle_min + self.angle_increment * np.arange(n)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def scan(self, base_pose: Pose2D, stamp: float) -> LaserScan:
        sensor = base_pose.compose(self.mount)
        r = cast_rays(self.world, sensor.x, sensor.y, sensor.yaw + self.beam_angles, self.range_max * 1.5)
        cos_a = np.cos(self.beam_angles)
        z = r * cos_a  # depth along the optical axis
        finite = np.isfinite(z)
        zf = np.where(finite, z, 0.0)
        sigma = self.noise_a + self.noise_b * np.maximum(zf - 0.4, 0.0) ** 2
        z = np.where(finite, zf + self.rng.standard_normal(r.size) * sigma, np.inf)
        out = z / cos_a
        out = np.where(np.isfinite(out) & (out > self.range_max), np.inf, out)
        out = np.where(out < self.range_min, np.nan, out)
        return LaserScan(stamp, self.angle_min, self.angle_increment, out, self.range_min, self.range_max,
                         self.mount, "depth")
