"""The exploration loop's decisions: which view pose next, when a goal is given up, when to stop.

``Explorer`` is pure (time passed in, no IO): the stack asks ``decide`` whenever the navigator
is free (and now and then while it drives, so a goal whose frontier got seen on the way is
dropped early) and reports each goal's end with ``goal_done``. Outcomes:

- ``complete``: no frontier left with a reachable view pose (every remaining one is too short,
  unreachable for the footprint, or blacklisted);
- ``time_limit``: the time limit ran out (checked at every decision);
- ``stuck``: ``max_failures`` goals in a row failed (no plan, blocked, aborted).

A goal that failed blacklists a disc of ``blacklist_radius_m`` around it, so the next decision
takes another view pose or another frontier instead of trying the same one again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.nav.frontiers import (
    Candidate,
    FrontierConfig,
    advance_pose,
    find_frontiers,
    free_mask,
    information_gain,
    mark_swept_free,
    view_candidates,
)
from robot.params import DEFAULT_PARAMS, RobotParams

COMPLETE, TIME_LIMIT, STUCK, STOPPED = "complete", "time_limit", "stuck", "stopped"


@dataclass(frozen=True)
class ExplorerConfig:
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    time_limit_s: float | None = None  # None: explore until no frontier is left
    max_failures: int = 6  # goals in a row that failed: stuck
    blacklist_radius_m: float = 0.6
    retarget_gain_m2: float = 0.3  # while driving: a goal whose gain fell below this is dropped
    max_advances: int = 8  # straight moves ahead while no view pose exists yet (the first scans)...
    advance_below_m2: float = 25.0  # ...and the map's free area is smaller than this


@dataclass(frozen=True)
class Decision:
    goal: Pose2D | None  # the next view pose (None: nothing to do now)
    outcome: str = ""  # "" while exploring | complete | time_limit | stuck
    reason: str = ""
    candidate: Candidate | None = None


def mark_free_under(grid: OccupancyGrid, robot: Pose2D, params: RobotParams) -> OccupancyGrid:
    return mark_swept_free(grid, [robot], params)


class Explorer:
    def __init__(self, now: float, config: ExplorerConfig | None = None,
                 params: RobotParams = DEFAULT_PARAMS) -> None:
        self.config = config or ExplorerConfig()
        self.params = params
        self.started = now
        self.failures = 0
        self.goals = 0
        self.blacklist: list[tuple[float, float, float]] = []
        self.outcome = ""
        self.reason = ""
        self.goal: Pose2D | None = None
        self.advances = 0  # straight moves ahead taken before the first view pose
        self.found_view = False  # a view pose has been chosen once

    def _end(self, outcome: str, reason: str) -> Decision:
        self.outcome, self.reason, self.goal = outcome, reason, None
        return Decision(None, outcome, reason)

    def time_up(self, now: float) -> bool:
        t = self.config.time_limit_s
        return t is not None and now - self.started >= t

    def check_time(self, now: float) -> bool:
        """End exploration with ``time_limit`` when the time is up; True if it ended now."""
        if self.outcome or not self.time_up(now):
            return False
        self._end(TIME_LIMIT, f"time limit {self.config.time_limit_s:g} s reached after {self.goals} goals")
        return True

    def decide(self, grid: OccupancyGrid, robot: Pose2D, now: float) -> Decision:
        """The next view pose on ``grid`` from ``robot``, or the outcome that ends exploration."""
        self.check_time(now)
        if self.outcome:
            return Decision(None, self.outcome, self.reason)
        frontiers = find_frontiers(grid, self.config.frontier)
        cands = view_candidates(grid, robot, frontiers, params=self.params, config=self.config.frontier,
                                excluded=self.blacklist)
        if (not cands and not self.found_view and self.advances < self.config.max_advances
                and np.count_nonzero(free_mask(grid)) * grid.resolution**2 < self.config.advance_below_m2):
            ahead = advance_pose(mark_free_under(grid, robot, self.params), robot, self.params)
            if ahead is not None:
                self.advances += 1
                self.goal = ahead
                self.goals += 1
                return Decision(ahead, "", f"no view pose yet: {robot.distance_to(ahead):.1f} m ahead "
                                f"into what the laser shows (move {self.advances})")
        if not cands:
            return self._end(COMPLETE, f"no reachable frontier left ({len(frontiers)} frontiers, "
                             f"{len(self.blacklist)} goals given up) after {self.goals} goals")
        best = cands[0]
        self.found_view = True
        self.goal = best.pose
        self.goals += 1
        return Decision(best.pose, "", f"frontier {best.frontier.length_m:.1f} m, gain "
                        f"{best.gain_m2:.1f} m2, path {best.path_m:.1f} m", best)

    def still_worth_it(self, grid: OccupancyGrid) -> bool:
        """While driving to the current goal: does it still promise something to see?"""
        if self.goal is None:
            return False
        gain = information_gain(grid, self.goal.x, self.goal.y, self.config.frontier)
        return gain >= self.config.retarget_gain_m2

    def goal_done(self, succeeded: bool, reason: str = "") -> None:
        """The navigator ended the current goal (``succeeded`` or not, and why)."""
        goal, self.goal = self.goal, None
        if succeeded:
            self.failures = 0
            return
        self.failures += 1
        if goal is not None:
            self.blacklist.append((goal.x, goal.y, self.config.blacklist_radius_m))
        if self.failures >= self.config.max_failures:
            self._end(STUCK, f"{self.failures} goals in a row failed (last: {reason or 'unknown'})")

    def stop(self) -> None:
        if not self.outcome:
            self._end(STOPPED, "stopped by the operator")
