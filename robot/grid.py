"""The occupancy grid shared by the simulator (true world) and navigation (the robot's map).

Cell values follow ROS ``nav_msgs/OccupancyGrid``: -1 unknown, 0 free ... 100 occupied.
``data[row, col]``: row 0 is the row at the origin (lowest y in the map's own frame), i.e. the
image file's *bottom* line; ``robot.mapfile`` flips on load and save. The origin is the pose of
cell (0, 0)'s outer corner in the map frame and may carry a yaw, as in map_server YAML.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass
class OccupancyGrid:
    data: np.ndarray  # int8, shape (height, width)
    resolution: float  # metres per cell
    origin: Pose2D = field(default_factory=Pose2D)

    def __post_init__(self) -> None:
        self.data = np.asarray(self.data, dtype=np.int8)
        if self.data.ndim != 2:
            raise ValueError("occupancy data must be 2-D")
        if not self.resolution > 0:
            raise ValueError("resolution must be positive")

    @classmethod
    def empty(cls, width_m: float, height_m: float, resolution: float, value: int = FREE,
              origin: Pose2D | None = None) -> OccupancyGrid:
        w = round(width_m / resolution)
        h = round(height_m / resolution)
        return cls(np.full((h, w), value, dtype=np.int8), resolution, origin or Pose2D())

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.width * self.resolution, self.height * self.resolution)

    def copy(self) -> OccupancyGrid:
        return OccupancyGrid(self.data.copy(), self.resolution, self.origin)

    # --- coordinates -------------------------------------------------------------------
    def world_to_grid_frame(self, x: np.ndarray | float, y: np.ndarray | float):
        """Map-frame points to the grid's own (unrotated) frame, in metres from the origin."""
        dx = np.asarray(x, dtype=float) - self.origin.x
        dy = np.asarray(y, dtype=float) - self.origin.y
        if self.origin.yaw == 0.0:
            return dx, dy
        c, s = math.cos(self.origin.yaw), math.sin(self.origin.yaw)
        return c * dx + s * dy, -s * dx + c * dy

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float):
        """(col, row) integer indices of map-frame points; may be outside the grid."""
        gx, gy = self.world_to_grid_frame(x, y)
        col = np.floor(gx / self.resolution).astype(np.int64)
        row = np.floor(gy / self.resolution).astype(np.int64)
        return col, row

    def cell_to_world(self, col: np.ndarray | float, row: np.ndarray | float):
        """Map-frame centre of cells (col, row)."""
        gx = (np.asarray(col, dtype=float) + 0.5) * self.resolution
        gy = (np.asarray(row, dtype=float) + 0.5) * self.resolution
        if self.origin.yaw == 0.0:
            return gx + self.origin.x, gy + self.origin.y
        c, s = math.cos(self.origin.yaw), math.sin(self.origin.yaw)
        return self.origin.x + c * gx - s * gy, self.origin.y + s * gx + c * gy

    def in_bounds(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        return (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)

    # --- content -----------------------------------------------------------------------
    def occupied_mask(self, threshold: int = 65, unknown_is_occupied: bool = False) -> np.ndarray:
        occ = self.data >= threshold
        if unknown_is_occupied:
            occ |= self.data < 0
        return occ

    def value_at(self, x: float, y: float, outside: int = UNKNOWN) -> int:
        col, row = self.world_to_cell(x, y)
        if not (0 <= col < self.width and 0 <= row < self.height):
            return outside
        return int(self.data[row, col])

    def fill_polygon(self, polygon: np.ndarray, value: int) -> None:
        """Set every cell whose centre lies inside ``polygon`` ((N, 2), map frame) to ``value``."""
        poly = np.asarray(polygon, dtype=float)
        col, row = self.world_to_cell(poly[:, 0], poly[:, 1])
        c0, c1 = max(int(col.min()), 0), min(int(col.max()) + 1, self.width)
        r0, r1 = max(int(row.min()), 0), min(int(row.max()) + 1, self.height)
        if c0 >= c1 or r0 >= r1:
            return
        cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
        wx, wy = self.cell_to_world(cc, rr)
        inside = points_in_polygon(np.column_stack([wx.ravel(), wy.ravel()]), poly).reshape(cc.shape)
        self.data[r0:r1, c0:c1][inside] = value


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule test of (N, 2) points against a simple polygon (M, 2); vectorised."""
    px, py = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = polygon[:, 0][None, :], polygon[:, 1][None, :]
    x1, y1 = np.roll(polygon[:, 0], -1)[None, :], np.roll(polygon[:, 1], -1)[None, :]
    crosses = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    return np.count_nonzero(crosses & (px < xint), axis=1) % 2 == 1


def cells_near_polygon(grid: OccupancyGrid, polygon: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """Mask (grid shape) of the cells that come within ``margin_m`` of ``polygon`` (map frame): their
    centre inside it, or within ``margin_m`` plus half a cell diagonal of its outline."""
    poly = np.asarray(polygon, dtype=float)
    out = np.zeros((grid.height, grid.width), dtype=bool)
    reach = margin_m + grid.resolution * math.sqrt(0.5)
    col, row = grid.world_to_cell(np.concatenate([poly[:, 0] - reach, poly[:, 0] + reach]),
                                  np.concatenate([poly[:, 1] - reach, poly[:, 1] + reach]))
    c0, c1 = max(int(col.min()), 0), min(int(col.max()) + 1, grid.width)
    r0, r1 = max(int(row.min()), 0), min(int(row.max()) + 1, grid.height)
    if c0 >= c1 or r0 >= r1:
        return out
    cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    wx, wy = grid.cell_to_world(cc, rr)
    pts = np.column_stack([np.ravel(wx), np.ravel(wy)])
    near = points_in_polygon(pts, poly)
    a, b = poly, np.roll(poly, -1, axis=0)
    for (ax, ay), (bx, by) in zip(a, b, strict=True):
        dx, dy = bx - ax, by - ay
        t = np.clip(((pts[:, 0] - ax) * dx + (pts[:, 1] - ay) * dy) / max(dx * dx + dy * dy, 1e-18), 0.0, 1.0)
        near |= np.hypot(pts[:, 0] - ax - t * dx, pts[:, 1] - ay - t * dy) <= reach
    out[r0:r1, c0:c1] = near.reshape(cc.shape)
    return out
