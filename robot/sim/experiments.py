"""The thesis' odometry experiments in simulation: the square path (UMBmark) and the wall test.

Each run builds a simulator on the built-in hall (or a given world), drives the pattern closed
loop on wheel odometry through the direct drive train, with the robot side configured with the
given (possibly wrong) wheel radius and a steering zero left off by the given angle, and
compares the odometry with the simulator's ground truth at the end (tables 6.1 and 6.2).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.clock import SteppedClock
from robot.sim.physics import DEFAULT_SLIP, IDEAL, SlipModel
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World, make_hall_grid
from robot.testdrive import OdometryDriver

SQUARE_START = Pose2D(0.0, 0.0, 0.0)  # counter-clockwise; clockwise starts at (0, side)
MAX_SQUARE_SIDE_M = 6.0  # what fits the built-in hall: the square [0, side] x [0, side] is kept clear
HALL_FAR_WALL_X = 15.85  # inner face of the hall's +x wall at y = 0
MAX_STRAIGHT_M = 12.0


@dataclass
class Setup:
    """A simulator, its stepped clock, and a driver configured as the robot side believes."""

    sim: ForkliftSimulator
    clock: SteppedClock
    driver: OdometryDriver
    configured: RobotParams


def make_setup(start: Pose2D, wheel_radius_m: float | None = None, steer_offset_deg: float = 0.0,
               seed: int = 0, slip: SlipModel | None = None, world: World | None = None,
               true_params: RobotParams = DEFAULT_PARAMS, speed_mps: float | None = None,
               laser: bool = True, depth: bool = False, max_step_s: float = 0.005) -> Setup:
    if wheel_radius_m is not None and not 0.01 <= wheel_radius_m <= 0.5:
        raise ValueError(f"wheel radius {wheel_radius_m} m is not plausible (0.01 to 0.5 m)")
    if not abs(steer_offset_deg) <= 15.0:
        raise ValueError(f"steering offset {steer_offset_deg} deg is beyond the 15 deg cushion")
    world = world or World(make_hall_grid())
    sim = ForkliftSimulator(world, true_params, seed=seed, start_pose=start,
                            slip=DEFAULT_SLIP if slip is None else slip, laser=laser, depth=depth)
    clock = SteppedClock(max_step_s)
    sim.attach(clock)
    configured = true_params if wheel_radius_m is None else true_params.with_(wheel_radius_m=wheel_radius_m)
    dt = sim.make_direct_drivetrain(params=configured, steering_zero_error_rad=math.radians(steer_offset_deg),
                                    clock=clock)
    return Setup(sim, clock, OdometryDriver(dt, clock, configured, speed_mps=speed_mps), configured)


def _deviation(odom: Pose2D, truth: Pose2D) -> dict[str, float]:
    return {
        "deviation_x_m": odom.x - truth.x,
        "deviation_y_m": odom.y - truth.y,
        "deviation_yaw_rad": wrap_angle(odom.yaw - truth.yaw),
    }


def run_square(side_m: float = 4.0, laps: int = 1, wheel_radius_m: float | None = None,
               steer_offset_deg: float = 0.0, seed: int = 0, clockwise: bool = False,
               ideal: bool = False, world: World | None = None, start: Pose2D | None = None) -> dict:
    """UMBmark: drive the square by odometry; return the odometry's deviation from the truth.

    Both poses are in the start frame (odometry starts at zero there); deviation = odometry - truth.
    ``world``/``start``: another map and start pose than the built-in hall (whether the square
    fits is then the caller's business: ``collided`` tells).
    """
    limit = MAX_SQUARE_SIDE_M if world is None else 50.0
    if not 0 < side_m <= limit:
        where = " for the built-in hall" if world is None else ""
        raise ValueError(f"side must be in (0, {limit}] m{where}, got {side_m}")
    if not 1 <= laps <= 20:
        raise ValueError(f"laps must be 1 to 20, got {laps}")
    if start is None:
        start = Pose2D(SQUARE_START.x, SQUARE_START.y + (side_m if clockwise else 0.0), SQUARE_START.yaw)
    s = make_setup(start, wheel_radius_m, steer_offset_deg, seed, IDEAL if ideal else None, world=world,
                   laser=False)
    wall0 = time.perf_counter()
    s.driver.square(side_m, laps, clockwise=clockwise)
    wall = time.perf_counter() - wall0
    odom = s.driver.pose
    truth = s.sim.ground_truth().relative_to(start)
    return {
        "experiment": "square",
        "side_m": side_m,
        "laps": laps,
        "direction": "cw" if clockwise else "ccw",
        "configured_wheel_radius_m": s.configured.wheel_radius_m,
        "true_wheel_radius_m": s.sim.params.wheel_radius_m,
        "steer_offset_deg": steer_offset_deg,
        "seed": seed,
        **_deviation(odom, truth),
        "odometry_pose": odom.as_dict(),
        "true_pose": truth.as_dict(),
        "true_end_error_m": math.hypot(truth.x, truth.y),
        "odometry_distance_m": s.driver.odometry.distance_m,
        "collided": s.sim.ever_collided,
        "sim_time_s": s.clock.now(),
        "wall_time_s": wall,
    }


def front_range(scan, half_width_rad: float = math.radians(1.0)) -> float:
    """Median range of the beams within +-half_width of straight ahead (nan if none valid)."""
    a = scan.angles
    m = (np.abs(a) <= half_width_rad) & scan.valid_mask()
    return float(np.median(scan.ranges[m])) if m.any() else math.nan


def run_straight(distance_m: float = 5.0, wheel_radius_m: float | None = None,
                 steer_offset_deg: float = 0.0, seed: int = 0, ideal: bool = False,
                 world: World | None = None, start: Pose2D | None = None) -> dict:
    """The wall test: drive ``distance_m`` straight by odometry towards the hall's far wall.

    ``laser_distance_m`` is how the thesis measured it (range to the wall before minus after);
    it is null when the wall is beyond the laser's 8 m at the start.
    """
    limit = MAX_STRAIGHT_M if world is None else 100.0
    if not 0 < distance_m <= limit:
        where = " for the built-in hall" if world is None else ""
        raise ValueError(f"distance must be in (0, {limit}] m{where}, got {distance_m}")
    if start is None:
        start = Pose2D(min(8.0, HALL_FAR_WALL_X - 1.2 - 1.1 * distance_m), 0.0, 0.0)
    s = make_setup(start, wheel_radius_m, steer_offset_deg, seed, IDEAL if ideal else None, world=world,
                   laser=True)
    s.driver.stop()  # a first scan, and the drives settled
    r0 = front_range(s.sim.latest_scan("laser"))
    wall0 = time.perf_counter()
    s.driver.drive_straight(distance_m)
    s.clock.sleep(0.1)  # a fresh scan at standstill
    wall = time.perf_counter() - wall0
    r1 = front_range(s.sim.latest_scan("laser"))
    odom = s.driver.pose
    truth = s.sim.ground_truth().relative_to(start)
    odo_d = math.hypot(odom.x, odom.y)
    true_d = math.hypot(truth.x, truth.y)
    laser_d = r0 - r1 if math.isfinite(r0) and math.isfinite(r1) else None
    return {
        "experiment": "straight",
        "distance_m": distance_m,
        "configured_wheel_radius_m": s.configured.wheel_radius_m,
        "true_wheel_radius_m": s.sim.params.wheel_radius_m,
        "steer_offset_deg": steer_offset_deg,
        "seed": seed,
        "odometry_distance_m": odo_d,
        "true_distance_m": true_d,
        "laser_distance_m": laser_d,
        "relative_error": odo_d / true_d - 1.0 if true_d > 0 else None,
        **_deviation(odom, truth),
        "collided": s.sim.ever_collided,
        "sim_time_s": s.clock.now(),
        "wall_time_s": wall,
    }
