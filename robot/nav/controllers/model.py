"""The tricycle model the controllers roll out: steering angle is state, steering rate a limit.

State per rollout: base_link pose ``(x, y, yaw)``, rear-wheel angle ``phi`` and signed wheel speed
``s``. A control is a wheel set point ``(s_cmd, phi_cmd)``, exactly what the drives receive: the
wheel swings towards ``phi_cmd`` at no more than the steering rate and the speed ramps towards
``s_cmd`` at no more than the acceleration limit. The base_link twist follows from the wheel
(``v = s cos(phi)``, ``w = -s sin(phi) / l``, see ``robot.kinematics``). Nav2's Ackermann model
jumps the curvature instantly; on this robot a 90 deg swing takes 1.5 s, which is why a model
without the lag plans motions the forklift cannot follow.

The kernels are numba-compiled (cached on disk) so hundreds of rollouts fit in a 20 Hz cycle.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robot.params import RobotParams


@numba.njit(cache=True, fastmath=True, nogil=True)
def _rollout(x0: float, y0: float, yaw0: float, phi0: float, s0: float,
             s_cmd: np.ndarray, phi_cmd: np.ndarray, dt: float, wheelbase: float,
             rate: float, accel: float, phi_lim: float, out: np.ndarray) -> None:
    k_n, t_n = s_cmd.shape
    dphi_max = rate * dt
    ds_max = accel * dt
    for k in range(k_n):
        x, y, yaw, phi, s = x0, y0, yaw0, phi0, s0
        for t in range(t_n):
            target = min(max(phi_cmd[k, t], -phi_lim), phi_lim)
            d = min(max(target - phi, -dphi_max), dphi_max)
            phi_new = phi + d
            ds = min(max(s_cmd[k, t] - s, -ds_max), ds_max)
            s_new = s + ds
            # midpoint of the step for the wheel state, then a midpoint heading
            pm = 0.5 * (phi + phi_new)
            sm = 0.5 * (s + s_new)
            v = sm * math.cos(pm)
            w = -sm * math.sin(pm) / wheelbase
            ym = yaw + 0.5 * w * dt
            x += v * math.cos(ym) * dt
            y += v * math.sin(ym) * dt
            yaw += w * dt
            phi, s = phi_new, s_new
            out[k, t, 0] = x
            out[k, t, 1] = y
            out[k, t, 2] = yaw
            out[k, t, 3] = phi
            out[k, t, 4] = s


def rollout(state: tuple[float, float, float, float, float], s_cmd: np.ndarray, phi_cmd: np.ndarray,
            dt: float, params: RobotParams) -> np.ndarray:
    """Roll out K control sequences of T steps from ``state = (x, y, yaw, phi, s)``.

    ``s_cmd`` and ``phi_cmd`` are (K, T) wheel set points (or broadcastable to it). Returns a
    (K, T, 5) array of ``(x, y, yaw, phi, s)`` after each step; yaw is not wrapped.
    """
    s_cmd = np.asarray(s_cmd, dtype=float)
    phi_cmd = np.asarray(phi_cmd, dtype=float)
    shape = np.broadcast_shapes(s_cmd.shape, phi_cmd.shape)
    if len(shape) != 2:
        raise ValueError(f"controls must be (K, T), got shape {shape}")
    if not dt > 0:
        raise ValueError("rollout dt must be positive")
    s_b = np.ascontiguousarray(np.broadcast_to(s_cmd, shape))
    p_b = np.ascontiguousarray(np.broadcast_to(phi_cmd, shape))
    out = np.empty((shape[0], shape[1], 5))
    x, y, yaw, phi, s = (float(a) for a in state)
    _rollout(x, y, yaw, phi, s, s_b, p_b, float(dt), params.wheelbase_m, params.steering_rate_rad_s,
             params.max_accel_mps2, params.steering_limit_rad, out)
    return out


def wheel_speed_from_state(v: float, w: float, phi: float, wheelbase: float) -> float:
    """Signed rear-wheel speed that produces the measured twist at wheel angle ``phi``.

    Uses whichever of ``v = s cos(phi)`` and ``w = -s sin(phi) / l`` is better conditioned.
    """
    c, sn = math.cos(phi), math.sin(phi)
    if abs(c) >= abs(sn):
        return v / c
    return -w * wheelbase / sn
