"""Online odometry calibration: the wheel-scale error and the heading biases, learnt from matches.

Why: wheel odometry's error over a metre is mostly systematic (UMBmark, Borenstein 1996; the
calibration in Kümmerle et al. 2011): a wheel radius a percent off scales every distance, unequal
wheels turn the heading a little per metre, a wrong wheelbase scales every turn. Random noise
on top is small. Uncalibrated, the odometry has to be trusted loosely everywhere (its bias is a
percent and a fraction of a degree per metre); calibrated, what is left is the small random part,
and where the laser pins nothing down (a corridor's axis, a blank wall) the corrected odometry
carries the pose instead of a near-tie cell of the scan match.

The model, per odometry step of length ``d`` and turn ``dth`` (both measured by the odometry):

    true translation = scale * odometry translation
    true turn        = odometry turn - yaw_per_m * d - yaw_per_rad * dth

Each front-end match that pins a direction down is an observation, weighted by its own
information in that direction (the scan's, not the odometry prior's), so a corridor match says
nothing about the scale while a match at a corner says a lot. Weighted least squares with a prior
towards no error (``prior_weight``, in matches of one metre), and observations that disagree with
the current estimate by more than a clip are left out (a wrong match must not calibrate). Pure and
deterministic: running sums only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D


@dataclass
class OdomCalibration:
    """Running weighted least squares of the odometry's scale and heading biases."""

    prior_weight: float = 5.0  # the prior (no error) counts as this many well-matched 1 m steps
    ref_sigma_xy: float = 0.01  # information 1/ref^2 along a direction counts as weight 1, m
    ref_sigma_th: float = math.radians(0.1)  # likewise for heading, rad
    clip_xy: float = 0.05  # an observation this far from the current model (plus 5 %) is ignored, m
    clip_th: float = math.radians(1.0)  # likewise for heading (plus 5 % of the turn), rad
    _sxx: float = 0.0
    _sxm: float = 0.0
    _a: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    _b: np.ndarray = field(default_factory=lambda: np.zeros(2))
    observations: int = 0

    @property
    def scale(self) -> float:
        w0 = self.prior_weight
        return (w0 + self._sxm) / (w0 + self._sxx)

    @property
    def yaw_bias(self) -> tuple[float, float]:
        """(rad per metre driven, rad per rad turned) the odometry's heading gains too much."""
        a = self._a + self.prior_weight * np.eye(2)
        sol = np.linalg.solve(a, self._b)
        return float(sol[0]), float(sol[1])

    def correct(self, delta: Pose2D) -> Pose2D:
        """The odometry step ``delta`` (in the earlier pose's frame) with the errors taken out."""
        s = self.scale
        per_m, per_rad = self.yaw_bias
        d = math.hypot(delta.x, delta.y)
        return Pose2D(s * delta.x, s * delta.y, delta.yaw - per_m * d - per_rad * delta.yaw)

    def observe(self, delta: Pose2D, matched: Pose2D, info: np.ndarray) -> bool:
        """Learn from one step: ``delta`` the raw odometry step, ``matched`` the same step as the
        scan match measured it, ``info`` (3x3, the step's frame) the match's own information (the
        scan's alone). Returns whether it was used (not clipped)."""
        d = math.hypot(delta.x, delta.y)
        cur = self.correct(delta)
        used = False
        if d > 1e-3:
            u = np.array([delta.x, delta.y]) / d
            w = min(float(u @ info[:2, :2] @ u) * self.ref_sigma_xy**2, 1.0)
            along = float(u @ (matched.x, matched.y))
            if w > 0.0 and abs(along - float(u @ (cur.x, cur.y))) <= self.clip_xy + 0.05 * d:
                self._sxx += w * d * d
                self._sxm += w * d * along
                used = True
        wt = min(float(info[2, 2]) * self.ref_sigma_th**2, 1.0)
        r = math.remainder(delta.yaw - matched.yaw, math.tau)
        if wt > 0.0 and abs(math.remainder(cur.yaw - matched.yaw, math.tau)) <= (
                self.clip_th + 0.05 * abs(delta.yaw)):
            x = np.array([d, delta.yaw])
            self._a += wt * np.outer(x, x)
            self._b += wt * x * r
            used = True
        self.observations += int(used)
        return used
