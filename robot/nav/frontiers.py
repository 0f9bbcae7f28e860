"""Frontier-based exploration, the pure part: where the map ends, and where to look from next.

A *frontier* cell is a known-free cell with an unknown 4-neighbour (Yamauchi 1997); touching
frontier cells (8-connected) form one frontier, and frontiers shorter than ``min_frontier_m``
are dropped (a gap of a cell or two between a wall's returns is no place to explore).

The forklift never drives into unknown space: the planner treats unknown cells as lethal for
the whole footprint (``robot.nav.navigator``), so a frontier itself is never a goal. The goal
is a *view pose*: a known-free cell ``view_min_m`` to ``view_max_m`` from the frontier with a
clear line of sight to it, facing it (the laser looks ahead over 270 deg), where the real
footprint (grown by ``footprint_margin_m``) fits in known free space. Which view poses are
reachable, and at what cost, comes from one Dijkstra over the known-free cells at least
``clearance_m`` from anything occupied or unknown (half the chassis width: the forklift turns
on the spot about base_link, so a corridor the chassis fits through in width is passable);
the lattice planner then plans the real path to the chosen pose, and a goal it cannot reach is
blacklisted by the caller (``robot.nav.explorer``).

Each frontier's best view pose is scored by information gain against path cost: the unknown
area its laser would see (rays cast over unknown cells up to ``sensor_range_m``, stopped by
occupied ones) less ``cost_per_m`` square metres per metre of travel. The highest score wins.
Pure numpy/scipy/numba; no clocks, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from robot.footprint import sample_footprint_points
from robot.geometry import Pose2D
from robot.grid import FREE, UNKNOWN, OccupancyGrid
from robot.nav.collision import FootprintChecker
from robot.nav.planners.gridsearch import dijkstra
from robot.params import DEFAULT_PARAMS, RobotParams

OCCUPIED_THRESHOLD = 65


@dataclass(frozen=True)
class FrontierConfig:
    min_frontier_m: float = 0.5  # shorter frontiers (in cells times the resolution) are ignored
    clearance_m: float = 0.36  # base_link this far from occupied/unknown cells to travel (half width + 5 cm)
    view_min_m: float = 0.9  # a view pose this far from its frontier at least (the forks stay clear)...
    view_max_m: float = 3.0  # ...and at most
    min_move_m: float = 0.75  # a view pose at least this far from the robot (where it stands it sees already)
    sensor_range_m: float = 6.0  # information gain: rays this long (the laser reaches 8 m)
    gain_rays: int = 180  # over 360 deg (the robot can turn where it stands)
    min_gain_m2: float = 0.5  # a view pose that would uncover less is not worth driving to
    cost_per_m: float = 0.3  # square metres of gain one metre of travel is worth
    footprint_margin_m: float = 0.05  # the footprint at a view pose, grown by this, in known free space
    candidates_per_frontier: int = 12  # view cells tried per frontier, cheapest path first...
    candidate_spacing_m: float = 0.3  # ...each this far from the ones tried before
    yaw_tries_deg: tuple[float, ...] = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 180.0)

    def __post_init__(self) -> None:
        for name in ("min_frontier_m", "clearance_m", "view_min_m", "view_max_m", "min_move_m",
                     "sensor_range_m", "cost_per_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"frontier config {name} must be a number >= 0, got {v!r}")
        if not self.view_max_m > self.view_min_m:
            raise ValueError("frontier config view_max_m must exceed view_min_m")
        if self.gain_rays < 8 or self.candidates_per_frontier < 1:
            raise ValueError("frontier config gain_rays >= 8 and candidates_per_frontier >= 1")


@dataclass(frozen=True)
class Frontier:
    cells: np.ndarray  # (N, 2) int (row, col) of its frontier cells
    centroid: tuple[float, float]  # map frame, metres
    length_m: float  # number of cells times the resolution


@dataclass(frozen=True)
class Candidate:
    """The best view pose of one frontier, with what it promises and costs."""

    frontier: Frontier
    pose: Pose2D
    gain_m2: float  # unknown area the laser would see from there
    path_m: float  # grid path length from the robot
    score: float  # gain_m2 - cost_per_m * path_m


def free_mask(grid: OccupancyGrid) -> np.ndarray:
    """Known-free cells (0 <= value < the occupied threshold)."""
    d = grid.data
    return (d >= 0) & (d < OCCUPIED_THRESHOLD)


def mark_swept_free(grid: OccupancyGrid, poses: list[Pose2D],
                    params: RobotParams = DEFAULT_PARAMS) -> OccupancyGrid:
    """A copy of ``grid`` with the unknown cells under the footprint at ``poses`` marked free.

    The laser (ahead of base_link, 270 deg) never sees the cells under and behind the chassis,
    so a map built from scans alone leaves the robot standing in unknown space, where no plan
    can start; where the robot has stood is free. Occupied cells stay as they are."""
    out = grid.copy()
    if not poses:
        return out
    local = sample_footprint_points(params, grid.resolution / 2.0)
    xy = np.concatenate([p.transform_points(local) for p in poses])
    col, row = grid.world_to_cell(xy[:, 0], xy[:, 1])
    inside = grid.in_bounds(col, row)
    col, row = col[inside], row[inside]
    unknown = out.data[row, col] == UNKNOWN
    out.data[row[unknown], col[unknown]] = FREE
    return out


def frontier_mask(grid: OccupancyGrid) -> np.ndarray:
    """Known-free cells with an unknown 4-neighbour (the grid's edge counts as unknown)."""
    unknown = np.pad(grid.data == UNKNOWN, 1, constant_values=True)
    near = unknown[:-2, 1:-1] | unknown[2:, 1:-1] | unknown[1:-1, :-2] | unknown[1:-1, 2:]
    return free_mask(grid) & near


def find_frontiers(grid: OccupancyGrid, config: FrontierConfig | None = None) -> list[Frontier]:
    """The frontiers of ``grid`` (8-connected clusters of frontier cells) at least
    ``min_frontier_m`` long, longest first."""
    c = config or FrontierConfig()
    labels, n = ndimage.label(frontier_mask(grid), structure=np.ones((3, 3), dtype=int))
    if n == 0:
        return []
    out = []
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols]
    order = np.argsort(lab, kind="stable")
    rows, cols, lab = rows[order], cols[order], lab[order]
    bounds = np.searchsorted(lab, np.arange(1, n + 2))
    for k in range(n):
        r, cc = rows[bounds[k]:bounds[k + 1]], cols[bounds[k]:bounds[k + 1]]
        length = len(r) * grid.resolution
        if length < c.min_frontier_m:
            continue
        x, y = grid.cell_to_world(cc.astype(float), r.astype(float))
        out.append(Frontier(np.column_stack([r, cc]), (float(np.mean(x)), float(np.mean(y))), length))
    out.sort(key=lambda f: -f.length_m)
    return out


