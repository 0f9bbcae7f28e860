"""Measures of one run against ground truth: pure functions over recorded trajectories.

Trajectories are (N, 3) arrays of (x, y, yaw) sampled at the control cycles of a run, the true
pose from the simulator and the robot's own estimate from AMCL at the same instants.
"""

from __future__ import annotations

import math

import numpy as np

from robot.geometry import Pose2D, wrap_angle


def path_length(xy: np.ndarray) -> float:
    """Length of the polyline through the (N, 2+) points (metres)."""
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 2:
        return 0.0
    d = np.diff(xy[:, :2], axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())


def localization_rmse(truth: np.ndarray, estimate: np.ndarray) -> float:
    """Root mean square of the position error of the estimate against the truth (metres)."""
    truth = np.asarray(truth, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    if truth.shape != estimate.shape:
        raise ValueError(f"truth {truth.shape} and estimate {estimate.shape} differ in shape")
    if len(truth) == 0:
        return math.nan
    e = estimate[:, :2] - truth[:, :2]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def error_covariance(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """2x2 covariance of the estimate's (x, y) about the truth, as the thesis' eq. 6.1 to 6.3.

    The thesis takes the ground truth as the expected value and averages the outer products of
    the deviation over one run's trajectory; so do we (units: m^2).
    """
    truth = np.asarray(truth, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    if len(truth) == 0:
        return np.full((2, 2), math.nan)
    e = estimate[:, :2] - truth[:, :2]
    return e.T @ e / len(e)


def count_reversals(v: np.ndarray, threshold: float = 0.02) -> int:
    """Gear changes: sign changes of the measured speed, ignoring values below ``threshold`` (m/s)."""
    signs = np.sign(np.asarray(v, dtype=float))
    signs = signs[np.abs(v) > threshold]
    if len(signs) < 2:
        return 0
    return int(np.count_nonzero(np.diff(signs) != 0))


def goal_error(truth: Pose2D, goal: Pose2D) -> tuple[float, float]:
    """(position error in metres, absolute yaw error in radians) of the true pose against the goal."""
    return truth.distance_to(goal), abs(wrap_angle(goal.yaw - truth.yaw))


class WindowTopSpeed:
    """The highest true speed over any ``window_s`` of consecutive samples taken while a condition
    holds (e.g. the robot is loaded): the distance between the window's end poses over its length.
    Judging a speed cap over a window, not from one cycle to the next, keeps wheel-slip noise of
    the truth out of it. Fed one sample per control cycle with ``add``; ``top`` is the answer."""

    def __init__(self, window_s: float = 0.5) -> None:
        self.window_s = window_s
        self.top = 0.0
        self._trail: list[tuple[float, Pose2D]] = []

    def add(self, t: float, pose: Pose2D, active: bool = True) -> None:
        if not active:
            self._trail.clear()  # a window never spans a time the condition did not hold
            return
        trail = self._trail
        trail.append((t, pose))
        while trail[-1][0] - trail[0][0] > self.window_s + 1e-6:
            trail.pop(0)
        if trail[-1][0] - trail[0][0] > self.window_s - 1e-6:
            self.top = max(self.top, trail[-1][1].distance_to(trail[0][1]) / self.window_s)
