"""Online odometry calibration (``robot/slam/odomcal.py``): it learns a wheel-scale error and a
heading bias from matched steps, ignores what a match cannot see (a corridor's axis) and a match
that disagrees wildly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.slam.odomcal import OdomCalibration

FULL = np.diag([1e6, 1e6, 1e9])  # a match that pins every direction down


def _steps(n: int = 60):
    rng = np.random.default_rng(1)
    for _ in range(n):
        d, turn = rng.uniform(0.5, 1.2), rng.uniform(-0.4, 0.4)
        yield Pose2D(d * math.cos(turn / 2), d * math.sin(turn / 2), turn)


def _odometry(true: Pose2D, scale: float, per_m: float) -> Pose2D:
    d = math.hypot(true.x, true.y)
    return Pose2D(true.x * scale, true.y * scale, true.yaw + per_m * d * scale)


def test_learns_scale_and_heading_bias_from_matched_steps():
    cal = OdomCalibration()
    per_m = math.radians(0.3)
    for true in _steps():
        assert cal.observe(_odometry(true, 1.02, per_m), true, FULL)
    assert cal.scale == pytest.approx(1 / 1.02, abs=0.002)
    assert cal.yaw_bias[0] == pytest.approx(per_m, abs=math.radians(0.03))
    raw = _odometry(Pose2D(1.0, 0.0, 0.1), 1.02, per_m)
    fixed = cal.correct(raw)
    assert abs(fixed.x - 1.0) < 0.003 and abs(fixed.yaw - 0.1) < math.radians(0.05)


def test_a_corridor_match_says_nothing_about_the_scale():
    cal = OdomCalibration()
    corridor = np.diag([0.0, 1e6, 1e9])  # along x (the motion) the scan pins nothing down
    for true in _steps():
        odo = _odometry(Pose2D(math.hypot(true.x, true.y), 0.0, 0.0), 1.05, 0.0)
        cal.observe(odo, Pose2D(odo.x * 0.9, 0.0, 0.0), corridor)  # the match slid along the axis
    assert cal.scale == 1.0


def test_a_wrong_match_does_not_calibrate():
    cal = OdomCalibration()
    for true in _steps(20):
        cal.observe(_odometry(true, 1.0, 0.0), true, FULL)
    before = (cal.scale, cal.yaw_bias)
    # a match 40 cm and 10 deg away from what the odometry said
    assert not cal.observe(Pose2D(1.0, 0.0, 0.0), Pose2D(1.4, 0.0, math.radians(10.0)), FULL)
    assert (cal.scale, cal.yaw_bias) == before
