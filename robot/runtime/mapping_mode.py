"""The robot stack's mapping mode: a ``LiveMapper`` fed by the stack's scans, and what it reports.

``RobotStack`` owns one ``MappingSession`` between a ``StartMapping`` and the ``StopMapping``
that ends it. The session turns each new laser scan and the cycle's odometry into a
``ScanRecord`` for the mapper, says where base_link is in the map being built, refreshes the
growing grid at most every ``GRID_PERIOD_S`` of robot time (for the console and the 3-D view),
and writes the finished map all-or-nothing (``robot.slam.cli.write_outputs``: a temporary
directory moved into place, map.yaml last). The stack keeps the rules (when mapping may start,
what happens to navigation and to the old map).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.messages import LaserScan
from robot.runtime import interface as ri
from robot.slam.live import LiveMapper
from robot.slam.logs import ScanRecord

GRID_PERIOD_S = 1.0
MAPPING_COV = np.diag([0.02**2, 0.02**2, 0.01**2])
"""The pose's spread while the map being built localizes it: the scan matcher's own precision
(a few cm), tight enough that scans mark the costmap as with a settled AMCL pose."""


def scan_record(scan: LaserScan, odom: Pose2D) -> ScanRecord:
    """The stack's laser scan with the cycle's odometry as a SLAM record (below range_min: no return)."""
    r = np.asarray(scan.ranges, dtype=float)
    r = np.where(r >= scan.range_min, r, np.nan)
    return ScanRecord(timestamp=scan.stamp, ranges=r, angle_min=scan.angle_min,
                      angle_increment=scan.angle_increment, range_max=scan.range_max, odom=odom,
                      laser_pose=scan.sensor_pose)


class MappingSession:
    """One mapping drive; ``status`` is what ``RobotState.mapping`` reports."""

    def __init__(self, map_to_odom: Pose2D, resolution: float, now: float) -> None:
        self.mapper = LiveMapper(map_to_odom, resolution=resolution)
        self.grid: OccupancyGrid | None = None
        self.grid_version = 0
        self._grid_at = now - GRID_PERIOD_S  # the first node's grid goes out at once
        self._last_scan: LaserScan | None = None

    def observe(self, scan: LaserScan | None, odom: Pose2D, now: float) -> None:
        """Feed a new scan (each once) and refresh the grid when it is due."""
        if scan is not None and scan is not self._last_scan and scan.frame_id == "laser":
            self._last_scan = scan
            self.mapper.add(scan_record(scan, odom))
        if now - self._grid_at >= GRID_PERIOD_S and self.mapper.nodes:
            self._grid_at = now
            self.grid = self.mapper.grid()
            self.grid_version += 1

    def pose_of(self, odom: Pose2D) -> Pose2D:
        return self.mapper.pose_of(odom)

    def status(self, answer: tuple[int, str], active: bool = True, saved_yaml: str = "") -> ri.MappingStatus:
        """The progress, with ``answer`` = (id of the last mapping command answered, why it was
        refused or "")."""
        st = self.mapper.stats()
        return ri.MappingStatus(active=active, command_id=answer[0], scans=st["scans"], nodes=st["nodes"],
                                loop_closures=st["loop_closures"], free_area_m2=st["free_area_m2"],
                                saved_yaml=saved_yaml, refused=answer[1], grid_version=self.grid_version)

    def save(self, out_dir: str, name: str) -> str:
        """Finish the map and write it into ``out_dir`` all-or-nothing; the map.yaml path.
        ``robot.slam.live.TooFewScans`` (nothing written) when too little was mapped."""
        from robot.slam.cli import write_outputs

        grid, poses = self.mapper.finish()
        self.grid = grid
        out = Path(out_dir)
        write_outputs(out, self.mapper.records(), poses, self.mapper.resolution, name)
        return str(out / "map.yaml")
