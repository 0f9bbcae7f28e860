"""``forklift calibrate``: wheel radius and steering zero from test drives, laser and map.

What the thesis found by hand (a 0.060 m radius hard-coded for a 0.0625 m wheel) and what
imprecise homing leaves behind (a steering zero off by a degree or two) both show when the robot
drives "straight" by odometry: it goes farther than the odometry says, and on an arc. Here the
robot drives straight segments and stops after each; at every stop its pose is scan-matched
against the known map (signed distance field, robust least squares). The matched poses, not the
simulator's truth, give the true arc length and the heading change:

- wheel radius = configured radius * (true arc length / odometry arc length), corrected for the
  cosine of the steering angle (base_link moves at s*cos(phi));
- steering zero error = atan(-l * curvature) - mean measured steering angle, with the curvature
  the slope of heading against arc length (straight ahead would be a zero slope).

The estimator (``MapMatcher``, ``estimate``) is hardware-agnostic; ``main`` runs the drive in the
simulator with a deliberately mis-configured robot, since no hardware is attached here.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import yaml
from scipy.ndimage import distance_transform_edt, map_coordinates
from scipy.optimize import least_squares

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OccupancyGrid
from robot.messages import LaserScan
from robot.params import RobotParams
from robot.runtime.clock import Clock
from robot.testdrive import OdometryDriver

DEFAULT_OUT = os.path.join("data", "robot_calibration.yaml")


class MapMatcher:
    """Scan-to-map matching on a signed distance field of the map's occupied cells.

    The field is zero on the walls' faces (half a cell from the occupied cells' centres),
    positive outside, negative inside, and clipped at ``max_dist``; a pose is found by robust
    least squares of the field over the scan's end points.
    """

    def __init__(self, grid: OccupancyGrid, occupied_threshold: int = 65, max_dist_m: float = 0.5,
                 search_sigma_m: float = 0.1) -> None:
        occ = grid.occupied_mask(occupied_threshold)
        if not occ.any():
            raise ValueError("the map has no occupied cells to match against")
        res = grid.resolution
        d_out = distance_transform_edt(~occ) * res
        inside = distance_transform_edt(occ) * res - res / 2.0
        self.grid = grid
        self.sdf = np.clip(np.where(occ, -inside, d_out - res / 2.0), -max_dist_m, max_dist_m)
        self.max_dist = max_dist_m
        # for the coarse search: a likelihood field, 1 on the walls, falling off over search_sigma
        self.score = np.exp(-0.5 * (d_out / search_sigma_m) ** 2)

    def field(self, pts: np.ndarray) -> np.ndarray:
        gx, gy = self.grid.world_to_grid_frame(pts[:, 0], pts[:, 1])
        res = self.grid.resolution
        coords = np.vstack([gy / res - 0.5, gx / res - 0.5])  # fractional (row, col) of cell centres
        return map_coordinates(self.sdf, coords, order=1, mode="constant", cval=self.max_dist)

    def search(self, pts: np.ndarray, guess: Pose2D, window_m: float = 0.25, window_rad: float = 0.12,
               step_m: float | None = None, step_rad: float = 0.005) -> Pose2D:
        """Exhaustive correlative search around ``guess``: the pose whose points score best."""
        g = self.grid
        step_m = step_m or g.resolution
        offs = np.arange(-window_m, window_m + 1e-9, step_m)
        best, best_pose = -1.0, guess
        h, w = self.score.shape
        for dyaw in np.arange(-window_rad, window_rad + 1e-12, step_rad):
            base = Pose2D(guess.x, guess.y, guess.yaw + dyaw).transform_points(pts)
            gx, gy = g.world_to_grid_frame(base[:, 0], base[:, 1])
            # cell offsets of the translations in the grid's own frame
            c, s_ = math.cos(g.origin.yaw), math.sin(g.origin.yaw)
            ox, oy = np.meshgrid(offs, offs, indexing="ij")
            tgx, tgy = (c * ox + s_ * oy).ravel(), (-s_ * ox + c * oy).ravel()
            cols = np.floor((gx[None, :] + tgx[:, None]) / g.resolution).astype(np.int64)
            rows = np.floor((gy[None, :] + tgy[:, None]) / g.resolution).astype(np.int64)
            ok = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
            vals = np.where(ok, self.score[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], 0.0).sum(axis=1)
            i = int(np.argmax(vals))
            if vals[i] > best:
                best = float(vals[i])
                best_pose = Pose2D(guess.x + ox.ravel()[i], guess.y + oy.ravel()[i], guess.yaw + dyaw)
        return best_pose

    def match(self, scans: list[LaserScan], guess: Pose2D) -> tuple[Pose2D, float]:
        """Best map pose of base_link for scans taken at one standstill; returns (pose, rms residual).

        A correlative search in a window around the guess finds the basin, robust least squares
        on the signed distance field then settles the points on the walls' faces.
        """
        pts = np.vstack([s.points_in_base() for s in scans]) if scans else np.zeros((0, 2))
        if len(pts) < 20:
            raise ValueError(f"too few laser returns to match ({len(pts)})")
        sparse = pts[:: max(1, len(pts) // 300)]
        start = self.search(sparse, guess)

        def residual(x: np.ndarray) -> np.ndarray:
            return self.field(Pose2D(x[0], x[1], x[2]).transform_points(pts))

        x = least_squares(residual, np.array(start.as_tuple()), loss="soft_l1", f_scale=0.05,
                          x_scale=np.array([0.1, 0.1, 0.05]), diff_step=1e-5).x
        r = residual(x)
        inliers = np.abs(r) < 0.1
        rms = float(np.sqrt(np.mean(r[inliers] ** 2))) if inliers.any() else math.inf
        return Pose2D(float(x[0]), float(x[1]), wrap_angle(float(x[2]))), rms


@dataclass
class Stop:
    """One standstill of a calibration drive."""

    odometry_distance_m: float  # base_link path length so far, by odometry
    matched: Pose2D  # scan-matched map pose
    rms_m: float
    run: int  # which straight run the stop belongs to


@dataclass
class Calibration:
    wheel_radius_m: float
    steering_zero_offset_rad: float  # true wheel angle when the homed zero is commanded
    steering_offset_increments: int  # add this to the homed offset to straighten the wheel
    configured_wheel_radius_m: float
    distance_m: float  # true arc length the estimate rests on
    runs: int
    match_rms_m: float

    @property
    def steering_zero_offset_deg(self) -> float:
        return math.degrees(self.steering_zero_offset_rad)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["steering_zero_offset_deg"] = self.steering_zero_offset_deg
        return d


def estimate(stops: list[Stop], configured: RobotParams, mean_steering_rad: float = 0.0) -> Calibration:
    """Wheel radius and steering zero error from scan-matched stops along straight runs.

    Within each run, consecutive stops give chord lengths and heading changes; chords become arc
    lengths (c * (dth/2) / sin(dth/2)). A line through the origin fits true arc length against
    odometry distance (the radius ratio) and heading change against true arc length (curvature).
    """
    ds_true, ds_odo, dth = [], [], []
    for a, b in itertools.pairwise(stops):
        if a.run != b.run:
            continue
        chord = a.matched.distance_to(b.matched)
        turn = wrap_angle(b.matched.yaw - a.matched.yaw)
        arc = chord if abs(turn) < 1e-9 else chord * (turn / 2.0) / math.sin(turn / 2.0)
        ds_true.append(arc)
        ds_odo.append(b.odometry_distance_m - a.odometry_distance_m)
        dth.append(turn)
    if len(ds_true) < 2:
        raise ValueError("need at least two segments (three stops in one run) to calibrate")
    s, o, t = np.array(ds_true), np.array(ds_odo), np.array(dth)
    if np.any(o <= 0.05):
        raise ValueError("calibration segments must be driven forward, at least 5 cm each")
    kappa = float(np.sum(t * s) / np.sum(s * s))  # heading change per metre
    l = configured.wheelbase_m
    phi_true = math.atan(-l * kappa)
    offset = phi_true - mean_steering_rad
    ratio = float(np.sum(s * o) / np.sum(o * o))  # true arc length per odometry metre
    radius = configured.wheel_radius_m * ratio * math.cos(mean_steering_rad) / math.cos(phi_true)
    rms = float(np.sqrt(np.mean([st.rms_m**2 for st in stops])))
    return Calibration(radius, offset, round(offset * configured.steering_increments_per_rad),
                       configured.wheel_radius_m, float(s.sum()), len({st.run for st in stops}), rms)


def drive_and_match(driver: OdometryDriver, clock: Clock, scan_source: Callable[[], LaserScan | None],
                    matcher: MapMatcher, start_guess: Pose2D, distance_m: float = 5.0, segment_m: float = 1.0,
                    runs: int = 2, scans_per_stop: int = 3,
                    on_stop: Callable[[Stop], None] | None = None) -> tuple[list[Stop], float]:
    """Drive ``runs`` straight runs of ``distance_m`` (turning back between them), stopping every
    ``segment_m`` to scan-match. Returns the stops and the distance-weighted mean measured steering."""
    if not (distance_m > 0 and 0 < segment_m <= distance_m):
        raise ValueError("need 0 < segment_m <= distance_m")

    def scans_at_rest() -> list[LaserScan]:
        got: list[LaserScan] = []
        last = None
        while len(got) < scans_per_stop:
            clock.sleep(0.02)
            s = scan_source()
            if s is not None and s.stamp != last:
                got.append(s)
                last = s.stamp
        return got

    steer_sum = dist_sum = 0.0

    def on_tick(odom) -> None:
        nonlocal steer_sum, dist_sum
        ds = abs(odom.v) * driver.period_s
        steer_sum += driver.steering_rad * ds
        dist_sum += ds

    driver.on_tick = on_tick
    driver.stop()
    stops: list[Stop] = []
    map_from_odom = None
    guess = start_guess
    n_seg = max(1, round(distance_m / segment_m))
    for run in range(runs):
        if run > 0:
            driver.pivot_to(wrap_angle(driver.pose.yaw + math.pi))
        line_start = driver.pose
        u = (math.cos(line_start.yaw), math.sin(line_start.yaw))
        for k in range(n_seg + 1):
            if k > 0:
                d = distance_m * k / n_seg
                a = driver.pose
                driver.drive_line((a.x, a.y), (line_start.x + d * u[0], line_start.y + d * u[1]))
            if map_from_odom is not None:  # predict from the last match and the odometry since
                guess = map_from_odom.compose(driver.pose)
                prev = [st for st in stops if st.run == run]
                if len(prev) >= 2:  # the run is an arc: repeat the last segment's true motion
                    guess = prev[-1].matched.compose(prev[-1].matched.relative_to(prev[-2].matched))
            pose, rms = matcher.match(scans_at_rest(), guess)
            # re-anchor: the map pose of the odometry frame, so the next guess is good
            map_from_odom = pose.compose(driver.pose.inverse())
            stops.append(Stop(driver.odometry.distance_m, pose, rms, run))
            if on_stop is not None:
                on_stop(stops[-1])
    driver.on_tick = None
    return stops, (steer_sum / dist_sum if dist_sum > 0 else 0.0)


def write_yaml(cal: Calibration, path: str) -> None:
    """The calibration as a small YAML configuration file (directories created as needed)."""
    doc = {
        "wheel_radius_m": round(cal.wheel_radius_m, 6),
        "steering_zero_offset_rad": round(cal.steering_zero_offset_rad, 6),
        "steering_zero_offset_deg": round(cal.steering_zero_offset_deg, 4),
        "steering_offset_increments": cal.steering_offset_increments,
        "estimated_from": {
            "configured_wheel_radius_m": cal.configured_wheel_radius_m,
            "distance_m": round(cal.distance_m, 3),
            "runs": cal.runs,
            "match_rms_m": round(cal.match_rms_m, 4),
            "method": "straight runs, scan matching against the map",
        },
    }
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        f.write("# forklift calibrate: add steering_offset_increments to the homed steering offset\n")
        yaml.safe_dump(doc, f, sort_keys=False)


def load_calibration(path: str) -> dict:
    """Read a calibration file written by ``write_yaml`` (ValueError when it is not one)."""
    with open(path, encoding="utf-8") as f:
        try:
            doc = yaml.safe_load(f)
        except yaml.YAMLError as exc:
            raise ValueError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict) or "wheel_radius_m" not in doc or "steering_zero_offset_rad" not in doc:
        raise ValueError(f"{path} is not a forklift calibration file")
    r = float(doc["wheel_radius_m"])
    if not 0.01 <= r <= 0.5:
        raise ValueError(f"{path}: wheel_radius_m {r} is not plausible")
    return doc


def apply_calibration(params: RobotParams, path: str) -> RobotParams:
    """``params`` with the calibrated wheel radius (the steering offset belongs to the homing result)."""
    return params.with_(wheel_radius_m=float(load_calibration(path)["wheel_radius_m"]))


# --- the command (runs against the simulator: there is no hardware here) -----------------------
CAL_START = Pose2D(5.0, 0.0, 0.0)


def run_simulated(wheel_radius_m: float | None = None, steer_offset_deg: float = 0.0, seed: int = 0,
                  distance_m: float = 5.0, segment_m: float = 1.0, runs: int = 2,
                  placement_error: bool = True) -> tuple[Calibration, dict]:
    """Calibrate a simulated robot configured with ``wheel_radius_m`` and homed ``steer_offset_deg`` off.

    The robot is placed near ``CAL_START`` (a few cm and about a degree off, as a person would);
    only the laser, the map and the odometry feed the estimate. Returns it and the simulator's truth.
    """
    from robot.sim.experiments import make_setup
    from robot.sim.world import World, make_hall_grid

    if not 0 < distance_m <= 7.0:
        raise ValueError(f"distance must be in (0, 7] m for the built-in hall, got {distance_m}")
    rng = np.random.default_rng(seed + 1000)
    start = CAL_START
    if placement_error:
        e = rng.normal(0.0, [0.05, 0.05, math.radians(1.0)])
        start = CAL_START.compose(Pose2D(float(e[0]), float(e[1]), float(e[2])))
    grid = make_hall_grid()
    s = make_setup(start, wheel_radius_m, steer_offset_deg, seed, world=World(grid), laser=True)
    matcher = MapMatcher(grid)
    match_errors: list[float] = []  # for the report only: the estimate never sees the truth

    def record(stop: Stop) -> None:
        match_errors.append(stop.matched.distance_to(s.sim.ground_truth()))

    stops, mean_phi = drive_and_match(s.driver, s.clock, s.sim.scan_source("laser"), matcher, CAL_START,
                                      distance_m, segment_m, runs, on_stop=record)
    cal = estimate(stops, s.configured, mean_phi)
    truth = {
        "true_wheel_radius_m": s.sim.params.wheel_radius_m,
        "true_steer_offset_deg": steer_offset_deg,
        "collided": s.sim.ever_collided,
        "sim_time_s": s.clock.now(),
        "max_match_error_m": max(match_errors),
    }
    return cal, truth


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forklift calibrate", description=__doc__.split("\n")[0])
    p.add_argument("--out", default=DEFAULT_OUT, help=f"YAML file to write (default {DEFAULT_OUT})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--wheel-radius", type=float, default=None,
                   help="simulation: wheel radius the robot is configured with (true: 0.0625 m)")
    p.add_argument("--steer-offset-deg", type=float, default=0.0,
                   help="simulation: steering zero error left by homing (deg)")
    p.add_argument("--distance", type=float, default=5.0, help="length of each straight run (m)")
    p.add_argument("--runs", type=int, default=2, help="straight runs, turning back between them")
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.runs < 1:
            raise ValueError("--runs must be at least 1")
        cal, sim = run_simulated(args.wheel_radius, args.steer_offset_deg, args.seed, args.distance,
                                 runs=args.runs)
        write_yaml(cal, args.out)
    except (ValueError, OSError) as exc:
        print(f"forklift calibrate: {exc}", file=sys.stderr)
        return 2
    result = {**cal.as_dict(), "out": args.out, "simulation": sim}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"wheel radius {cal.wheel_radius_m:.5f} m (configured {cal.configured_wheel_radius_m} m, "
              f"true {sim['true_wheel_radius_m']} m)")
        print(f"steering zero offset {cal.steering_zero_offset_deg:+.3f} deg "
              f"({cal.steering_offset_increments:+d} increments; "
              f"true {sim['true_steer_offset_deg']:+.3f} deg)")
        print(f"from {cal.runs} run(s), {cal.distance_m:.2f} m, scan match rms "
              f"{100 * cal.match_rms_m:.1f} cm; written to {args.out}")
    return 0
