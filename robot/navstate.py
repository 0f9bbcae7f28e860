"""The navigation vocabulary, defined once: the navigator's states and the reasons it aborts.

States travel as ``RobotState.nav_state`` and reasons as the prefix of ``nav_reason`` ("<reason>:
<details>"). Both are ``StrEnum``: a member equals, formats and serialises (JSON) as its word, so the
navigator, the robot stack, the server, the VDA 5050 vehicle and the console read the same words.
"""

from __future__ import annotations

from enum import StrEnum


class NavState(StrEnum):
    IDLE = "idle"  # no goal yet
    PLANNING = "planning"
    FOLLOWING = "following"
    RECOVERING = "recovering"
    PAUSED = "paused"
    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"


ACTIVE = frozenset({NavState.PLANNING, NavState.FOLLOWING, NavState.RECOVERING, NavState.PAUSED})
"""A goal is being worked on (the robot may move; a global path is meaningful)."""
RESULTS = frozenset({NavState.SUCCEEDED, NavState.ABORTED, NavState.CANCELED})
"""A goal's outcome, reported until the next goal."""
TERMINAL = RESULTS | {NavState.IDLE}
"""Nothing to work on."""


class AbortReason(StrEnum):
    """Why the navigator gave a goal up: the prefix of ``nav_reason`` (details follow after ": ")."""

    NO_PLAN = "no plan"
    STUCK = "stuck"
    LOCALIZATION_LOST = "localization lost"
    COLLISION_RISK = "collision risk"
    TOLERANCE_NOT_MET = "goal tolerance not met"
