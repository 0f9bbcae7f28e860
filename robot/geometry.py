"""Planar poses and transforms (REP-103: x forward, y left, yaw counter-clockwise)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Vectorised ``wrap_angle`` (result in (-pi, pi])."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi)
    w = np.where(w <= 0.0, w + 2.0 * np.pi, w)
    return w - np.pi


@dataclass(frozen=True)
class Pose2D:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def compose(self, other: Pose2D) -> Pose2D:
        """``self ⊕ other``: ``other`` expressed in self's frame, returned in the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.yaw + other.yaw),
        )

    def inverse(self) -> Pose2D:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.yaw))

    def relative_to(self, frame: Pose2D) -> Pose2D:
        """This pose expressed in ``frame`` (both given in the same parent frame)."""
        return frame.inverse().compose(self)

    def transform_points(self, pts: np.ndarray) -> np.ndarray:
        """Map an (N, 2) array of points from this pose's frame to the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s], [s, c]])
        return np.asarray(pts, dtype=float) @ rot.T + np.array([self.x, self.y])

    def distance_to(self, other: Pose2D) -> float:
        return math.hypot(other.x - self.x, other.y - self.y)

    def yaw_error_to(self, other: Pose2D) -> float:
        return abs(wrap_angle(other.yaw - self.yaw))

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)

    def as_dict(self) -> dict[str, float]:
        return {"x": self.x, "y": self.y, "yaw": self.yaw}


def integrate_arc(pose: Pose2D, v: float, w: float, dt: float) -> Pose2D:
    """Exact integration of a constant ``(v, w)`` over ``dt`` (an arc, or a line when w = 0)."""
    if abs(w) < 1e-9:
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        return Pose2D(pose.x + v * dt * c, pose.y + v * dt * s, pose.yaw)
    th1 = pose.yaw + w * dt
    r = v / w
    return Pose2D(
        pose.x + r * (math.sin(th1) - math.sin(pose.yaw)),
        pose.y - r * (math.cos(th1) - math.cos(pose.yaw)),
        wrap_angle(th1),
    )


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) quaternion of a rotation about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def yaw_from_quaternion(q: tuple[float, float, float, float]) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
