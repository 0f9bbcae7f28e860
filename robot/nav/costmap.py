"""A layered costmap (static, obstacle, inflation, keep-out) with Nav2's cost values.

Why: planners and controllers need one raster that says where the forklift must never be
(walls, things the laser sees that are not on the map, keep-out zones) and how close to them
it is. The layers follow ROS costmap_2d / Nav2:

- static: the map's occupied cells (>= ``occupied_threshold``) are lethal, unknown cells stay
  unknown (255) unless ``track_unknown`` is off;
- obstacle: laser returns mark their cell; every beam clears the cells it passed through (ray
  tracing), so an object that has left is cleared again - also by beams with no return, which
  the thesis' ROS setup did not do (section 6.2.1.4: an observer's legs stayed in the costmap).
  Returns on or within ``static_tolerance_m`` of a wall are not marked: the static layer has the
  wall already, and noise or a few cm of localization error must not narrow a 90 cm door;
- keep-out: ``MapBundle`` zones of kind ``keepout`` are lethal;
- inflation: cost decays with the distance ``d`` to the nearest lethal cell (scipy's Euclidean
  distance transform) exactly as Nav2's InflationLayer: 253 (inscribed) for ``d <= inscribed``,
  ``int(252 * exp(-cost_scaling * (d - inscribed)))`` up to ``inflation_radius``, 0 beyond.

Costs: 0 free, 1..252 inflated, 253 inscribed, 254 lethal, 255 unknown. The costmap shares the
map's grid geometry (resolution, origin with yaw, row 0 at the origin). Plain numpy/scipy; time
is passed in (marks may expire after ``obstacle_timeout_s``); no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from scipy import ndimage

from robot.footprint import footprint_outline
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.mapfile import MapBundle, Zone
from robot.messages import LaserScan
from robot.nav.distance import nearest_sources
from robot.params import DEFAULT_PARAMS, RobotParams

FREE_SPACE = 0
MAX_NON_OBSTACLE = 252
INSCRIBED = 253
LETHAL = 254
NO_INFORMATION = 255


@dataclass(frozen=True)
class CostmapConfig:
    """Costmap settings (Nav2 names in brackets; defaults are Nav2's where it has one)."""

    inflation_radius_m: float = 0.55  # [inflation_radius]
    cost_scaling: float = 3.0  # [cost_scaling_factor], 1/m
    inscribed_radius_m: float | None = None  # None: from the footprint (distance base_link -> outline)
    occupied_threshold: int = 65  # map cells >= this are lethal (map_server's occupied)
    track_unknown: bool = True  # [track_unknown_space]: unknown map cells cost 255, else 0
    unknown_is_lethal: bool = False  # default for lethal_mask()
    obstacle_max_range_m: float = 7.5  # [obstacle_max_range]: returns beyond are not marked
    raytrace_max_range_m: float = 8.0  # [raytrace_max_range]
    clear_on_no_return: bool = True  # beams without a return clear up to min(range_max, raytrace range)
    obstacle_timeout_s: float | None = None  # marks older than this are dropped (None: kept until cleared)
    inflate_keepout: bool = True  # keep-out cells are inflation sources like walls
    # Returns landing within this distance of a wall cell (centre to centre) are taken for that
    # wall (range noise, a few cm of localization error) and not marked; 0 marks them (Nav2).
    static_tolerance_m: float = 0.05

    def __post_init__(self) -> None:
        if not (self.inflation_radius_m >= 0 and math.isfinite(self.inflation_radius_m)):
            raise ValueError(f"inflation_radius_m must be >= 0, got {self.inflation_radius_m}")
        if not self.cost_scaling > 0:
            raise ValueError(f"cost_scaling must be positive, got {self.cost_scaling}")
        if self.inscribed_radius_m is not None and not self.inscribed_radius_m >= 0:
            raise ValueError(f"inscribed_radius_m must be >= 0, got {self.inscribed_radius_m}")
        if not 1 <= self.occupied_threshold <= 100:
            raise ValueError(f"occupied_threshold must be in 1..100, got {self.occupied_threshold}")
        if not (self.obstacle_max_range_m > 0 and self.raytrace_max_range_m > 0):
            raise ValueError("obstacle_max_range_m and raytrace_max_range_m must be positive")
        if not self.static_tolerance_m >= 0:
            raise ValueError(f"static_tolerance_m must be >= 0, got {self.static_tolerance_m}")
        if self.obstacle_timeout_s is not None and not self.obstacle_timeout_s > 0:
            raise ValueError(f"obstacle_timeout_s must be positive or None, got {self.obstacle_timeout_s}")


def footprint_inscribed_radius(params: RobotParams = DEFAULT_PARAMS) -> float:
    """Distance from base_link to the nearest edge of the footprint outline (Nav2's definition).

    base_link sits on the front axle, so for the forklift this is the 0.10 m to the chassis
    front between the tines, not half the width.
    """
    poly = footprint_outline(params)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", -a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return float(np.hypot(closest[:, 0], closest[:, 1]).min())


def inflation_cost(distance_m: np.ndarray, inscribed_m: float, radius_m: float, scaling: float) -> np.ndarray:
    """Nav2's inflation cost (uint8) of cells at ``distance_m`` from the nearest lethal cell."""
    d = np.asarray(distance_m, dtype=np.float64)
    with np.errstate(over="ignore"):
        decay = (INSCRIBED - 1) * np.exp(-scaling * (d - inscribed_m))
    cost = np.where(d <= radius_m, np.floor(decay), 0.0)
    cost = np.where(d <= inscribed_m, INSCRIBED, cost)
    cost = np.where(d <= 0.0, LETHAL, cost)
    return np.clip(cost, 0, LETHAL).astype(np.uint8)


@njit(cache=True, nogil=True)
def capped_sq_distance(sources: np.ndarray, cap: int) -> np.ndarray:  # pragma: no cover
    """``min(d2, cap)`` per cell, d2 the squared distance (in cells, an integer) to the nearest source.

    Exact in integers, like ``distance_transform_edt(~sources) ** 2`` rounded, computed only within
    reach of the cap (``robot.nav.distance``): only what the inflation's look-up table needs.
    """
    reach = 0
    while reach * reach < cap:
        reach += 1
    dr, col = nearest_sources(sources, reach)
    h, w = sources.shape
    out = np.full((h, w), cap, np.int64)
    for r in range(h):
        for c in range(w):
            q = col[r, c]
            if q >= 0:
                out[r, c] = min(dr[r, c] * dr[r, c] + (c - q) * (c - q), cap)
    return out


def combine_with_unknown(base: np.ndarray, inflated: np.ndarray) -> np.ndarray:
    """max(base, inflated), except unknown cells stay unknown unless inflated to inscribed or more."""
    out = np.maximum(base, inflated)
    unknown = base == NO_INFORMATION
    out[unknown] = np.where(inflated[unknown] >= INSCRIBED, inflated[unknown], NO_INFORMATION)
    return out


def zone_mask(grid: OccupancyGrid, zones: list[Zone], kind: str = "keepout") -> np.ndarray:
    """Cells whose centre lies inside any zone of ``kind``."""
    probe = OccupancyGrid(np.zeros(grid.data.shape, dtype=np.int8), grid.resolution, grid.origin)
    for z in zones:
        if z.kind == kind:
            probe.fill_polygon(z.polygon, 1)
    return probe.data == 1


@njit(cache=True, nogil=True)
def _ray_samples(ox: float, oy: float, c: np.ndarray, s: np.ndarray, k0: np.ndarray, counts: np.ndarray,
                 own: np.ndarray, step: float, w: int, r0: int, r1: int, c0: int, c1: int,
                 total: int) -> np.ndarray:  # pragma: no cover
    """Flat cells of each beam's samples ``k0 .. k0 + count - 1`` (times ``step`` cells along it),
    clipped to the box, without the beam's own return cell; beam by beam, in order."""
    out = np.empty(total, np.int64)
    n = 0
    for b in range(c.size):
        for k in range(k0[b], k0[b] + counts[b]):
            t = k * step
            col = min(max(math.floor(ox + t * c[b]), c0), c1 - 1)
            row = min(max(math.floor(oy + t * s[b]), r0), r1 - 1)
            lin = row * w + col
            if lin != own[b]:
                out[n] = lin
                n += 1
    return out[:n]


def _slab(o: float, d: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter interval [t0, t1] where ``o + t d`` lies in [lo, hi] (per ray)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo - o) / d
        tb = (hi - o) / d
    t0 = np.where(d == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), np.minimum(ta, tb))
    t1 = np.where(d == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), np.maximum(ta, tb))
    return t0, t1


