"""Live mapping: graph SLAM fed scan by scan while the robot drives, with a map to show meanwhile.

``LiveMapper`` wraps ``robot.slam.mapper.GraphSlam`` for a running robot (the offline
``forklift map build`` uses ``GraphSlam`` directly):

* Frame: the map frame is the frame the robot was in when mapping started. The mapper is given
  ``map_to_odom`` of that moment and places every odometry pose through it, so a robot that was
  localized keeps its coordinates (in simulation the built map then lies on the true world
  without any alignment), and one that was not maps from wherever odometry says it is.
* Motion filter here, before ``GraphSlam``: a scan becomes a node only after ``min_travel`` or
  ``min_turn`` since the last node. The scans in between are counted and dropped, so memory grows
  with the distance driven, not with the time spent (a robot standing at 25 Hz adds nothing).
* ``grid`` keeps one log-odds canvas and ray-casts only the nodes added since the last call; the
  canvas grows in steps of ``GROW_M`` as the robot goes further; when a loop closure has moved the
  poses (the graph was solved again) the canvas is cast anew from every node.
* ``finish`` solves the graph once more and returns the grid and the node trajectory.

Pure: no clocks, no IO, no threads; time comes in the scan records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, UNKNOWN, OccupancyGrid
from robot.slam.logs import ScanRecord
from robot.slam.mapper import GraphSlam, SlamConfig
from robot.slam.occupancy import build_grid, cast_rays, scan_rays, trinary

MIN_NODES = 10
"""A map is saved only from at least this many nodes (about 2 m of driving with the default
motion filter): fewer is no map of a room, and saving it would replace a usable one by a stub."""
GROW_M = 5.0  # the live canvas grows by this much beyond what a new scan needs, m
MAX_RANGE_M = 30.0  # hits beyond are cut here and count as free up to it (as ``build_grid``)


def known_part(grid: OccupancyGrid, margin_m: float = 1.0) -> OccupancyGrid:
    """``grid`` cropped to its seen (free or occupied) cells plus ``margin_m`` of unknown around:
    the live canvas keeps GROW_M of unknown on every side, which a planner would only search."""
    seen = np.nonzero(grid.data != UNKNOWN)
    if not len(seen[0]):
        return grid
    m = math.ceil(margin_m / grid.resolution)
    r0, r1 = max(int(seen[0].min()) - m, 0), min(int(seen[0].max()) + m + 1, grid.height)
    c0, c1 = max(int(seen[1].min()) - m, 0), min(int(seen[1].max()) + m + 1, grid.width)
    origin = Pose2D(grid.origin.x + c0 * grid.resolution, grid.origin.y + r0 * grid.resolution, 0.0)
    return OccupancyGrid(grid.data[r0:r1, c0:c1].copy(), grid.resolution, origin)


@dataclass(frozen=True)
class MappingStats:
    scans: int  # scans offered to ``add``
    nodes: int  # scans that became pose-graph nodes
    loop_closures: int
    free_area_m2: float  # free cells of the latest ``grid`` times the cell area


# The front end's odometry prior for this forklift's own wheel odometry while it maps live. The
# defaults of ``SlamConfig`` are tight, for the recorded logs' odometry once its scale and heading
# biases are learnt (``calibrate_odom``); the forklift's odometry (steered wheel, slip) keeps more
# random error per metre, and with the tight prior the simulated ring drive ends 17 cm off the
# truth instead of 12 cm (tests/test_live_mapper.py). Calibration stays on.
LIVE_SLAM = replace(SlamConfig(), prior_sigma_xy=0.02, prior_sigma_xy_per_m=0.05,
                    prior_sigma_th=math.radians(1.0), prior_sigma_th_per_m=math.radians(0.5))


class TooFewScans(ValueError):
    """``finish`` with fewer than ``MIN_NODES`` nodes: nothing to save."""


class LiveMapper:
    """Incremental mapping of one drive; see the module docstring."""

    def __init__(self, map_to_odom: Pose2D | None = None, resolution: float = 0.05,
                 config: SlamConfig | None = None, min_nodes: int = MIN_NODES) -> None:
        if not 0.01 <= resolution <= 0.5:
            raise ValueError(f"mapping resolution must be within 0.01..0.5 m, got {resolution}")
        self.frame = map_to_odom or Pose2D()
        self.resolution = resolution
        self.min_nodes = min_nodes
        self.slam = GraphSlam(config or LIVE_SLAM)
        self.scans = 0
        self._canvas: np.ndarray | None = None  # log-odds, rows = y
        self._origin = (0.0, 0.0)  # world position of the canvas' cell (0, 0) corner
        self._cast = 0  # nodes ray-cast into the canvas
        self._cast_solves = 0  # the graph's solve count the canvas was cast at
        self._grid: OccupancyGrid | None = None
        self._free_m2 = 0.0

    # --- input -------------------------------------------------------------------------
    def add(self, rec: ScanRecord) -> bool:
        """Offer one scan (``rec.odom``: raw odometry); True when it became a node."""
        self.scans += 1
        odom = self.frame.compose(rec.odom)
        nodes = self.slam.nodes
        if nodes:
            moved = odom.relative_to(nodes[-1].odom)
            c = self.slam.config
            if math.hypot(moved.x, moved.y) < c.min_travel and abs(moved.yaw) < c.min_turn:
                return False
        self.slam.add_scan(replace(rec, odom=odom))
        return True

    def pose_of(self, odom: Pose2D) -> Pose2D:
        """base_link in the map frame for the odometry pose ``odom``: the latest node's estimate
        carried on by the odometry since that node."""
        o = self.frame.compose(odom)
        if not self.slam.nodes:
            return o
        return self.slam.poses[-1].compose(o.relative_to(self.slam.nodes[-1].odom))

    # --- output ------------------------------------------------------------------------
    @property
    def nodes(self) -> int:
        return len(self.slam.nodes)

    def grid(self) -> OccupancyGrid | None:
        """The map so far (trinary), None before the first node. Casts only the new nodes unless
        a solve moved the poses."""
        nodes = self.slam.nodes
        if not nodes:
            return None
        if self._canvas is None or self._cast_solves != self.slam._solves:
            self._canvas = None
            self._cast = 0
            self._cast_solves = self.slam._solves
        if self._cast == len(nodes) and self._grid is not None:
            return self._grid
        poses = self.slam.poses
        rays = [scan_rays(nodes[k].record, poses[k], MAX_RANGE_M) for k in range(self._cast, len(nodes))]
        self._fit(rays)
        assert self._canvas is not None
        for laser, ends, hit in rays:
            cast_rays(self._canvas, self._origin, self.resolution, laser, ends, hit)
        self._cast = len(nodes)
        self._grid = trinary(self._canvas, self.resolution, self._origin)
        self._free_m2 = float(np.count_nonzero(self._grid.data == FREE)) * self.resolution**2
        return self._grid

    def _fit(self, rays: list[tuple[Pose2D, np.ndarray, np.ndarray]]) -> None:
        """Grow the canvas (keeping its cell alignment) so every ray of ``rays`` lies inside."""
        pts = [np.array([[laser.x, laser.y]]) for laser, _, _ in rays] + [e for _, e, _ in rays if len(e)]
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        res = self.resolution
        if self._canvas is not None:
            h, w = self._canvas.shape
            ox, oy = self._origin
            if lo[0] >= ox and lo[1] >= oy and hi[0] < ox + w * res and hi[1] < oy + h * res:
                return
            lo = np.minimum(lo, (ox, oy))
            hi = np.maximum(hi, (ox + w * res, oy + h * res))
            anchor = np.array([ox, oy])
        else:
            anchor = np.floor(lo / res) * res
        # new origin on the old cell lattice, GROW_M beyond what is needed
        new_lo = anchor + np.floor((lo - GROW_M - anchor) / res) * res
        nw = math.ceil((hi[0] + GROW_M - new_lo[0]) / res)
        nh = math.ceil((hi[1] + GROW_M - new_lo[1]) / res)
        canvas = np.zeros((nh, nw), dtype=np.float32)
        if self._canvas is not None:
            c0 = round((self._origin[0] - new_lo[0]) / res)
            r0 = round((self._origin[1] - new_lo[1]) / res)
            h, w = self._canvas.shape
            canvas[r0:r0 + h, c0:c0 + w] = self._canvas
        self._canvas = canvas
        self._origin = (float(new_lo[0]), float(new_lo[1]))

    def stats(self) -> dict:
        """``scans``, ``nodes``, ``loop_closures``, ``free_area_m2`` (of the latest ``grid``)."""
        return {"scans": self.scans, "nodes": self.nodes, "loop_closures": len(self.slam.closures),
                "free_area_m2": round(self._free_m2, 2)}

    def records(self) -> list[ScanRecord]:
        """The scans that became nodes (odometry in the map frame), in order."""
        return [n.record for n in self.slam.nodes]

    def finish(self) -> tuple[OccupancyGrid, list[Pose2D]]:
        """Solve the graph once more; the final grid (trimmed to what was seen, 1 m margin) and
        the node trajectory. Fewer than ``min_nodes`` nodes: ``TooFewScans``, nothing changes."""
        if self.nodes < self.min_nodes:
            raise TooFewScans(f"too few scans to save a map: {self.nodes} mapped scans (at least "
                              f"{self.min_nodes}: drive about {0.2 * self.min_nodes:.0f} m or more)")
        poses = self.slam.finish()  # every scan given to GraphSlam is a node
        grid = build_grid(self.records(), poses, resolution=self.resolution, max_range=MAX_RANGE_M)
        return grid, poses