def travel_cost(grid: OccupancyGrid, start: Pose2D, config: FrontierConfig | None = None) -> np.ndarray:
    """Grid path length (m) from ``start`` to every cell through known-free cells at least
    ``clearance_m`` from occupied and unknown ones (inf: unreachable). The cells within
    ``clearance_m`` of the start that are free count as passable, so a robot standing close to
    something can still leave."""
    c = config or FrontierConfig()
    res = grid.resolution
    free = free_mask(grid)
    dist = ndimage.distance_transform_edt(np.pad(free, 1, constant_values=False))[1:-1, 1:-1] * res
    passable = free & (dist >= c.clearance_m)
    col, row = grid.world_to_cell(start.x, start.y)
    col, row = int(col), int(row)
    if not (0 <= row < grid.height and 0 <= col < grid.width):
        return np.full(grid.data.shape, np.inf)
    rr, cc = np.ogrid[:grid.height, :grid.width]
    near = (rr - row) ** 2 + (cc - col) ** 2 <= (c.clearance_m / res + 1.0) ** 2
    passable |= near & free
    passable[row, col] = True
    cost = np.where(passable, 1.0, np.inf)
    return dijkstra(cost, row, col, res)


@njit(cache=True)
def _visible_unknown(data: np.ndarray, row: int, col: int, rays: int, max_cells: float,
                     occ: int) -> int:  # pragma: no cover
    """Unknown cells seen from (row, col) by ``rays`` rays of ``max_cells`` cells, each stopped
    at the first occupied cell (unknown ones are taken as see-through: an optimistic gain)."""
    h, w = data.shape
    seen = np.zeros((h, w), np.bool_)
    count = 0
    for k in range(rays):
        a = 2.0 * math.pi * k / rays
        dx, dy = math.cos(a), math.sin(a)
        n = int(max_cells * 2.0)
        for s in range(1, n + 1):
            t = 0.5 * s
            c = int(math.floor(col + 0.5 + t * dx))  # noqa: RUF046 (numba typing)
            r = int(math.floor(row + 0.5 + t * dy))  # noqa: RUF046 (numba typing)
            if r < 0 or r >= h or c < 0 or c >= w:
                break
            v = data[r, c]
            if v >= occ:
                break
            if v < 0 and not seen[r, c]:
                seen[r, c] = True
                count += 1
    return count


