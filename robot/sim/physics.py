"""The forklift's true motion: the tricycle model driven by the drives' TRUE wheel state.

The simulator feeds this body the real (not measured) rear-wheel angle and ground speed from
the drive models; the body integrates base_link exactly along the arc over each step. Slip and
noise come from a seeded generator, so a run is repeatable and can be made ideal (all zero).
The pose kept here is ground truth: nothing the robot reads (feedback, odometry, scans) is
derived from it except through the sensors' own models; only tests and evaluation see it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, integrate_arc
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class SlipModel:
    """How the floor disturbs the wheel's ideal rolling.

    ``longitudinal_slip``: fraction of the wheel's rolled distance lost to slip (systematic).
    ``distance_noise``: std of the distance error per sqrt(metre rolled) (m / sqrt(m)).
    ``heading_noise``: std of the heading error per sqrt(metre rolled) (rad / sqrt(m)).
    ``lateral_slip_rad``: std of the wheel's side-slip angle, a slowly varying (correlated over
    ``slip_correlation_m`` of rolling) offset of the wheel's effective direction.
    All of it is defined per distance rolled, not per step, so results do not depend on the step size.
    """

    longitudinal_slip: float = 0.0
    distance_noise: float = 0.0
    heading_noise: float = 0.0
    lateral_slip_rad: float = 0.0
    slip_correlation_m: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.longitudinal_slip < 1.0:
            raise ValueError(f"longitudinal_slip must be in [0, 1), got {self.longitudinal_slip}")
        for name in ("distance_noise", "heading_noise", "lateral_slip_rad"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must not be negative")
        if not self.slip_correlation_m > 0:
            raise ValueError("slip_correlation_m must be positive")

    @property
    def is_ideal(self) -> bool:
        return (self.longitudinal_slip == 0.0 and self.distance_noise == 0.0
                and self.heading_noise == 0.0 and self.lateral_slip_rad == 0.0)


IDEAL = SlipModel()
"""No slip, no noise: the body follows the wheel exactly."""

DEFAULT_SLIP = SlipModel(longitudinal_slip=0.002, distance_noise=0.002, heading_noise=0.002,
                         lateral_slip_rad=0.002)
"""A smooth indoor floor: a few millimetres per metre."""


class ForkliftBody:
    """Base_link pose in the world, moved by the rear wheel (tricycle model).

    The rear wheel at (-l, 0) rolls with ground speed ``s`` at angle ``phi``; base_link then moves
    with ``v = s*cos(phi)`` and ``w = -s*sin(phi)/l`` (robot.kinematics derives the same relation).
    """

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, rng: np.random.Generator | None = None,
                 start_pose: Pose2D | None = None, slip: SlipModel = IDEAL) -> None:
        if params.wheelbase_m <= 0:
            raise ValueError("wheelbase must be positive")
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.slip = slip
        self._pose = start_pose or Pose2D()
        self.v = 0.0
        self.w = 0.0
        self.distance_m = 0.0  # true path length of base_link
        self.wheel_distance_m = 0.0  # distance rolled by the wheel surface (before slip)
        self._side_slip = 0.0

    @property
    def pose(self) -> Pose2D:
        """Ground-truth pose of base_link (tests, evaluation and the sensors' ray origin only)."""
        return self._pose

    def teleport(self, pose: Pose2D) -> None:
        """Place the body (scenario set-up); velocities are zeroed."""
        self._pose = pose
        self.v = self.w = 0.0

    def step(self, dt: float, wheel_speed_mps: float, steering_rad: float) -> Pose2D:
        """Advance ``dt`` seconds with the wheel's true ground speed and angle held constant."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be finite and non-negative, got {dt}")
        if not (math.isfinite(wheel_speed_mps) and math.isfinite(steering_rad)):
            raise ValueError("wheel speed and steering angle must be finite")
        if dt == 0.0:
            return self._pose
        rolled = wheel_speed_mps * dt
        self.wheel_distance_m += abs(rolled)
        ds = rolled * (1.0 - self.slip.longitudinal_slip)
        phi = steering_rad
        dyaw_noise = 0.0
        if not self.slip.is_ideal and rolled != 0.0:
            scale = math.sqrt(abs(rolled))
            n = self.rng.standard_normal(3)
            ds += self.slip.distance_noise * scale * n[0] * math.copysign(1.0, rolled)
            dyaw_noise = self.slip.heading_noise * scale * n[1]
            keep = math.exp(-abs(rolled) / self.slip.slip_correlation_m)  # Ornstein-Uhlenbeck in distance
            fresh = self.slip.lateral_slip_rad * math.sqrt(1.0 - keep * keep) * n[2]
            self._side_slip = keep * self._side_slip + fresh
            phi += self._side_slip
        s = ds / dt
        self.v = s * math.cos(phi)
        self.w = -s * math.sin(phi) / self.params.wheelbase_m + dyaw_noise / dt
        self._pose = integrate_arc(self._pose, self.v, self.w, dt)
        self.distance_m += abs(self.v) * dt
        return self._pose
