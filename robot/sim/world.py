"""The simulated world: the map's true occupancy plus obstacles that are not on the map.

Two uses, two representations:
- ray casting (the sensors) runs on ``truth``, an occupancy raster at the map resolution or
  finer with every obstacle burnt in, so one kernel serves walls and obstacles alike;
- collision checks of the full footprint are exact for obstacles (convex polygon overlap) and
  per cell for the grid's occupied cells (each cell a square tested against each footprint part).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.ndimage import distance_transform_edt

from robot.footprint import circumscribed_radius, footprint_parts
from robot.geometry import Pose2D
from robot.grid import OCCUPIED, OccupancyGrid, points_in_polygon
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class Box:
    """A rectangle centred at (x, y), ``length`` along its yaw, ``width`` across (map frame)."""

    x: float
    y: float
    yaw: float
    length: float
    width: float

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0):
            raise ValueError(f"box length and width must be positive, got {self.length} x {self.width}")

    def polygon(self) -> np.ndarray:
        hl, hw = self.length / 2.0, self.width / 2.0
        local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
        return Pose2D(self.x, self.y, self.yaw).transform_points(local)


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ValueError(f"circle radius must be positive, got {self.radius}")


Obstacle = Box | Circle


def _polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons (touching counts as overlap)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack([-edges[:, 1], edges[:, 0]])
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))):
            return False
    return True


def _polygon_circle_overlap(poly: np.ndarray, cx: float, cy: float, r: float) -> bool:
    c = np.array([[cx, cy]])
    if points_in_polygon(c, poly)[0]:
        return True
    p0 = poly
    d = np.roll(poly, -1, axis=0) - p0
    t = np.clip(((c - p0) * d).sum(axis=1) / (d * d).sum(axis=1), 0.0, 1.0)
    closest = p0 + t[:, None] * d
    return bool(np.min(np.hypot(closest[:, 0] - cx, closest[:, 1] - cy)) <= r)


def _squares_overlap_polygon(lo: np.ndarray, size: float, poly: np.ndarray) -> np.ndarray:
    """Which axis-aligned squares (lower corners ``lo`` (N, 2), side ``size``) overlap convex ``poly``."""
    hi = lo + size
    # axes of the squares
    ok = ((poly[:, 0].max() >= lo[:, 0]) & (poly[:, 0].min() <= hi[:, 0])
          & (poly[:, 1].max() >= lo[:, 1]) & (poly[:, 1].min() <= hi[:, 1]))
    # axes of the polygon's edges
    edges = np.roll(poly, -1, axis=0) - poly
    for nx, ny in np.column_stack([-edges[:, 1], edges[:, 0]]):
        proj = poly @ np.array([nx, ny])
        # a square's projection: centre +- half extent along the axis
        centre = (lo + hi) / 2.0 @ np.array([nx, ny])
        half = size / 2.0 * (abs(nx) + abs(ny))
        ok &= (centre + half >= proj.min()) & (centre - half <= proj.max())
    return ok


@njit(cache=True, nogil=True)
def _any_square_overlaps(mask: np.ndarray, size: float, gx: np.ndarray,
                         gy: np.ndarray) -> bool:  # pragma: no cover
    """Does any occupied cell of ``mask`` (side ``size``) overlap the convex polygon (gx, gy)?

    The same tests as ``_squares_overlap_polygon`` over the cells of the polygon's bounding box,
    compiled and stopping at the first hit: the simulator asks this at every physics step.
    """
    n = gx.size
    xmin, xmax, ymin, ymax = gx.min(), gx.max(), gy.min(), gy.max()
    h, w = mask.shape
    c0 = max(math.floor(xmin / size), 0)
    c1 = min(math.floor(xmax / size) + 1, w)
    r0 = max(math.floor(ymin / size), 0)
    r1 = min(math.floor(ymax / size) + 1, h)
    nxs = np.empty(n)
    nys = np.empty(n)
    pmin = np.empty(n)
    pmax = np.empty(n)
    for k in range(n):
        j = (k + 1) % n
        nx, ny = -(gy[j] - gy[k]), gx[j] - gx[k]
        nxs[k], nys[k] = nx, ny
        lo, hi = math.inf, -math.inf
        for m in range(n):
            p = gx[m] * nx + gy[m] * ny
            lo, hi = min(lo, p), max(hi, p)
        pmin[k], pmax[k] = lo, hi
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not mask[r, c]:
                continue
            lx, ly = float(c) * size, float(r) * size
            hx, hy = lx + size, ly + size
            if not (xmax >= lx and xmin <= hx and ymax >= ly and ymin <= hy):
                continue
            hit = True
            for k in range(n):
                nx, ny = nxs[k], nys[k]
                centre = (lx + hx) / 2.0 * nx + (ly + hy) / 2.0 * ny
                half = size / 2.0 * (abs(nx) + abs(ny))
                if not (centre + half >= pmin[k] and centre - half <= pmax[k]):
                    hit = False
                    break
            if hit:
                return True
    return False


class World:
    """True occupancy for sensors and collisions; the robot never reads it.

    ``grid``: the map as it really is (cells >= ``occupied_threshold`` are walls; unknown cells
    count as free unless ``unknown_is_occupied``). ``obstacles``: things not on the map.
    ``raster_factor``: the truth raster is this many times finer than the map (integer >= 1).
    """

    def __init__(self, grid: OccupancyGrid, obstacles: list[Obstacle] | None = None,
                 raster_factor: int = 2, occupied_threshold: int = 65,
                 unknown_is_occupied: bool = False) -> None:
        if not (isinstance(raster_factor, int) and raster_factor >= 1):
            raise ValueError(f"raster_factor must be an integer >= 1, got {raster_factor!r}")
        self.grid = grid
        self.obstacles: list[Obstacle] = list(obstacles or [])
        for ob in self.obstacles:
            if not isinstance(ob, Box | Circle):
                raise ValueError(f"obstacle must be a Box or Circle, got {type(ob).__name__}")
        self.raster_factor = raster_factor
        self.occupied_threshold = occupied_threshold
        self.unknown_is_occupied = unknown_is_occupied
        self._wall_mask = grid.occupied_mask(occupied_threshold, unknown_is_occupied)
        self.visible_packs: list[np.ndarray] = []  # pack outlines the sensors see (robot.sim.packs)
        self.visible_bodies: list[np.ndarray] = []  # other forklifts' outlines (robot.sim.bodies)
        self._parts_params: RobotParams | None = None
        self._parts: list[np.ndarray] = []
        self._circles: list[tuple[float, float, float]] = []
        self._radius = 0.0
        self._rebuild_truth()

    # --- truth raster ----------------------------------------------------------------------
    def _rebuild_truth(self) -> None:
        k = self.raster_factor
        walls = np.repeat(np.repeat(self._wall_mask, k, axis=0), k, axis=1)
        truth = OccupancyGrid(np.where(walls, OCCUPIED, 0).astype(np.int8),
                              self.grid.resolution / k, self.grid.origin)
        for ob in self.obstacles:
            truth.fill_polygon(self._obstacle_polygon(ob, truth.resolution), OCCUPIED)
        self.truth = truth
        # per obstacle: its polygon (boxes; None for circles) and a bounding circle (x, y, r)
        self._obstacle_geometry = [
            (ob, ob.polygon(), ob.x, ob.y, 0.5 * math.hypot(ob.length, ob.width)) if isinstance(ob, Box)
            else (ob, None, ob.x, ob.y, ob.radius) for ob in self.obstacles]
        self.truth_mask = np.ascontiguousarray(truth.data >= OCCUPIED)
        # distance (m) from each raster cell to the nearest occupied one: a cheap "surely free" test
        self._clearance = distance_transform_edt(~self.truth_mask) * truth.resolution
        self.truth_clearance = np.ascontiguousarray(self._clearance, dtype=np.float64)

    @staticmethod
    def _obstacle_polygon(ob: Obstacle, resolution: float) -> np.ndarray:
        if isinstance(ob, Box):
            return ob.polygon()
        # enough vertices that the chord error stays below a tenth of a raster cell
        n = max(16, math.ceil(math.pi / math.acos(max(-1.0, 1.0 - 0.1 * resolution / ob.radius))))
        a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        return np.column_stack([ob.x + ob.radius * np.cos(a), ob.y + ob.radius * np.sin(a)])

    def add_obstacle(self, ob: Obstacle) -> None:
        if not isinstance(ob, Box | Circle):
            raise ValueError(f"obstacle must be a Box or Circle, got {type(ob).__name__}")
        self.obstacles.append(ob)
        self._rebuild_truth()

    def set_visible_packs(self, polygons: list[np.ndarray]) -> None:
        """The packs the sensors see (outlines, map frame): ray cast exactly (``robot.sim.sensors``),
        not burnt into the truth raster, whose 2.5 cm cells would shift their faces by up to a cell.
        They are no obstacles of the footprint tests here (``robot.sim.packs`` judges contact)."""
        self.visible_packs = [np.asarray(p, dtype=float) for p in polygons]

    def set_visible_bodies(self, polygons: list[np.ndarray]) -> None:
        """The outlines of other forklifts the sensors see (``robot.sim.bodies``), ray cast exactly
        like the packs; contact with them is the simulator's robot-robot judge, not these tests."""
        self.visible_bodies = [np.asarray(p, dtype=float) for p in polygons]

    def polygon_hits(self, poly: np.ndarray) -> bool:
        """Does a convex polygon (map frame) touch a wall cell or an obstacle?"""
        cx, cy = poly.mean(axis=0)
        r = float(np.hypot(poly[:, 0] - cx, poly[:, 1] - cy).max())
        if self.clearance_at(float(cx), float(cy)) > r + 2.0 * self.grid.resolution:
            return False  # (the clearance counts visible packs too: only ever smaller, still safe)
        return bool(self._obstacle_hits(poly, (float(cx), float(cy), r)) or self._any_cell_hit(poly))

    def clear_obstacles(self) -> None:
        self.obstacles.clear()
        self._rebuild_truth()

    def occupied_at(self, x: float, y: float) -> bool:
        """Is the truth raster occupied at a map point (outside the raster: free)."""
        col, row = self.truth.world_to_cell(x, y)
        if not (0 <= col < self.truth.width and 0 <= row < self.truth.height):
            return False
        return bool(self.truth_mask[row, col])

    # --- collisions -------------------------------------------------------------------------
    def footprint_polygons(self, pose: Pose2D, params: RobotParams = DEFAULT_PARAMS) -> list[np.ndarray]:
        return [pose.transform_points(p) for p in footprint_parts(params)]

    def _obstacle_hits(self, part: np.ndarray,
                       bound: tuple[float, float, float] | None = None) -> list[Obstacle]:
        """Obstacles overlapping one convex part (map frame). ``bound`` = (x, y, r), a circle holding
        the part: obstacles whose own bounding circle does not meet it are skipped untested."""
        hits: list[Obstacle] = []
        for ob, poly, ox, oy, orad in self._obstacle_geometry:
            if bound is not None and math.hypot(ox - bound[0], oy - bound[1]) > orad + bound[2] + 1e-6:
                continue
            if poly is not None:
                if _polygons_overlap(part, poly):
                    hits.append(ob)
            elif _polygon_circle_overlap(part, ob.x, ob.y, ob.radius):
                hits.append(ob)
        return hits

    def _cell_hits(self, part: np.ndarray) -> np.ndarray:
        """(col, row) of occupied map cells overlapping one convex part (map frame), (N, 2)."""
        g = self.grid
        gx, gy = g.world_to_grid_frame(part[:, 0], part[:, 1])
        c0 = max(math.floor(gx.min() / g.resolution), 0)
        c1 = min(math.floor(gx.max() / g.resolution) + 1, g.width)
        r0 = max(math.floor(gy.min() / g.resolution), 0)
        r1 = min(math.floor(gy.max() / g.resolution) + 1, g.height)
        if c0 >= c1 or r0 >= r1:
            return np.zeros((0, 2), dtype=np.int64)
        rows, cols = np.nonzero(self._wall_mask[r0:r1, c0:c1])
        if rows.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        cols = cols + c0
        rows = rows + r0
        lo = np.column_stack([cols, rows]).astype(float) * g.resolution
        hit = _squares_overlap_polygon(lo, g.resolution, np.column_stack([gx, gy]))
        return np.column_stack([cols[hit], rows[hit]])

    def _any_cell_hit(self, part: np.ndarray) -> bool:
        """``len(self._cell_hits(part)) > 0``, without listing the cells."""
        gx, gy = self.grid.world_to_grid_frame(part[:, 0], part[:, 1])
        return bool(_any_square_overlaps(self._wall_mask, float(self.grid.resolution),
                                         np.ascontiguousarray(gx), np.ascontiguousarray(gy)))

    def colliding_obstacles(self, pose: Pose2D, params: RobotParams = DEFAULT_PARAMS) -> list[Obstacle]:
        """Obstacles the footprint at ``pose`` touches or overlaps (exact polygon tests)."""
        parts = self.footprint_polygons(pose, params)
        return [ob for ob in self.obstacles if any(ob in self._obstacle_hits(p) for p in parts)]

    def colliding_cells(self, pose: Pose2D, params: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
        """(col, row) of the map's occupied cells the footprint overlaps, shape (N, 2)."""
        found = [self._cell_hits(p) for p in self.footprint_polygons(pose, params)]
        return np.unique(np.vstack(found), axis=0)

    def clearance_at(self, x: float, y: float) -> float:
        """Distance (m, to within a raster cell) from a map point to the nearest wall or obstacle.

        Outside the raster it is 0, which only means "do the exact test".
        """
        t = self.truth
        dx, dy = x - t.origin.x, y - t.origin.y
        if t.origin.yaw != 0.0:  # as ``OccupancyGrid.world_to_grid_frame``, in scalars
            c, s = math.cos(t.origin.yaw), math.sin(t.origin.yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        col, row = math.floor(dx / t.resolution), math.floor(dy / t.resolution)
        if not (0 <= col < t.width and 0 <= row < t.height):
            return 0.0
        return float(self._clearance[row, col])

    def _parts_for(self, params: RobotParams) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
        if self._parts_params is not params:
            parts = footprint_parts(params)
            circles = []
            for p in parts:
                cx, cy = p.mean(axis=0)
                circles.append((float(cx), float(cy), float(np.hypot(p[:, 0] - cx, p[:, 1] - cy).max())))
            self._parts_params, self._parts, self._circles = params, parts, circles
            self._radius = circumscribed_radius(params)
        return self._parts, self._circles

    def in_collision(self, pose: Pose2D, params: RobotParams = DEFAULT_PARAMS) -> bool:
        """Does the full footprint at ``pose`` touch a wall cell or an obstacle?

        The distance field rules out most poses cheaply (first the whole footprint's
        circumscribed circle, then each part's); only parts near something get the exact tests.
        """
        margin = 2.0 * self.grid.resolution
        parts, circles = self._parts_for(params)
        if self.clearance_at(pose.x, pose.y) > self._radius + margin:
            return False
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        for part, (cx, cy, r) in zip(parts, circles, strict=True):
            wx, wy = pose.x + c * cx - s * cy, pose.y + s * cx + c * cy
            if self.clearance_at(wx, wy) > r + margin:
                continue
            world_part = pose.transform_points(part)
            if self._obstacle_hits(world_part, (wx, wy, r)) or self._any_cell_hit(world_part):
                return True
        return False


def make_hall_grid(resolution: float = 0.05) -> OccupancyGrid:
    """A 20 m x 14 m hall (x in [-4, 16], y in [-5, 9]) with 0.15 m walls and five pillars.

    The built-in world of the simulator experiments when no map file is given: the square and
    straight tests start at the origin heading +x, and the pillars give the laser features in
    every direction, so a scan pins down the pose along the hall as well as across it.
    """
    if not resolution > 0:
        raise ValueError("resolution must be positive")
    x0, y0, x1, y1, t = -4.0, -5.0, 16.0, 9.0, 0.15
    grid = OccupancyGrid.empty(x1 - x0, y1 - y0, resolution, origin=Pose2D(x0, y0, 0.0))

    def rect(ax: float, ay: float, bx: float, by: float) -> np.ndarray:
        return np.array([[ax, ay], [bx, ay], [bx, by], [ax, by]])

    for wall in (rect(x0, y0, x1, y0 + t), rect(x0, y1 - t, x1, y1),
                 rect(x0, y0, x0 + t, y1), rect(x1 - t, y0, x1, y1)):
        grid.fill_polygon(wall, OCCUPIED)
    for px, py, s in ((-2.0, 7.0, 0.4), (10.0, -3.0, 0.5), (13.0, 5.0, 0.4), (7.0, 7.5, 0.6),
                      (-2.5, -3.0, 0.4), (4.0, -3.5, 0.3), (1.5, -3.0, 0.3), (-2.0, 3.0, 0.3)):
        grid.fill_polygon(rect(px - s / 2, py - s / 2, px + s / 2, py + s / 2), OCCUPIED)
    # a recess in the far wall and a shelf along the left wall break the symmetry
    grid.fill_polygon(rect(14.0, 2.0, x1, 3.5), OCCUPIED)
    grid.fill_polygon(rect(2.0, y1 - 1.0, 5.0, y1), OCCUPIED)
    return grid