@njit(cache=True)
def _line_clear(data: np.ndarray, r0: int, c0: int, r1: int, c1: int, occ: int) -> bool:  # pragma: no cover
    """No occupied or unknown cell strictly between the two cells (sampled every half cell)."""
    n = int(2 * max(abs(r1 - r0), abs(c1 - c0))) + 1
    for s in range(1, n):
        t = s / n
        r = int(math.floor(r0 + 0.5 + (r1 - r0) * t))  # noqa: RUF046 (numba typing)
        c = int(math.floor(c0 + 0.5 + (c1 - c0) * t))  # noqa: RUF046 (numba typing)
        if (r == r1 and c == c1) or (r == r0 and c == c0):
            continue
        v = data[r, c]
        if v >= occ or v < 0:
            return False
    return True


def information_gain(grid: OccupancyGrid, x: float, y: float, config: FrontierConfig | None = None) -> float:
    """Unknown area (m^2) the laser would see from (x, y), turning round there (see ``_visible_unknown``)."""
    c = config or FrontierConfig()
    col, row = grid.world_to_cell(x, y)
    if not (0 <= row < grid.height and 0 <= col < grid.width):
        return 0.0
    n = _visible_unknown(grid.data, int(row), int(col), c.gain_rays, c.sensor_range_m / grid.resolution,
                         OCCUPIED_THRESHOLD)
    return n * grid.resolution**2


def footprint_checker(grid: OccupancyGrid, params: RobotParams = DEFAULT_PARAMS,
                      config: FrontierConfig | None = None) -> FootprintChecker:
    """The real footprint grown by ``footprint_margin_m``, unknown cells lethal."""
    c = config or FrontierConfig()
    return FootprintChecker.from_grid(grid, params, OCCUPIED_THRESHOLD, unknown_is_lethal=True,
                                      margin_m=c.footprint_margin_m)


def advance_pose(grid: OccupancyGrid, robot: Pose2D, params: RobotParams = DEFAULT_PARAMS,
                 steps_m: tuple[float, ...] = (1.0, 0.7, 0.5, 0.3),
                 checker: FootprintChecker | None = None) -> Pose2D | None:
    """The farthest pose straight ahead (same heading) whose footprint lies in known free space,
    or None. At the start of exploration the map is one scan: free only where several beams
    passed (about 1.5 m round the laser), too little for any view pose; a short straight move
    into what the laser shows gives the mapper its next scans."""
    checker = checker or FootprintChecker.from_grid(grid, params, OCCUPIED_THRESHOLD, unknown_is_lethal=True)
    for d in steps_m:
        x = robot.x + d * math.cos(robot.yaw)
        y = robot.y + d * math.sin(robot.yaw)
        if not checker.collides(x, y, robot.yaw):
            return Pose2D(x, y, robot.yaw)
    return None


