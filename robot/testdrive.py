"""Closed-loop test drives on wheel odometry: pivot, straight line, square (UMBmark).

The thesis checked its odometry by driving a square and a straight line and comparing the
odometry with where the robot really was. These routines drive such patterns against any
``DriveTrain`` (the CANopen one or the direct simulated backend) using only the drive feedback
and ``robot.kinematics``; what really happened is for the caller to measure (ground truth in
simulation, the laser against the map in ``robot.calibration``). Time goes through a clock
object (``now()``, ``sleep(dt)``) so the same code runs in real time or on a stepped clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from robot.drivetrain import DriveTrain
from robot.geometry import Pose2D, wrap_angle
from robot.kinematics import twist_to_limited_wheel
from robot.messages import Odometry
from robot.odometry import WheelOdometry
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.clock import Clock


class TestDriveError(RuntimeError):
    """A test drive could not be completed (timeout, drive fault)."""


class OdometryDriver:
    """Runs a control loop at ``period_s``: read feedback, update odometry, command the wheel."""

    def __init__(self, drivetrain: DriveTrain, clock: Clock, params: RobotParams = DEFAULT_PARAMS,
                 odometry: WheelOdometry | None = None, period_s: float = 0.02,
                 speed_mps: float | None = None, yaw_rate_rad_s: float = 0.5,
                 steering_tolerance_rad: float = math.radians(4.0),
                 on_tick: Callable[[Odometry], None] | None = None) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        self.drivetrain = drivetrain
        self.clock = clock
        self.params = params
        self.odometry = odometry or WheelOdometry(params)
        self.period_s = period_s
        self.speed_mps = params.nominal_speed_mps if speed_mps is None else speed_mps
        if not 0 < self.speed_mps <= params.max_speed_mps:
            raise ValueError(f"speed must be in (0, {params.max_speed_mps}] m/s, got {self.speed_mps}")
        self.yaw_rate = yaw_rate_rad_s
        self.steering_tolerance = steering_tolerance_rad
        self.on_tick = on_tick
        self.steering_rad = 0.0  # measured, from the last feedback
        self.wheel_speed = 0.0
        self.odom = self.odometry.update(drivetrain.feedback())

    @property
    def pose(self) -> Pose2D:
        return self.odom.pose

    def _tick(self, v: float, w: float) -> None:
        cmd = twist_to_limited_wheel(v, w, self.params, previous_steering_rad=self.steering_rad)
        speed = cmd.speed_mps
        if abs(cmd.steering_rad - self.steering_rad) > self.steering_tolerance:
            speed = 0.0  # let the wheel swing first: driving with it half-way would go elsewhere
        self.drivetrain.command(speed, cmd.steering_rad)
        self.clock.sleep(self.period_s)
        fb = self.drivetrain.feedback()
        if not fb.ok:
            raise TestDriveError(f"drive train not ready: {', '.join(fb.faults) or 'not enabled'}")
        self.steering_rad = fb.steering_angle_rad
        self.wheel_speed = fb.wheel_speed_mps
        self.odom = self.odometry.update(fb)
        if self.on_tick is not None:
            self.on_tick(self.odom)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Zero speed, keep the wheel angle, and wait until the wheel stands still."""
        t_end = self.clock.now() + timeout_s
        still = 0
        while still < 5:
            self.drivetrain.command(0.0, max(min(self.steering_rad, self.params.steering_limit_rad),
                                             -self.params.steering_limit_rad))
            self.clock.sleep(self.period_s)
            fb = self.drivetrain.feedback()
            self.steering_rad, self.wheel_speed = fb.steering_angle_rad, fb.wheel_speed_mps
            self.odom = self.odometry.update(fb)
            still = still + 1 if abs(fb.wheel_speed_mps) < 1e-3 else 0
            if self.clock.now() > t_end:
                raise TestDriveError("the robot did not come to a standstill")

    def pivot_to(self, yaw: float, tolerance_rad: float = 0.002, timeout_s: float = 60.0) -> None:
        """Turn on the spot (wheel at +-90 deg) until the odometry heading is ``yaw``."""
        alpha = 0.5 * self.params.max_accel_mps2 / self.params.wheelbase_m  # rad/s^2 we dare to brake
        t_end = self.clock.now() + timeout_s
        while True:
            err = wrap_angle(yaw - self.pose.yaw)
            if abs(err) < tolerance_rad:
                break
            w_abs = min(self.yaw_rate, math.sqrt(2.0 * alpha * abs(err)), 4.0 * abs(err) + 0.02)
            w = math.copysign(w_abs, err)
            self._tick(0.0, w)
            if self.clock.now() > t_end:
                raise TestDriveError(f"pivot to {yaw:.3f} rad timed out")
        self.stop()

    def drive_line(self, start: tuple[float, float], goal: tuple[float, float],
                   tolerance_m: float = 0.005, timeout_s: float | None = None) -> None:
        """Drive forward along the line start -> goal (odometry frame) and stop at the goal."""
        dx, dy = goal[0] - start[0], goal[1] - start[1]
        length = math.hypot(dx, dy)
        if length < tolerance_m:
            return
        ux, uy = dx / length, dy / length
        line_yaw = math.atan2(uy, ux)
        decel = 0.5 * self.params.max_accel_mps2
        timeout_s = timeout_s if timeout_s is not None else 30.0 + 3.0 * length / self.speed_mps
        t_end = self.clock.now() + timeout_s
        while True:
            p = self.pose
            rx, ry = p.x - start[0], p.y - start[1]
            remaining = length - (rx * ux + ry * uy)
            if remaining < tolerance_m:
                break
            cross = ux * ry - uy * rx  # left of the line is positive
            heading_err = wrap_angle(p.yaw - line_yaw)
            v = min(self.speed_mps, math.sqrt(2.0 * decel * remaining) + 0.02)
            w = -1.5 * cross - 2.0 * heading_err
            w_max = 0.5 * v  # curvature at most 0.5 1/m: small steering corrections only
            self._tick(v, max(min(w, w_max), -w_max))
            if self.clock.now() > t_end:
                raise TestDriveError("straight drive timed out")
        self.stop()

    def drive_straight(self, distance_m: float) -> None:
        """Drive ``distance_m`` forward along the current odometry heading."""
        if not distance_m > 0:
            raise ValueError(f"distance must be positive, got {distance_m}")
        p = self.pose
        self.drive_line((p.x, p.y), (p.x + distance_m * math.cos(p.yaw), p.y + distance_m * math.sin(p.yaw)))

    def square(self, side_m: float, laps: int = 1, clockwise: bool = False) -> None:
        """The UMBmark square from the current odometry pose: drive, pivot 90 deg, four times a lap,
        ending at the start with the start heading."""
        if not side_m > 0:
            raise ValueError(f"side must be positive, got {side_m}")
        if laps < 1:
            raise ValueError(f"laps must be at least 1, got {laps}")
        origin = self.pose
        turn = -1.0 if clockwise else 1.0
        corners = [Pose2D(side_m, 0.0), Pose2D(side_m, turn * side_m), Pose2D(0.0, turn * side_m), Pose2D()]
        corners = [origin.compose(c) for c in corners]
        prev = (origin.x, origin.y)
        for _ in range(laps):
            for i, c in enumerate(corners):
                self.pivot_to(math.atan2(c.y - prev[1], c.x - prev[0]))
                self.drive_line(prev, (c.x, c.y))
                prev = (c.x, c.y)
                if i == 3:
                    self.pivot_to(origin.yaw)
