"""The thesis' baseline: navfn, a grid planner that treats the forklift as a circle.

As in ROS move_base / Nav2 NavFn: obstacles are inflated by the robot radius (cells closer than
``robot_radius_m`` to a lethal cell are impassable), beyond that a decaying inflation cost keeps
the path away from walls, and a shortest path for a *point* is searched on the 8-connected grid
(A*; Dijkstra with ``use_astar=False``). Orientation is not planned: each pose faces the next one
and the goal heading is just set at the end (an in-place turn, direction 0, as navfn leaves it to
the controller).

Why keep a planner that cannot work for this robot: it is the baseline of the thesis (5.2.3,
6.2.1). The radius is Nav2's for a polygon footprint: cells nearer an obstacle than the
footprint's inscribed radius are lethal (Nav2's INSCRIBED_INFLATED_OBSTACLE, which navfn treats
as an obstacle), and the inflation cost decays from there. For the forklift's outline rectangle
that is half the chassis width, 0.31 m: the plan fits the circle through a 90 cm door, and the
real footprint, 0.85 m behind and 0.70 m ahead of base_link, swings into the door frame. The
safe radius, the farthest footprint point (0.91 m, ``robot_radius_m=circumscribed_radius()``),
closes the door and the corridor lanes instead: the thesis had to shrink its inflation "so a path
could even be found" (6.2.1). Both failures are real and the tests show them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from scipy import ndimage

from robot.geometry import Pose2D, wrap_angle
from robot.nav.path import FORWARD, PIVOT, Path
from robot.nav.planners.base import (
    GOAL_IN_COLLISION,
    NO_PATH,
    OK,
    START_IN_COLLISION,
    TIMEOUT,
    PlanningMap,
    PlanResult,
    check_request,
    default_clock,
    register,
)
from robot.nav.planners.gridsearch import astar
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class NavfnConfig:
    robot_radius_m: float | None = None  # None: Nav2's inscribed radius of the outline (0.31 m)
    inflation_radius_m: float = 0.55  # extra band beyond the robot radius with decaying cost
    cost_scaling_factor: float = 3.0  # Nav2 inflation: 252 * exp(-k * (d - r))
    neutral_cost: float = 50.0  # Nav2 navfn: cost of a free cell
    cost_factor: float = 0.8  # weight of the inflation cost
    use_astar: bool = True
    pivot_step_rad: float = math.radians(5.0)  # sampling of the in-place turns at start and goal
    max_expansions: int = 20_000_000


_compiled = False


def outline_inscribed_radius(params: RobotParams = DEFAULT_PARAMS) -> float:
    """The largest circle about base_link inside the footprint's outline rectangle (chassis and
    tines together, as an operator gives Nav2 the forklift's footprint)."""
    x0 = min(params.chassis_x_m[0], params.tine_x_m[0])
    x1 = max(params.chassis_x_m[1], params.tine_x_m[1])
    y0, y1 = params.chassis_y_m
    return float(min(-x0, x1, -y0, y1))


def _compile_search() -> None:
    """Run the numba A* once on a 2x2 grid so its compile time never counts against a plan's budget."""
    global _compiled
    if not _compiled:
        astar(np.ones((2, 2)), 0, 0, 1, 1, 1.0, 1.0, 10)
        _compiled = True


