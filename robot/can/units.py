"""Conversions between SI values and drive units (motor rpm, encoder increments) at the edge.

One place so that the CANopen drive train and the direct simulated backend convert exactly
alike: traction speed in motor rpm through the gearbox and wheel radius, the steering angle in
increments about the homed zero, the lift height in increments from the bottom of the stroke.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class DriveUnits:
    params: RobotParams = DEFAULT_PARAMS
    steering_offset_increments: int = 0  # encoder reading at straight ahead (found by homing)
    steering_increments_per_rad: float | None = None  # from homing; None: the nominal 36800 / pi

    def __post_init__(self) -> None:
        k = self.steering_increments_per_rad
        if k is not None and not (math.isfinite(k) and k > 0):
            raise ValueError(f"steering increments per rad must be positive, got {k!r}")

    @property
    def inc_per_rad(self) -> float:
        k = self.steering_increments_per_rad
        return self.params.steering_increments_per_rad if k is None else k

    def speed_to_rpm(self, speed_mps: float) -> float:
        return self.params.wheel_speed_to_motor_rpm(speed_mps)

    def rpm_to_speed(self, rpm: float) -> float:
        return self.params.motor_rpm_to_wheel_speed(rpm)

    def angle_to_increments(self, angle_rad: float) -> int:
        return round(self.steering_offset_increments + angle_rad * self.inc_per_rad)

    def increments_to_angle(self, inc: int) -> float:
        return (inc - self.steering_offset_increments) / self.inc_per_rad

    def height_to_increments(self, height_m: float) -> int:
        return round(height_m * self.params.lift_increments_per_m)

    def increments_to_height(self, inc: int) -> float:
        return inc / self.params.lift_increments_per_m

    def steering_rpm_to_rad_s(self, rpm: float) -> float:
        return rpm * self.params.steering_increments_per_motor_rev / 60.0 / self.inc_per_rad

    def steering_rad_s_to_rpm(self, rate_rad_s: float) -> float:
        return rate_rad_s * self.inc_per_rad * 60.0 / self.params.steering_increments_per_motor_rev


def check_wheel_command(params: RobotParams, wheel_speed_mps: float,
                        steering_angle_rad: float) -> tuple[float, float]:
    """Refuse set points the robot cannot execute (non-finite, beyond the steering range or top speed)."""
    if not (math.isfinite(wheel_speed_mps) and math.isfinite(steering_angle_rad)):
        raise ValueError(f"wheel command must be finite, got ({wheel_speed_mps!r}, {steering_angle_rad!r})")
    tol = 1e-6
    if abs(steering_angle_rad) > params.steering_limit_rad + tol:
        raise ValueError(
            f"steering angle {math.degrees(steering_angle_rad):.2f} deg beyond the working range "
            f"+-{math.degrees(params.steering_limit_rad):.1f} deg"
        )
    if abs(wheel_speed_mps) > params.max_speed_mps + tol:
        raise ValueError(
            f"wheel speed {wheel_speed_mps:.3f} m/s beyond the top speed {params.max_speed_mps} m/s"
        )
    limit = params.steering_limit_rad
    return wheel_speed_mps, min(max(steering_angle_rad, -limit), limit)


def check_lift_command(params: RobotParams, height_m: float) -> float:
    lo, hi = params.lift_stroke_m
    if not math.isfinite(height_m) or not lo - 1e-9 <= height_m <= hi + 1e-9:
        raise ValueError(f"lift height {height_m!r} m outside the stroke [{lo}, {hi}] m")
    return min(max(height_m, lo), hi)
