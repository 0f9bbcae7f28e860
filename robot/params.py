"""The forklift's figures, in SI units, in one place.

Values come from the thesis (Kaltner 2015) unless marked *assumed* (``docs/architecture.md``).
Everything that needs a dimension, a limit or a conversion factor takes a ``RobotParams``
so that tests and calibration can vary them (e.g. the thesis' wrong 0.060 m wheel radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

# The goal tolerance a navigation goal gets when it names none: REST, scenarios, the robot's
# command and the controllers all default to these.
GOAL_XY_TOLERANCE_M = 0.05
GOAL_YAW_TOLERANCE_RAD = 0.035  # 2.0 deg


@dataclass(frozen=True)
class RobotParams:
    # Geometry
    wheelbase_m: float = 0.70  # front axle (base_link) to rear wheel contact, *assumed*
    wheel_radius_m: float = 0.0625
    gear_ratio: float = 46.0  # motor revolutions per wheel revolution
    # Footprint in base_link: chassis rectangle and two fork tines.
    chassis_x_m: tuple[float, float] = (-0.85, 0.10)
    chassis_y_m: tuple[float, float] = (-0.31, 0.31)
    tine_x_m: tuple[float, float] = (0.10, 0.70)
    tine_width_m: float = 0.10
    tine_centres_y_m: tuple[float, float] = (-0.20, 0.20)
    # Loaded: (x0, x1, y0, y1) of one rectangle replacing the tines (pack and tines under it, from
    # the chassis front); None: unloaded. ``robot.payload.loaded_params`` sets it.
    payload_box_m: tuple[float, float, float, float] | None = None
    # Steering
    steering_limit_rad: float = math.radians(90.0)  # working range +-90 deg
    steering_mechanical_limit_rad: float = math.radians(105.0)
    steering_switch_rad: float = math.radians(97.2)  # inductive end switches
    steering_rate_rad_s: float = math.radians(60.0)  # *assumed*
    steering_increments_per_180deg: int = 36800
    steering_increments_per_motor_rev: float = 2048.0  # *assumed*: steering motor rpm <-> increments/s
    # Motion limits
    max_speed_mps: float = 1.0  # tested top speed
    nominal_speed_mps: float = 0.5  # navigation, *assumed*
    max_accel_mps2: float = 0.5  # *assumed*
    max_motor_current_a: float = 8.5
    # Carrying a pack (``robot.payload``): speed cap and the braking the collision monitor may count on
    loaded_max_speed_mps: float = 0.3  # *assumed*
    loaded_decel_mps2: float = 0.3  # *assumed*: 0.5 m/s^2 unloaded, less with 600 kg on the forks
    # Lift
    lift_stroke_m: tuple[float, float] = (0.0, 0.30)
    lift_increments_per_m: float = 100000.0  # *assumed* linear axis resolution
    lift_speed_mps: float = 0.05  # *assumed* linear axis travel speed
    # Laser (SICK LMS100) mounted at the front
    laser_x_m: float = 0.12
    laser_fov_rad: float = math.radians(270.0)
    laser_step_rad: float = math.radians(0.5)
    laser_rate_hz: float = 25.0
    laser_range_m: tuple[float, float] = (0.2, 8.0)
    # Depth camera (Asus Xtion PRO LIVE) as a pseudo scan
    depth_fov_rad: float = math.radians(58.0)
    depth_range_m: tuple[float, float] = (0.7, 4.5)
    depth_rate_hz: float = 30.0
    depth_beams: int = 160
    # Goal accuracy
    goal_xy_tolerance_m: float = GOAL_XY_TOLERANCE_M
    goal_yaw_tolerance_rad: float = GOAL_YAW_TOLERANCE_RAD
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def steering_increments_per_rad(self) -> float:
        return self.steering_increments_per_180deg / math.pi

    @property
    def metres_per_motor_rev(self) -> float:
        """Distance the rear wheel rolls for one motor revolution."""
        return 2.0 * math.pi * self.wheel_radius_m / self.gear_ratio

    def wheel_speed_to_motor_rpm(self, speed_mps: float) -> float:
        return speed_mps / self.metres_per_motor_rev * 60.0

    def motor_rpm_to_wheel_speed(self, rpm: float) -> float:
        return rpm * self.metres_per_motor_rev / 60.0

    def with_(self, **changes: object) -> RobotParams:
        """A copy with some figures changed (e.g. ``wheel_radius_m=0.060``)."""
        return replace(self, **changes)


DEFAULT_PARAMS = RobotParams()
