"""The path a global planner hands to a local controller.

A path is an (N, 4) float array of rows ``(x, y, yaw, direction)`` in the map frame, where
``direction`` is +1 for driving forward, -1 for reverse, and 0 for an in-place pivot about
base_link between the previous pose and this one. A change of sign between consecutive non-zero
directions is a cusp (gear change): the robot stops there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FORWARD = 1.0
REVERSE = -1.0
PIVOT = 0.0


@dataclass
class Path:
    poses: np.ndarray  # (N, 4): x, y, yaw, direction
    planner: str = ""
    plan_time_s: float = 0.0
    info: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 4)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def length_m(self) -> float:
        d = np.diff(self.poses[:, :2], axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())

    @property
    def cusps(self) -> int:
        dirs = self.poses[:, 3]
        dirs = dirs[dirs != 0.0]
        return int(np.count_nonzero(np.diff(np.sign(dirs)) != 0))

    def segments(self) -> list[np.ndarray]:
        """Split into pieces of constant direction (each (M, 4), sharing their end poses).

        Row i's direction describes the motion from row i-1 to row i.
        """
        dirs = self.poses[:, 3]
        out: list[np.ndarray] = []
        start = 0
        for i in range(2, len(self.poses)):
            if dirs[i] != dirs[i - 1]:
                out.append(self.poses[start:i])
                start = i - 1
        out.append(self.poses[start:])
        return [s for s in out if len(s) >= 2]