@register("navfn")
class NavfnPlanner:
    name = "navfn"

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, **config: Any) -> None:
        known = {f.name for f in fields(NavfnConfig)}
        bad = set(config) - known
        if bad:
            raise ValueError(f"unknown navfn option(s) {sorted(bad)}; known: {sorted(known)}")
        self.params = params
        self.config = replace(NavfnConfig(), **config)
        r = self.config.robot_radius_m
        self.robot_radius_m = outline_inscribed_radius(params) if r is None else float(r)
        if self.robot_radius_m < 0 or self.config.inflation_radius_m < 0:
            raise ValueError("robot_radius_m and inflation_radius_m must be >= 0")
        self._cache_key: tuple | None = None
        self._cell_cost: np.ndarray | None = None

    def cell_costs(self, pmap: PlanningMap) -> np.ndarray:
        """Per-metre traversal cost of each cell (inf inside the inflated robot radius)."""
        key = pmap.fingerprint()
        if key != self._cache_key or self._cell_cost is None:
            cfg = self.config
            if pmap.lethal.any():
                d = ndimage.distance_transform_edt(~pmap.lethal) * pmap.resolution
            else:
                d = np.full(pmap.lethal.shape, np.inf)
            beyond = np.maximum(d - self.robot_radius_m, 0.0)
            infl = np.where(d <= self.robot_radius_m + cfg.inflation_radius_m,
                            252.0 * np.exp(-cfg.cost_scaling_factor * beyond), 0.0)
            cost = cfg.neutral_cost + cfg.cost_factor * infl
            cost[d <= self.robot_radius_m] = np.inf
            self._cell_cost = np.ascontiguousarray(cost)
            self._cache_key = key
        return self._cell_cost

    def plan(self, start: Pose2D, goal: Pose2D, world: Any, *, time_budget_s: float = 1.0,
             docking: bool = False, start_steering_rad: float = 0.0,
             clock: Callable[[], float] | None = None) -> PlanResult:
        check_request(start, goal, time_budget_s)
        _compile_search()  # once per process, before the clock starts: compiling is not planning
        clock = clock or default_clock()
        t0 = clock()
        pmap = PlanningMap.from_any(world)
        cost = self.cell_costs(pmap)
        h, w = cost.shape

        def fail(reason: str, exp: int = 0) -> PlanResult:
            return PlanResult(None, reason, {"expansions": float(exp), "time_s": clock() - t0})

        sr, sc = pmap.world_to_cell(start.x, start.y)
        gr, gc = pmap.world_to_cell(goal.x, goal.y)
        if not (0 <= sr < h and 0 <= sc < w) or not math.isfinite(cost[sr, sc]):
            return fail(START_IN_COLLISION)
        if not (0 <= gr < h and 0 <= gc < w) or not math.isfinite(cost[gr, gc]):
            return fail(GOAL_IN_COLLISION)
        min_cost = self.config.neutral_cost if self.config.use_astar else 0.0
        cells, exp = astar(cost, sr, sc, gr, gc, pmap.resolution, min_cost, self.config.max_expansions)
        if clock() - t0 > time_budget_s:
            return fail(TIMEOUT, exp)
        if len(cells) == 0:
            return fail(TIMEOUT if exp >= self.config.max_expansions else NO_PATH, exp)
        xs, ys = pmap.cell_to_world(cells[:, 0], cells[:, 1])
        pts = np.column_stack([xs, ys])
        pts[0] = (start.x, start.y)
        pts[-1] = (goal.x, goal.y)
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        d = np.diff(pts, axis=0)
        keep = np.concatenate([[True], np.hypot(d[:, 0], d[:, 1]) > 1e-9])
        pts = pts[keep]
        if len(pts) < 2:
            poses = self._pivot(start.x, start.y, start.yaw, goal.yaw)
        else:
            d = np.diff(pts, axis=0)
            heads = np.arctan2(d[:, 1], d[:, 0])
            rows = [self._pivot(start.x, start.y, start.yaw, heads[0])]
            drive = np.column_stack([pts[1:], heads, np.full(len(heads), FORWARD)])
            rows.append(drive)
            rows.append(self._pivot(goal.x, goal.y, heads[-1], goal.yaw)[1:])
            poses = np.vstack(rows)
        poses[0, 3] = poses[1, 3] if len(poses) > 1 else FORWARD
        path = Path(poses, planner=self.name, plan_time_s=clock() - t0,
                    info={"robot_radius_m": self.robot_radius_m})
        return PlanResult(path, OK, {"expansions": float(exp), "time_s": path.plan_time_s})

    def _pivot(self, x: float, y: float, yaw0: float, yaw1: float) -> np.ndarray:
        """Rows of an in-place turn from yaw0 to yaw1 (first row is the pose at yaw0)."""
        dy = wrap_angle(yaw1 - yaw0)
        n = max(1, math.ceil(abs(dy) / self.config.pivot_step_rad))
        yaws = yaw0 + dy * np.linspace(0.0, 1.0, n + 1)
        rows = np.column_stack([np.full(n + 1, x), np.full(n + 1, y), yaws, np.full(n + 1, PIVOT)])
        if abs(dy) < 1e-9:
            rows = rows[:1]
        rows[:, 2] = [wrap_angle(a) for a in rows[:, 2]]
        return rows
