"""The move controller: base_link twist (v, w) <-> rear wheel (speed, steering angle).

The rear wheel sits at (-l, 0) in base_link (the midpoint of the fixed front axle), so its
velocity is (v, -l*w). Hence ``phi = atan2(-l*w, v)`` and ``|speed| = hypot(v, l*w)``, with the
sign of the speed flipped (and phi moved by pi) whenever that keeps phi within +-90 deg: reverse
driving flips the speed, not the wheel. Inverse: ``v = s*cos(phi)``, ``w = -s*sin(phi)/l``.
This replaces the thesis' printed eq. 4.14, which is not dimensionally consistent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot.params import DEFAULT_PARAMS, RobotParams

_EPS = 1e-9


class KinematicLimitError(ValueError):
    """A command the robot cannot execute was refused."""


@dataclass(frozen=True)
class WheelCommand:
    speed_mps: float  # signed rear-wheel speed along the wheel's heading
    steering_rad: float  # rear-wheel angle, positive turns the wheel to the left (CCW from x)


def twist_to_wheel(v: float, w: float, params: RobotParams = DEFAULT_PARAMS,
                   previous_steering_rad: float = 0.0) -> WheelCommand:
    """Rear-wheel set point for a base_link twist; exact, unclamped apart from angle folding.

    Pure rotation (v = 0) is a pivot at phi = +-90 deg; the sign is chosen as the one nearer the
    previous steering angle, which saves a 180 deg swing. Standstill keeps the previous angle.
    """
    l = params.wheelbase_m
    lateral = -l * w
    speed = math.hypot(v, lateral)
    if speed < _EPS:
        return WheelCommand(0.0, previous_steering_rad)
    if abs(v) < _EPS:  # pivot about base_link
        phi = math.copysign(math.pi / 2, previous_steering_rad if previous_steering_rad != 0 else lateral)
        # speed sign so that the wheel's velocity (speed*cos phi, speed*sin phi) equals (0, lateral)
        return WheelCommand(speed if math.copysign(1.0, phi) == math.copysign(1.0, lateral) else -speed, phi)
    phi = math.atan2(lateral, v)
    if phi > math.pi / 2:
        phi -= math.pi
        speed = -speed
    elif phi < -math.pi / 2:
        phi += math.pi
        speed = -speed
    return WheelCommand(speed, phi)


def wheel_to_twist(speed_mps: float, steering_rad: float,
                   params: RobotParams = DEFAULT_PARAMS) -> tuple[float, float]:
    """Base_link twist (v, w) produced by the rear wheel's speed and angle."""
    return (speed_mps * math.cos(steering_rad), -speed_mps * math.sin(steering_rad) / params.wheelbase_m)


def limit_wheel_command(cmd: WheelCommand, params: RobotParams = DEFAULT_PARAMS) -> WheelCommand:
    """Clamp a wheel command to the steering working range and the speed limit.

    Nothing beyond +-90 deg or the maximum speed ever reaches the drives.
    """
    if not (math.isfinite(cmd.speed_mps) and math.isfinite(cmd.steering_rad)):
        raise KinematicLimitError("wheel command is not finite")
    lim = params.steering_limit_rad
    phi = min(max(cmd.steering_rad, -lim), lim)
    speed = min(max(cmd.speed_mps, -params.max_speed_mps), params.max_speed_mps)
    return WheelCommand(speed, phi)


def twist_to_limited_wheel(v: float, w: float, params: RobotParams = DEFAULT_PARAMS,
                           previous_steering_rad: float = 0.0) -> WheelCommand:
    """``twist_to_wheel`` then ``limit_wheel_command``: what a controller sends to the drives.

    When the wheel speed has to be scaled down, v and w are scaled together so the path's
    curvature is kept.
    """
    if not (math.isfinite(v) and math.isfinite(w)):
        raise KinematicLimitError(f"twist is not finite: v={v}, w={w}")
    return limit_wheel_command(twist_to_wheel(v, w, params, previous_steering_rad), params)


def curvature_to_steering(kappa: float, params: RobotParams = DEFAULT_PARAMS) -> float:
    """Steering angle for forward driving on curvature ``kappa`` = w / v (1/m)."""
    return math.atan(-params.wheelbase_m * kappa)


def steering_to_curvature(phi: float, params: RobotParams = DEFAULT_PARAMS) -> float:
    """Curvature w / v of forward driving at steering angle ``phi`` (infinite at +-90 deg)."""
    c = math.cos(phi)
    if abs(c) < _EPS:
        return math.copysign(math.inf, -math.sin(phi))
    return -math.tan(phi) / params.wheelbase_m