def beam_cells(grid: OccupancyGrid, scan: LaserScan, sensor_pose_map: Pose2D, config: CostmapConfig,
               clear_box: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Flat cell indices (``row * width + col``) to clear and to mark for one scan.

    Every beam clears the cells it passes through (sampled every half cell) up to its return,
    or, without a return, up to ``min(range_max, raytrace range)``; a return within
    ``obstacle_max_range`` marks its cell, and a beam never clears its own return's cell.
    ``clear_box`` = (row0, row1, col0, col1), exclusive ends: only cells inside it can need
    clearing (where marks are), so rays are clipped to it - the result is the same, faster.
    Vectorised over beams and samples; no Python loop over beams.
    """
    h, w = grid.data.shape
    res = grid.resolution
    r = np.asarray(scan.ranges, dtype=np.float64)
    finite = np.isfinite(r)
    hit = finite & (r >= scan.range_min) & (r < scan.range_max)
    no_return = (~finite & ~np.isnan(r)) | (finite & (r >= scan.range_max))
    # Work in the grid's own frame, in cell units.
    gx, gy = grid.world_to_grid_frame(sensor_pose_map.x, sensor_pose_map.y)
    ox, oy = float(gx) / res, float(gy) / res
    ang = sensor_pose_map.yaw - grid.origin.yaw + scan.angles
    c, s = np.cos(ang), np.sin(ang)
    # Marks.
    mark = hit & (r <= config.obstacle_max_range_m)
    mc = np.floor(ox + r[mark] / res * c[mark]).astype(np.int64)
    mr = np.floor(oy + r[mark] / res * s[mark]).astype(np.int64)
    inb = (mc >= 0) & (mc < w) & (mr >= 0) & (mr < h)
    marks = mr[inb] * w + mc[inb]
    if clear_box is None:
        return np.zeros(0, dtype=np.int64), marks
    # Clearing: each ray's stretch [0, length) clipped to the box (slab method), in cells.
    reach = min(scan.range_max, config.raytrace_max_range_m)
    length = np.where(hit, np.minimum(r, config.raytrace_max_range_m), 0.0)
    if config.clear_on_no_return:
        length = np.where(no_return, reach, length)
    r0, r1, c0, c1 = clear_box
    tx0, tx1 = _slab(ox, c, c0, c1)
    ty0, ty1 = _slab(oy, s, r0, r1)
    t0 = np.maximum(np.maximum(tx0, ty0), 0.0)
    t1 = np.minimum(np.minimum(tx1, ty1), length / res)
    step = 0.5
    crosses = t1 > t0  # the ray's stretch meets the box (finite then)
    k0 = np.where(crosses, np.ceil(np.where(crosses, t0, 0.0) / step), 0.0)
    kend = np.where(crosses, np.floor((np.where(crosses, t1, 0.0) - 1e-9) / step), -1.0)
    counts = np.maximum(kend - k0 + 1, 0).astype(np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64), marks
    # A beam never clears its own return's cell.
    hc = np.floor(ox + np.where(hit, r, 0.0) / res * c).astype(np.int64)
    hr = np.floor(oy + np.where(hit, r, 0.0) / res * s).astype(np.int64)
    own = np.where(hit, hr * w + hc, -1)
    return _ray_samples(ox, oy, c, s, k0.astype(np.int64), counts, own, step, w, r0, r1, c0, c1,
                        total), marks


@dataclass
class CostWindow:
    """A square piece of a costmap around a point (grid-aligned), for local controllers.

    Cells outside the map are unknown (255). ``origin`` is the pose of the window's cell (0, 0)
    outer corner in the map frame, with the map grid's yaw.
    """

    cost: np.ndarray  # uint8 (H, W)
    resolution: float
    origin: Pose2D
    unknown_is_lethal: bool = False

    @property
    def geometry(self) -> OccupancyGrid:
        """The map grid's geometry (resolution, origin, shape); its data is all zeros, not costs."""
        return self._geometry

    @property
    def grid(self) -> OccupancyGrid:
        return OccupancyGrid(np.zeros(self.cost.shape, dtype=np.int8), self.resolution, self.origin)

    def world_to_cell(self, x, y):
        return self.grid.world_to_cell(x, y)

    def cell_to_world(self, col, row):
        return self.grid.cell_to_world(col, row)

    def lethal_mask(self, unknown_is_lethal: bool | None = None) -> np.ndarray:
        unk = self.unknown_is_lethal if unknown_is_lethal is None else unknown_is_lethal
        return (self.cost == LETHAL) | (unk & (self.cost == NO_INFORMATION))


class Costmap:
    """The layered costmap over a map's grid. Build with :meth:`from_bundle`."""

    def __init__(self, grid: OccupancyGrid, zones: list[Zone] | None = None,
                 config: CostmapConfig | None = None, params: RobotParams = DEFAULT_PARAMS):
        self.config = config or CostmapConfig()
        self.params = params
        # Geometry only (world <-> cell, bounds); its data is not used.
        self._geometry = OccupancyGrid(np.zeros(grid.data.shape, dtype=np.int8), grid.resolution, grid.origin)
        self._shape = grid.data.shape
        cfg = self.config
        self.inscribed_radius_m = (cfg.inscribed_radius_m if cfg.inscribed_radius_m is not None
                                   else footprint_inscribed_radius(params))
        if cfg.inflation_radius_m < self.inscribed_radius_m:
            raise ValueError(f"inflation_radius_m {cfg.inflation_radius_m} is below the inscribed radius "
                             f"{self.inscribed_radius_m:.3f}")
        self.zones = list(zones or [])
        self._static_lethal = grid.data >= cfg.occupied_threshold
        k = math.floor(cfg.static_tolerance_m / grid.resolution + 1e-9)
        if k > 0 and self._static_lethal.any():  # dilate the walls by a disk of k cells
            yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
            disk = (xx * xx + yy * yy) * grid.resolution**2 <= cfg.static_tolerance_m**2 + 1e-12
            self._no_mark = ndimage.binary_dilation(self._static_lethal, structure=disk)
        else:
            self._no_mark = self._static_lethal
        self._unknown = (grid.data < 0) if cfg.track_unknown else np.zeros(self._shape, dtype=bool)
        self._keepout = zone_mask(grid, self.zones, "keepout")
        self._speed = self._speed_raster(grid)
        self._obstacle = np.zeros(self._shape, dtype=bool)
        self._mark_time = np.full(self._shape, -np.inf, dtype=np.float64)
        self._obs_bbox: tuple[int, int, int, int] | None = None  # r0, r1, c0, c1 (exclusive ends)
        self._margin = math.ceil(cfg.inflation_radius_m / grid.resolution) + 1
        d2 = np.arange((self._margin + 1) ** 2 + 1)
        self._lut = inflation_cost(np.sqrt(d2) * grid.resolution, self.inscribed_radius_m,
                                   cfg.inflation_radius_m, cfg.cost_scaling)
        self._static_cost = self._build_static_cost()
        self._cost = self._static_cost.copy()
        self.version = 0  # incremented whenever ``cost`` changes (for consumers' caches)
        self.last_update: float | None = None

    @classmethod
    def from_bundle(cls, bundle: MapBundle, params: RobotParams = DEFAULT_PARAMS, *,
                    inflation_radius_m: float | None = None, cost_scaling: float | None = None,
                    config: CostmapConfig | None = None, **overrides: object) -> Costmap:
        """A costmap over ``bundle``'s grid and zones. Keyword overrides go into ``CostmapConfig``."""
        cfg = config or CostmapConfig()
        changes = dict(overrides)
        if inflation_radius_m is not None:
            changes["inflation_radius_m"] = inflation_radius_m
        if cost_scaling is not None:
            changes["cost_scaling"] = cost_scaling
        if changes:
            cfg = replace(cfg, **changes)
        return cls(bundle.grid, bundle.zones, cfg, params)

    # --- geometry ---------------------------------------------------------------------------
    @property
    def resolution(self) -> float:
        return self._geometry.resolution

    @property
    def origin(self) -> Pose2D:
        return self._geometry.origin

    @property
    def width(self) -> int:
        return self._shape[1]

    @property
    def height(self) -> int:
        return self._shape[0]

    @property
    def geometry(self) -> OccupancyGrid:
        """The map grid's geometry (resolution, origin, shape); its data is all zeros, not costs."""
        return self._geometry

    @property
    def grid(self) -> OccupancyGrid:
        """An OccupancyGrid with this costmap's geometry (values: 100 lethal, -1 unknown, else 0)."""
        data = np.where(self._cost == LETHAL, 100, np.where(self._cost == NO_INFORMATION, -1, 0))
        return OccupancyGrid(data.astype(np.int8), self.resolution, self.origin)

    def world_to_cell(self, x, y):
        """(col, row) of map-frame points (may lie outside; check with ``in_bounds``)."""
        return self._geometry.world_to_cell(x, y)

    def cell_to_world(self, col, row):
        return self._geometry.cell_to_world(col, row)

    def in_bounds(self, col, row) -> np.ndarray:
        col, row = np.asarray(col), np.asarray(row)
        return (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)

    # --- contents ---------------------------------------------------------------------------
    @property
    def cost(self) -> np.ndarray:
        """uint8 (H, W) costs, read-only view (row 0 at the origin)."""
        v = self._cost.view()
        v.flags.writeable = False
        return v

    @property
    def obstacles(self) -> np.ndarray:
        """bool (H, W): cells currently marked by the obstacle layer (read-only view)."""
        v = self._obstacle.view()
        v.flags.writeable = False
        return v

    @property
    def keepout(self) -> np.ndarray:
        v = self._keepout.view()
        v.flags.writeable = False
        return v

    def lethal_mask(self, unknown_is_lethal: bool | None = None) -> np.ndarray:
        """bool (H, W): walls, marked obstacles and keep-out cells (and unknown cells if asked)."""
        unk = self.config.unknown_is_lethal if unknown_is_lethal is None else unknown_is_lethal
        mask = self._cost == LETHAL
        if unk:
            mask |= self._cost == NO_INFORMATION
        return mask

    def cost_at(self, x: float, y: float, outside: int = NO_INFORMATION) -> int:
        col, row = self.world_to_cell(x, y)
        if not (0 <= col < self.width and 0 <= row < self.height):
            return outside
        return int(self._cost[row, col])

    def speed_limit_at(self, x: float, y: float) -> float | None:
        """The lowest ``max_speed_mps`` of the speed zones covering (x, y), or None."""
        col, row = self.world_to_cell(x, y)
        if not (0 <= col < self.width and 0 <= row < self.height):
            return None
        v = float(self._speed[row, col])
        return None if math.isinf(v) else v

    def window(self, center: Pose2D | tuple[float, float], size_m: float) -> CostWindow:
        """A copy of the ``size_m`` x ``size_m`` square of cells around ``center`` (grid-aligned)."""
        if not size_m > 0:
            raise ValueError(f"window size must be positive, got {size_m}")
        cx, cy = (center.x, center.y) if isinstance(center, Pose2D) else center
        n = max(1, math.ceil(size_m / self.resolution))
        col, row = self.world_to_cell(cx, cy)
        c0, r0 = int(col) - n // 2, int(row) - n // 2
        out = np.full((n, n), NO_INFORMATION, dtype=np.uint8)
        sc0, sc1 = max(c0, 0), min(c0 + n, self.width)
        sr0, sr1 = max(r0, 0), min(r0 + n, self.height)
        if sc0 < sc1 and sr0 < sr1:
            out[sr0 - r0:sr1 - r0, sc0 - c0:sc1 - c0] = self._cost[sr0:sr1, sc0:sc1]
        ox, oy = self._corner(c0, r0)
        return CostWindow(out, self.resolution, Pose2D(ox, oy, self.origin.yaw),
                          self.config.unknown_is_lethal)

    # --- updates ----------------------------------------------------------------------------
    def update_from_scan(self, scan: LaserScan, sensor_pose_map: Pose2D, now: float,
                         wall_margin_m: float = 0.0) -> None:
        """Clear along every beam, then mark the returns, then re-inflate around the obstacles.

        ``sensor_pose_map``: the laser's pose in the map frame (robot pose composed with the
        scan's ``sensor_pose``). ``now``: the current time (s), for mark expiry.
        ``wall_margin_m``: returns within this distance of a mapped wall are not marked (beyond
        ``static_tolerance_m``): a scan placed by a pose a few cm uncertain still marks a box in
        the open, but cannot paint a ghost wall in front of a real one.
        """
        if len(scan.ranges) == 0:
            return
        before = self._obs_bbox
        clear, marks = beam_cells(self._geometry, scan, sensor_pose_map, self.config, clear_box=before)
        marks = marks[~self._no_mark.ravel()[marks]]  # walls (and returns taken for them) are not marked
        if wall_margin_m > 0 and len(marks):
            marks = marks[self._wall_distance().ravel()[marks] > wall_margin_m]
        self._obstacle.ravel()[clear] = False
        self._obstacle.ravel()[marks] = True
        self._mark_time.ravel()[marks] = now
        self._expire(now)
        self._refresh(before)
        self.last_update = now

    def mark_points(self, points_map: np.ndarray, now: float, wall_margin_m: float | None = None) -> None:
        """Mark obstacle cells at (N, 2) map-frame points (e.g. from another sensor), no clearing.

        With ``wall_margin_m`` the points are treated as scan returns: none on or within that
        distance of a mapped wall (nor within ``static_tolerance_m``), and nothing is rebuilt when
        every remaining cell is marked already (cheap to call every cycle).
        """
        pts = np.asarray(points_map, dtype=float).reshape(-1, 2)
        col, row = self.world_to_cell(pts[:, 0], pts[:, 1])
        inb = self.in_bounds(col, row)
        if wall_margin_m is not None:
            col, row = col[inb], row[inb]
            keep = ~self._no_mark[row, col] & ~self._obstacle[row, col]
            if wall_margin_m > 0:
                keep &= self._wall_distance()[row, col] > wall_margin_m
            col, row = col[keep], row[keep]
            if len(col) == 0:
                return
            inb = np.ones(len(col), dtype=bool)
        before = self._obs_bbox
        self._obstacle[row[inb], col[inb]] = True
        self._mark_time[row[inb], col[inb]] = now
        self._refresh(before)

    def clear_footprint(self, pose: Pose2D) -> None:
        """Drop marks under the robot's footprint at ``pose`` (Nav2's footprint clearing): the robot
        cannot stand inside an obstacle, so such marks are its own forks or sensor noise."""
        before = self._obs_bbox
        if before is None:
            return
        r0, r1, c0, c1 = before
        probe = OccupancyGrid(np.zeros((r1 - r0, c1 - c0), dtype=np.int8), self.resolution,
                              Pose2D(*self._corner(c0, r0), self.origin.yaw))
        probe.fill_polygon(pose.transform_points(footprint_outline(self.params)), 1)
        inside = probe.data == 1
        if not (self._obstacle[r0:r1, c0:c1] & inside).any():
            return
        self._obstacle[r0:r1, c0:c1][inside] = False
        self._refresh(before)

    def _wall_distance(self) -> np.ndarray:
        """Distance (m) of every cell centre to the nearest mapped wall cell's centre (built once)."""
        if getattr(self, "_wall_dist", None) is None:
            self._wall_dist = (ndimage.distance_transform_edt(~self._static_lethal) * self.resolution
                               if self._static_lethal.any() else np.full(self._shape, np.inf))
        return self._wall_dist

    def _corner(self, col: int, row: int) -> tuple[float, float]:
        """Map-frame outer corner (origin side) of cell (col, row)."""
        x, y = self._geometry.cell_to_world(col - 0.5, row - 0.5)
        return float(x), float(y)

    def clear_obstacles(self) -> None:
        """Forget every marked obstacle (the static and keep-out layers stay)."""
        self._obstacle[:] = False
        self._mark_time[:] = -np.inf
        self._obs_bbox = None
        self._cost = self._static_cost.copy()
        self.version += 1

    def set_zones(self, zones: list[Zone]) -> None:
        """Replace the keep-out / speed zones (e.g. edited in the console) and rebuild."""
        self.zones = list(zones)
        geo = OccupancyGrid(np.zeros(self._shape, dtype=np.int8), self.resolution, self.origin)
        self._keepout = zone_mask(geo, self.zones, "keepout")
        self._speed = self._speed_raster(geo)
        self._static_cost = self._build_static_cost()
        self._obs_bbox_all()
        self._refresh(None, full=True)

    def set_params(self, params: RobotParams) -> None:
        """Another footprint (loaded / unloaded): the inscribed radius and the inflation follow it;
        the marked obstacles stay."""
        if params == self.params:
            return
        cfg = self.config
        inscribed = (cfg.inscribed_radius_m if cfg.inscribed_radius_m is not None
                     else footprint_inscribed_radius(params))
        if cfg.inflation_radius_m < inscribed:
            raise ValueError(f"inflation_radius_m {cfg.inflation_radius_m} is below the inscribed radius "
                             f"{inscribed:.3f}")
        self.params, self.inscribed_radius_m = params, inscribed
        d2 = np.arange((self._margin + 1) ** 2 + 1)
        self._lut = inflation_cost(np.sqrt(d2) * self.resolution, inscribed, cfg.inflation_radius_m,
                                   cfg.cost_scaling)
        self._static_cost = self._build_static_cost()
        self._refresh(None, full=True)

    # --- internals --------------------------------------------------------------------------
    def _inflate(self, sources: np.ndarray) -> np.ndarray:
        if not sources.any():
            return np.zeros(sources.shape, dtype=np.uint8)
        # Distances between cell centres are sqrt(integer) cells: look the cost up by the squared
        # distance (exact, as Nav2 caches it), beyond the inflation radius everything is 0.
        return self._lut[capped_sq_distance(np.ascontiguousarray(sources), self._lut.size - 1)]

    def _build_static_cost(self) -> np.ndarray:
        lethal = self._static_lethal | (self._keepout if self.config.inflate_keepout else False)
        cost = self._inflate(lethal)
        base = np.where(self._unknown, NO_INFORMATION, FREE_SPACE).astype(np.uint8)
        cost = combine_with_unknown(base, cost)
        cost[self._keepout] = LETHAL
        cost[self._static_lethal] = LETHAL
        return cost

    def _speed_raster(self, geo: OccupancyGrid) -> np.ndarray:
        speed = np.full(self._shape, np.inf, dtype=np.float32)
        for z in self.zones:
            if z.kind == "speed":
                m = zone_mask(geo, [z], "speed")
                speed[m] = np.minimum(speed[m], z.max_speed_mps)
        return speed

    def _expire(self, now: float) -> None:
        timeout = self.config.obstacle_timeout_s
        if timeout is None or self._obs_bbox is None:
            return
        old = self._obstacle & (self._mark_time < now - timeout)
        self._obstacle[old] = False

    def _obs_bbox_all(self) -> None:
        rows = np.flatnonzero(self._obstacle.any(axis=1))
        if rows.size == 0:
            self._obs_bbox = None
            return
        cols = np.flatnonzero(self._obstacle.any(axis=0))
        self._obs_bbox = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)

    def _refresh(self, before: tuple[int, int, int, int] | None, full: bool = False) -> None:
        """Recompute costs where obstacles were or are (their bounding boxes plus the inflation radius)."""
        self._obs_bbox_all()
        boxes = [b for b in (before, self._obs_bbox) if b is not None]
        if full:
            boxes = [(0, self.height, 0, self.width)]
        if not boxes:
            self.version += 1
            return
        m = self._margin
        r0 = max(min(b[0] for b in boxes) - m, 0)
        r1 = min(max(b[1] for b in boxes) + m, self.height)
        c0 = max(min(b[2] for b in boxes) - m, 0)
        c1 = min(max(b[3] for b in boxes) + m, self.width)
        obs = self._obstacle[r0:r1, c0:c1]
        static = self._static_cost[r0:r1, c0:c1]
        self._cost[r0:r1, c0:c1] = combine_with_unknown(static, self._inflate(obs)) if obs.any() else static
        self.version += 1