def view_candidates(grid: OccupancyGrid, robot: Pose2D, frontiers: list[Frontier], *,
                    params: RobotParams = DEFAULT_PARAMS, config: FrontierConfig | None = None,
                    excluded: list[tuple[float, float, float]] | None = None,
                    cost: np.ndarray | None = None,
                    checker: FootprintChecker | None = None) -> list[Candidate]:
    """One candidate per frontier that has a reachable view pose (best score first).

    ``excluded``: (x, y, radius) discs no view pose may lie in (goals that failed before).
    ``cost``/``checker``: reuse ``travel_cost`` / ``footprint_checker`` of this grid and pose."""
    c = config or FrontierConfig()
    if not frontiers:
        return []
    res = grid.resolution
    cost = travel_cost(grid, robot, c) if cost is None else cost
    checker = checker or footprint_checker(grid, params, c)
    # every cell's nearest frontier cell (of the frontiers kept) and the distance to it
    fmask = np.zeros(grid.data.shape, dtype=bool)
    owner = np.full(grid.data.shape, -1, dtype=np.int64)
    for k, f in enumerate(frontiers):
        fmask[f.cells[:, 0], f.cells[:, 1]] = True
        owner[f.cells[:, 0], f.cells[:, 1]] = k
    fdist, (ir, ic) = ndimage.distance_transform_edt(~fmask, return_indices=True)
    fdist = fdist * res
    ok = np.isfinite(cost) & (fdist >= c.view_min_m) & (fdist <= c.view_max_m)
    rc, rr0 = grid.world_to_cell(robot.x, robot.y)
    rr_, cc_ = np.ogrid[:grid.height, :grid.width]
    ok &= (rr_ - int(rr0)) ** 2 + (cc_ - int(rc)) ** 2 >= (c.min_move_m / res) ** 2
    if excluded:
        rr, cc = np.nonzero(ok)
        wx, wy = grid.cell_to_world(cc.astype(float), rr.astype(float))
        keep = np.ones(len(rr), dtype=bool)
        for ex, ey, er in excluded:
            keep &= np.hypot(wx - ex, wy - ey) > er
        ok[rr[~keep], cc[~keep]] = False
    rows, cols = np.nonzero(ok)
    if len(rows) == 0:
        return []
    who = owner[ir[rows, cols], ic[rows, cols]]
    out: list[Candidate] = []
    for k, f in enumerate(frontiers):
        sel = np.nonzero(who == k)[0]
        if len(sel) == 0:
            continue
        sel = sel[np.argsort(cost[rows[sel], cols[sel]], kind="stable")]
        tried: list[tuple[int, int]] = []  # cells tried: the next one is candidate_spacing_m away
        space2 = (c.candidate_spacing_m / res) ** 2
        for i in sel:
            if len(tried) >= c.candidates_per_frontier:
                break
            r, cc0 = int(rows[i]), int(cols[i])
            if any((r - tr) ** 2 + (cc0 - tc) ** 2 < space2 for tr, tc in tried):
                continue
            fr, fc = int(ir[r, cc0]), int(ic[r, cc0])
            if not _line_clear(grid.data, r, cc0, fr, fc, OCCUPIED_THRESHOLD):
                continue
            tried.append((r, cc0))
            x, y = grid.cell_to_world(float(cc0), float(r))
            fx, fy = grid.cell_to_world(float(fc), float(fr))
            face = math.atan2(float(fy) - float(y), float(fx) - float(x))
            pose = None
            for dyaw in c.yaw_tries_deg:
                yaw = face + math.radians(dyaw)
                if not checker.collides(float(x), float(y), yaw):
                    pose = Pose2D(float(x), float(y), math.atan2(math.sin(yaw), math.cos(yaw)))
                    break
            if pose is None:
                continue
            gain = information_gain(grid, pose.x, pose.y, c)
            if gain < c.min_gain_m2:
                continue
            path = float(cost[r, cc0])
            out.append(Candidate(f, pose, gain, path, gain - c.cost_per_m * path))
            break
    out.sort(key=lambda cand: -cand.score)
    return out
