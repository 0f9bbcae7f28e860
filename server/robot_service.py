"""Robot commands with the station's rules, for every way in (REST routes, the 3-D view).

The rules live here, not in a route, so no front end can skip them: a pose must lie on the active
map, and the initial pose is not moved under a running mission. Refusals are domain exceptions
(``RobotCommandRefused`` and its kinds); each front end turns them into its own answer (the REST
routes into 409/422, the 3-D view into a status line).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from robot.geometry import Pose2D
from robot.runtime.interface import EStop, Reset, SetInitialPose
from server.supervisor import RobotUnavailable

if TYPE_CHECKING:
    from server.auth import Principal
    from server.station import Station


class RobotCommandRefused(Exception):
    """A robot command the station's rules refuse; ``str(exc)`` says why, for the operator."""


class NoActiveMap(RobotCommandRefused):
    """There is no active map to check a pose against."""


class OutsideMap(RobotCommandRefused):
    """A pose lies outside the active map."""


class MissionRunning(RobotCommandRefused):
    """The command would disturb the mission that is running."""


def require_in_map(station: Station, x: float, y: float, what: str) -> None:
    """Raise ``OutsideMap`` unless (x, y) lies on the active map (``NoActiveMap`` without one)."""
    active = station.maps.active()
    if active is None:
        raise NoActiveMap("no active map")
    grid = active[1].grid
    col, row = grid.world_to_cell(x, y)
    if not grid.in_bounds(col, row):
        w, h = grid.size_m
        raise OutsideMap(
            f"{what} ({x:.2f}, {y:.2f}) lies outside the active map "
            f"({w:.1f} m x {h:.1f} m from origin ({grid.origin.x:.2f}, {grid.origin.y:.2f}))"
        )


def require_no_mission(station: Station) -> None:
    """Raise ``MissionRunning`` while a mission is running or paused."""
    mid = station.missions.active_id
    if mid is not None:
        raise MissionRunning(f"mission {mid} is running: pause or cancel it first")


def set_initial_pose(
    station: Station,
    who: Principal,
    pose: Pose2D,
    covariance: list[list[float]] | None = None,
    via: str | None = None,
) -> None:
    """Give the localization a prior at ``pose`` (on the active map, no mission running), audited
    under ``who``; ``via`` names the front end in the audit detail (the REST API leaves it out)."""
    require_in_map(station, pose.x, pose.y, "initial pose")
    require_no_mission(station)
    if station.mapping.active:
        raise MissionRunning("mapping is active: the map being built localizes the robot")
    cov = None if covariance is None else np.asarray(covariance, dtype=float)
    station.supervisor.send(SetInitialPose(pose, cov))
    detail: dict[str, Any] = {"via": via} if via else {}
    detail.update(pose.as_dict())
    detail["covariance"] = covariance
    station.store.audit(who.name, who.role, "initial_pose", "robot", detail)


def press_estop(station: Station, who: Principal, via: str = "rest") -> bool:
    """E-stop: latched by the station first, then sent. Returns whether the robot process got it.

    The latch is what makes the e-stop win over a robot process that is down or restarting: the
    running mission fails and the queue holds at once, and a restarted process is e-stopped before
    it does anything else (``Station`` re-sends it), so a crash can never release an e-stop.
    """
    station.estop_latched = True
    station.missions.estop()
    delivered = True
    try:
        station.supervisor.send(EStop())
    except RobotUnavailable:
        delivered = False
    station.store.audit(who.name, who.role, "estop", "robot", {"via": via, "delivered": delivered})
    return delivered


def release_estop(station: Station, who: Principal) -> None:
    """Reset: release the e-stop and clear drive faults. Starts nothing (the queue stays held until
    an operator resumes it); raises ``RobotUnavailable`` while the robot process is down, and the
    latch then stays."""
    station.supervisor.send(Reset())
    station.estop_latched = False
    station.store.audit(who.name, who.role, "reset", "robot")
