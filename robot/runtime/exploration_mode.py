"""The robot stack's exploration mode: the explorer's decisions turned into navigation goals.

Exploration runs inside mapping mode (``robot.runtime.mapping_mode``): the map being built
localizes the robot, and every goal is planned on the map built so far, unknown cells lethal for
the whole footprint. ``ExplorationSession.step`` is called once per control cycle with what the
stack knows (the growing grid and its version, the pose, the navigation state) and answers with
what the stack should do: start a goal, cancel the current one, or nothing. Why each rule:

- A goal is decided on a grid refreshed *after* the previous goal ended (its ``grid_version``
  moved on), so the scans taken at the view pose are in the map the next choice is made on.
- While driving, the current goal is re-checked on each new grid (at most every ``RECHECK_S``):
  once what it promised to see has been seen on the way, it is cancelled and the next chosen.
- A goal the navigator aborts (no plan through the known free space, blocked, stuck) counts as
  a failure for the explorer, which blacklists it (``robot.nav.explorer``).
- View poses are reached loosely (``GOAL_XY_TOL_M``, ``GOAL_YAW_TOL_RAD``): the point is to look,
  and a fine-positioning manoeuvre there would only cost time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, UNKNOWN, OccupancyGrid
from robot.nav.explorer import STOPPED, Explorer, ExplorerConfig
from robot.nav.frontiers import mark_swept_free
from robot.navstate import ACTIVE
from robot.params import DEFAULT_PARAMS, RobotParams

GOAL_XY_TOL_M = 0.25
GOAL_YAW_TOL_RAD = 0.35
RECHECK_S = 2.0


def no_return_free(grid: OccupancyGrid, records: list[Any], poses: list[Pose2D]) -> OccupancyGrid:
    """A copy of ``grid`` with the unknown cells a beam without a return passed marked free.

    The map being built (``robot.slam.live``) marks nothing along a beam that returned nothing:
    without a wall within the laser's range there is no hit to anchor it. Down a corridor longer
    than that range (the institute floor's 13 m, the 8 m laser) the first scans leave a wedge of
    unknown straight ahead, just where exploring goes. A no-return means nothing within range
    along the beam (GMapping's maxUrange < maxRange rule, the costmap's ``clear_on_no_return``):
    free for planning where the map says nothing else. Occupied and free cells stay as they are.
    ``records``/``poses``: the map's nodes (``ScanRecord`` with its ranges, and its pose)."""
    from robot.slam.occupancy import cast_rays

    out = grid.copy()
    if not records:
        return out
    canvas = np.zeros(grid.data.shape, dtype=np.float32)
    origin = (grid.origin.x, grid.origin.y)
    for rec, pose in zip(records, poses, strict=False):
        r = np.asarray(rec.ranges, dtype=float)
        miss = np.isfinite(r) & (r >= rec.range_max)
        if not miss.any():
            continue
        a = rec.angles()[miss]
        laser = pose.compose(rec.laser_pose)
        reach = rec.range_max
        ends = laser.transform_points(np.column_stack((reach * np.cos(a), reach * np.sin(a))))
        cast_rays(canvas, origin, grid.resolution, laser, ends, np.zeros(len(ends), dtype=np.bool_))
    passed = (canvas < 0.0) & (out.data == UNKNOWN)
    out.data[passed] = FREE
    return out


def planning_grid(mapper: Any, robot: Pose2D, params: RobotParams = DEFAULT_PARAMS) -> OccupancyGrid | None:
    """The map being built as exploration and navigation in mapping mode plan on it: the
    ``LiveMapper``'s grid, free along beams without a return (``no_return_free``) and under the
    footprint wherever the robot has stood (``robot.nav.frontiers.mark_swept_free``)."""
    grid = mapper.grid()
    if grid is None:
        return None
    poses = list(mapper.slam.poses)
    grid = no_return_free(grid, mapper.records(), poses)
    return mark_swept_free(grid, [*poses, robot], params)


@dataclass(frozen=True)
class Action:
    kind: str  # "goal" | "cancel"
    goal: Pose2D | None = None


class ExplorationSession:
    def __init__(self, command_id: int, now: float, time_limit_s: float | None = None,
                 params: RobotParams = DEFAULT_PARAMS, config: ExplorerConfig | None = None) -> None:
        cfg = config or ExplorerConfig()
        if time_limit_s is not None:
            cfg = ExplorerConfig(cfg.frontier, float(time_limit_s), cfg.max_failures, cfg.blacklist_radius_m,
                                 cfg.retarget_gain_m2)
        self.explorer = Explorer(now, cfg, params)
        self.command_id = command_id
        self._goal_active = False  # a goal of ours is with the navigator
        self._wait_version = -1  # decide only on a grid newer than this
        self._checked_at = now
        self._checked_version = -1
        self.last_decision = ""
        # every goal: [start time, goal, why chosen, how it ended ("" while driving), reason]
        self.history: list[list] = []

    @property
    def active(self) -> bool:
        return not self.explorer.outcome

    @property
    def outcome(self) -> str:
        return self.explorer.outcome

    @property
    def reason(self) -> str:
        return self.explorer.reason or self.last_decision

    def goal_refused(self, why: str) -> None:
        """The stack could not start the goal this session asked for."""
        self._goal_active = True
        self.goal_ended("aborted", why, -1)

    def goal_ended(self, state: str, reason: str, grid_version: int) -> None:
        if not self._goal_active:
            return
        self._goal_active = False
        self.explorer.goal_done(state == "succeeded", reason)
        self._wait_version = grid_version
        if self.history:
            self.history[-1][3:] = [state, reason]

    def step(self, now: float, grid_version: int, pose: Pose2D, nav_state: str, nav_reason: str,
             grid: Callable[[], OccupancyGrid | None]) -> Action | None:
        """One cycle. ``grid_version`` counts the map's refreshes; ``grid()`` builds the grid to
        decide on (``planning_grid``), called only when a decision or a check is due."""
        if not self.active:
            return None
        if self._goal_active and nav_state not in ACTIVE:
            self.goal_ended(nav_state, nav_reason, grid_version)
        if self.explorer.check_time(now):
            cancel, self._goal_active = self._goal_active, False
            return Action("cancel") if cancel else None
        if self._goal_active:  # driving: has what the goal promised been seen on the way?
            if grid_version != self._checked_version and now - self._checked_at >= RECHECK_S:
                self._checked_at, self._checked_version = now, grid_version
                g = grid()
                if g is not None and not self.explorer.still_worth_it(g):
                    self._goal_active = False
                    self.explorer.goal_done(True)
                    if self.history:
                        self.history[-1][3:] = ["seen", "seen on the way"]
                    self._wait_version = grid_version - 1  # decide at once on this grid
                    return Action("cancel")
            return None
        if nav_state in ACTIVE:  # someone else's navigation: not ours to interrupt
            return None
        if grid_version <= self._wait_version:
            return None
        g = grid()
        if g is None:
            return None
        decision = self.explorer.decide(g, pose, now)
        if decision.goal is None:
            return None
        self.last_decision = decision.reason
        self.history.append([now, decision.goal, decision.reason, "", ""])
        self._goal_active = True
        self._checked_at, self._checked_version = now, grid_version
        return Action("goal", decision.goal)

    def stop(self) -> bool:
        """Stop exploring; True when a goal of ours was still with the navigator (cancel it)."""
        had = self._goal_active
        self._goal_active = False
        if self.active:
            self.explorer.stop()
        return had and self.explorer.outcome == STOPPED
