"""Wheel odometry: base_link motion in the ``odom`` frame from the drives' measured feedback.

Input is ``DriveFeedback`` (measured steering angle and rear-wheel speed, already in SI units;
the drive train converts increments and rpm at the edge with its configured wheel radius and
steering zero, so a wrong radius or an imprecise homing shows up here exactly as on the real
robot). Between two feedback samples the wheel state is taken as the mean of both and the pose
is integrated exactly along the resulting arc. The covariance grows with distance and rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, integrate_arc, quaternion_from_yaw
from robot.kinematics import wheel_to_twist
from robot.messages import DriveFeedback, Odometry
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class OdometryNoise:
    """Error growth of the odometry (1-sigma densities, as AMCL's alpha parameters).

    ``along_per_m``: distance error variance per metre driven (m^2/m);
    ``across_per_m``: lateral error variance per metre (m^2/m);
    ``yaw_per_rad``: heading variance per radian turned (rad^2/rad);
    ``yaw_per_m``: heading variance per metre driven (rad^2/m).
    """

    along_per_m: float = 0.01**2
    across_per_m: float = 0.005**2
    yaw_per_rad: float = 0.02**2
    yaw_per_m: float = 0.01**2


class WheelOdometry:
    """Integrates drive feedback into an ``Odometry`` message; time comes from the feedback stamps."""

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, start_pose: Pose2D | None = None,
                 noise: OdometryNoise | None = None, max_gap_s: float = 0.5) -> None:
        self.params = params
        self.noise = noise or OdometryNoise()
        self.max_gap_s = max_gap_s
        self.reset(start_pose or Pose2D())

    def reset(self, pose: Pose2D | None = None, stamp: float | None = None) -> None:
        """Start again at ``pose`` (default the origin) with zero covariance."""
        self.pose = pose or Pose2D()
        self.covariance = np.zeros((3, 3))
        self.distance_m = 0.0
        self.rotation_rad = 0.0
        self._last: DriveFeedback | None = None
        self._stamp = stamp if stamp is not None else 0.0
        self.v = 0.0
        self.w = 0.0

    def update(self, fb: DriveFeedback) -> Odometry:
        """Account for the motion since the previous feedback; returns the current estimate."""
        if not (math.isfinite(fb.steering_angle_rad) and math.isfinite(fb.wheel_speed_mps)
                and math.isfinite(fb.stamp)):
            raise ValueError("drive feedback is not finite")
        last = self._last
        if last is not None:
            dt = fb.stamp - last.stamp
            if dt < 0:
                raise ValueError(f"feedback stamp went backwards ({last.stamp} -> {fb.stamp})")
            if dt > self.max_gap_s:  # a gap: use the newest state only, do not extrapolate the old one
                speed, phi = fb.wheel_speed_mps, fb.steering_angle_rad
            else:
                speed = 0.5 * (last.wheel_speed_mps + fb.wheel_speed_mps)
                phi = 0.5 * (last.steering_angle_rad + fb.steering_angle_rad)
            if dt > 0:
                self._advance(speed, phi, dt)
        else:
            self.v, self.w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad, self.params)
        self._last = fb
        self._stamp = fb.stamp
        return self.message()

    def _advance(self, speed: float, phi: float, dt: float) -> None:
        v, w = wheel_to_twist(speed, phi, self.params)
        start = self.pose
        self.pose = integrate_arc(start, v, w, dt)
        ds, dth = abs(v) * dt, abs(w) * dt
        self.distance_m += ds
        self.rotation_rad += dth
        self.v, self.w = v, w
        # Propagate: P' = F P F^T + G Q G^T (F: pose Jacobian of the motion, G: robot -> odom rotation)
        dx, dy = self.pose.x - start.x, self.pose.y - start.y
        f = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
        n = self.noise
        q = np.diag([n.along_per_m * ds, n.across_per_m * ds, n.yaw_per_rad * dth + n.yaw_per_m * ds])
        mid = start.yaw + 0.5 * w * dt
        c, s = math.cos(mid), math.sin(mid)
        g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.covariance = f @ self.covariance @ f.T + g @ q @ g.T

    def message(self) -> Odometry:
        return Odometry(self._stamp, self.pose, self.v, self.w, self.covariance.copy())


def orientation_quaternion(odom: Odometry) -> tuple[float, float, float, float]:
    """The odometry's heading as an (x, y, z, w) quaternion, as ROS nav_msgs/Odometry carries it."""
    return quaternion_from_yaw(odom.pose.yaw)
