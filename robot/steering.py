"""Steering state with a rate limit: the wheel cannot jump to a new angle.

Going from straight to a pivot is a 90 deg swing, about 1.5 s at 60 deg/s. The simulator's
steering drive, the planners' steering-time costs and the controllers' rollouts all use this
model so they agree on what the robot can do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass
class SteeringModel:
    angle_rad: float = 0.0
    rate_limit_rad_s: float = DEFAULT_PARAMS.steering_rate_rad_s
    limit_rad: float = DEFAULT_PARAMS.steering_limit_rad

    @classmethod
    def from_params(cls, params: RobotParams, angle_rad: float = 0.0) -> SteeringModel:
        return cls(angle_rad, params.steering_rate_rad_s, params.steering_limit_rad)

    def step(self, target_rad: float, dt: float) -> float:
        """Move towards ``target_rad`` (clamped to the working range) for ``dt`` seconds."""
        target = min(max(target_rad, -self.limit_rad), self.limit_rad)
        max_step = self.rate_limit_rad_s * dt
        delta = min(max(target - self.angle_rad, -max_step), max_step)
        self.angle_rad += delta
        return self.angle_rad

    def time_to_reach(self, target_rad: float) -> float:
        return steering_time(self.angle_rad, target_rad, self.rate_limit_rad_s)


def steering_time(from_rad: float, to_rad: float,
                  rate_rad_s: float = DEFAULT_PARAMS.steering_rate_rad_s) -> float:
    """Seconds the wheel needs to swing between two angles."""
    return abs(to_rad - from_rad) / rate_rad_s


PIVOT_SWING_S = steering_time(0.0, math.pi / 2)
