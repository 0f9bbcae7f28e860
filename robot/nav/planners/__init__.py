"""Global planners behind one interface, chosen by name: ``make_planner("navfn" | "lattice")``."""

from robot.nav.planners.base import (
    GOAL_IN_COLLISION,
    NO_PATH,
    OK,
    START_IN_COLLISION,
    TIMEOUT,
    GlobalPlanner,
    PlanningMap,
    PlanResult,
    available_planners,
    make_planner,
)

__all__ = [
    "GOAL_IN_COLLISION", "NO_PATH", "OK", "START_IN_COLLISION", "TIMEOUT", "GlobalPlanner", "PlanResult",
    "PlanningMap", "available_planners", "make_planner",
]
