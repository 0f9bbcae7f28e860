"""The global planner interface, its result type, the map it plans on, and the registry by name.

A navigator asks ``make_planner("lattice")`` (or ``"navfn"``) for a planner and calls
``plan(start, goal, world, time_budget_s=..., docking=...)``. ``world`` may be an
``OccupancyGrid``, a costmap (anything with ``lethal_mask()``, ``resolution`` and ``origin``, as
``robot.nav.costmap.Costmap``), a ``FootprintChecker`` or a ``PlanningMap``. Planning never
raises for an infeasible problem: it returns a ``PlanResult`` with ``path=None`` and a reason.
Bad arguments (non-finite poses, a non-positive budget, an unknown planner) raise ValueError.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.nav.collision import FootprintChecker, lethal_from_grid
from robot.nav.path import Path
from robot.params import DEFAULT_PARAMS, RobotParams

OK = "ok"
TIMEOUT = "timeout"
START_IN_COLLISION = "start in collision"
GOAL_IN_COLLISION = "goal in collision"
NO_PATH = "no path"
REASONS = (OK, TIMEOUT, START_IN_COLLISION, GOAL_IN_COLLISION, NO_PATH)


@dataclass
class PlanResult:
    """``path`` is None on failure; ``reason`` is one of ``REASONS``; ``stats`` has at least
    ``expansions`` and ``time_s`` (wall time of the call, from the injected clock)."""

    path: Path | None
    reason: str
    stats: dict[str, float] = field(default_factory=dict)
    detail: str = ""  # a human-readable explanation of a failure, when there is more to say

    @property
    def ok(self) -> bool:
        return self.path is not None


@dataclass
class PlanningMap:
    """What a planner plans on: a lethal grid in the map frame (row 0 at the origin)."""

    lethal: np.ndarray  # (H, W) bool
    resolution: float
    origin: Pose2D = field(default_factory=Pose2D)

    def __post_init__(self) -> None:
        self.lethal = np.asarray(self.lethal)
        if self.lethal.ndim != 2 or self.lethal.dtype != np.bool_:
            raise ValueError(f"lethal must be a 2-D bool array, got {self.lethal.dtype} {self.lethal.shape}")
        if not (self.resolution > 0):
            raise ValueError(f"resolution must be positive, got {self.resolution}")

    @classmethod
    def from_any(cls, world: Any) -> PlanningMap:
        if isinstance(world, PlanningMap):
            return world
        if isinstance(world, OccupancyGrid):
            return cls(lethal_from_grid(world), world.resolution, world.origin)
        if isinstance(world, FootprintChecker):
            return cls(world.lethal, world.resolution, world.origin)
        if hasattr(world, "lethal_mask") and hasattr(world, "resolution"):
            return cls(np.asarray(world.lethal_mask(), dtype=bool), float(world.resolution),
                       getattr(world, "origin", Pose2D()))
        raise ValueError(f"cannot plan on a {type(world).__name__}: give an OccupancyGrid, a costmap "
                         "with lethal_mask(), a FootprintChecker or a PlanningMap")

    def fingerprint(self) -> tuple:
        """Identity of the content, so planners can reuse per-map preprocessing safely."""
        digest = hashlib.blake2b(np.packbits(self.lethal).tobytes(), digest_size=16).hexdigest()
        return (self.lethal.shape, self.resolution, self.origin.as_tuple(), digest)

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a map-frame point (may be outside the grid)."""
        o = self.origin
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        dx, dy = x - o.x, y - o.y
        gx, gy = c * dx + s * dy, -s * dx + c * dy
        return math.floor(gy / self.resolution), math.floor(gx / self.resolution)

    def cell_to_world(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o = self.origin
        gx = (np.asarray(cols, dtype=float) + 0.5) * self.resolution
        gy = (np.asarray(rows, dtype=float) + 0.5) * self.resolution
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        return o.x + c * gx - s * gy, o.y + s * gx + c * gy


@runtime_checkable
class GlobalPlanner(Protocol):
    name: str

    def plan(self, start: Pose2D, goal: Pose2D, world: Any, *, time_budget_s: float = 1.0,
             docking: bool = False, start_steering_rad: float = 0.0,
             clock: Callable[[], float] | None = None) -> PlanResult: ...


def check_request(start: Pose2D, goal: Pose2D, time_budget_s: float) -> None:
    for name, p in (("start", start), ("goal", goal)):
        if not isinstance(p, Pose2D):
            raise ValueError(f"{name} must be a Pose2D, got {type(p).__name__}")
        if not all(math.isfinite(v) for v in p.as_tuple()):
            raise ValueError(f"{name} pose is not finite: {p}")
    if not (time_budget_s > 0 and math.isfinite(time_budget_s)):
        raise ValueError(f"time_budget_s must be positive and finite, got {time_budget_s}")


def default_clock() -> Callable[[], float]:
    return time.perf_counter


_REGISTRY: dict[str, Callable[..., GlobalPlanner]] = {}


def register(name: str) -> Callable[[type], type]:
    def deco(cls: type) -> type:
        _REGISTRY[name] = cls
        cls.name = name
        return cls
    return deco


def available_planners() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_planner(name: str, params: RobotParams = DEFAULT_PARAMS, **config: Any) -> GlobalPlanner:
    """A planner by name ("navfn", "lattice"); ``config`` overrides its config dataclass fields."""
    _load_builtin()
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](params=params, **config)


def _load_builtin() -> None:
    from robot.nav.planners import lattice, navfn  # noqa: F401  (registers them)
