"""Typed messages passed between layers: scans, odometry, drive feedback.

Plain dataclasses over numpy arrays, no behaviour; each carries its own time stamp (seconds
of the clock that produced it: simulated or wall time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D


@dataclass
class LaserScan:
    """A planar scan in the sensor frame (``sensor_pose`` is the sensor in base_link).

    Beam i points at ``angle_min + i * angle_increment``. Ranges outside
    [range_min, range_max] mean "no return"; a max-range reading is ``range_max`` exactly or inf.
    """

    stamp: float
    angle_min: float
    angle_increment: float
    ranges: np.ndarray
    range_min: float
    range_max: float
    sensor_pose: Pose2D = field(default_factory=Pose2D)
    frame_id: str = "laser"

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def valid_mask(self) -> np.ndarray:
        r = self.ranges
        return np.isfinite(r) & (r >= self.range_min) & (r < self.range_max)

    def points_in_base(self) -> np.ndarray:
        """Valid returns as (N, 2) points in base_link."""
        m = self.valid_mask()
        a = self.angles[m]
        r = self.ranges[m]
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
        return self.sensor_pose.transform_points(pts)


@dataclass
class Odometry:
    """Pose of base_link in the odom frame, its twist, and the 3x3 (x, y, yaw) covariance."""

    stamp: float
    pose: Pose2D
    v: float = 0.0
    w: float = 0.0
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    frame_id: str = "odom"
    child_frame_id: str = "base_link"


@dataclass
class DriveFeedback:
    """What the drives report, converted to SI at the edge (host side).

    ``steering_angle_rad`` and ``wheel_speed_mps`` are the measured rear-wheel values;
    ``faults`` lists active faults as readable strings; ``ok`` is False while any drive is not
    operation-enabled.
    """

    stamp: float
    steering_angle_rad: float
    wheel_speed_mps: float
    lift_height_m: float = 0.0
    ok: bool = True
    faults: list[str] = field(default_factory=list)
    homed: bool = False
    lift_current_a: float = 0.0  # the lift motor's current (0x6078): the load sensor
    lift_homed: bool = False  # the lift found its lower end switch
