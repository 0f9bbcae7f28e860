"""Short manoeuvres the navigator runs outside the global planner: back-up and fine positioning.

Both are paths in the ``robot.nav.path`` format, so the same controller drives them. Fine
positioning exploits what only this robot can do: a pivot about base_link leaves base_link where it
is, so a small position error is fixed exactly by pivot - straight - pivot (or a single straight
move when the error lies along the goal's heading), and the yaw by one more pivot. Every pose of
the manoeuvre (including the pivots' sweeps) is checked against the lethal grid with the real
footprint before it is used.
"""

from __future__ import annotations

import math

import numpy as np

from robot.geometry import Pose2D, wrap_angle, wrap_angles
from robot.nav.controllers.clearance import ObstacleField, outline_points
from robot.nav.path import FORWARD, PIVOT, REVERSE, Path
from robot.params import RobotParams


def straight_path(start: Pose2D, distance_m: float, spacing_m: float = 0.05) -> Path:
    """Drive straight along the start heading: positive forward, negative in reverse."""
    if not math.isfinite(distance_m) or abs(distance_m) < 1e-6:
        raise ValueError(f"straight distance must be finite and non-zero, got {distance_m}")
    n = max(2, math.ceil(abs(distance_m) / spacing_m) + 1)
    d = np.linspace(0.0, distance_m, n)
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    direction = FORWARD if distance_m > 0 else REVERSE
    poses = np.column_stack([start.x + d * c, start.y + d * s, np.full(n, start.yaw), np.full(n, direction)])
    return Path(poses, planner="straight")


def fine_positioning_path(pose: Pose2D, goal: Pose2D, along_tol_m: float = 0.01) -> Path:
    """The shortest pivot/straight manoeuvre from ``pose`` to ``goal`` (base_link exact).

    If the goal point lies (within ``along_tol_m``) on the line through base_link along the
    current heading, drive straight there; otherwise pivot to face it (or to face away and
    reverse, whichever needs less rotation), drive straight, and pivot to the goal's yaw.
    """
    dx, dy = goal.x - pose.x, goal.y - pose.y
    dist = math.hypot(dx, dy)
    rows: list[list[float]] = [[pose.x, pose.y, pose.yaw, FORWARD]]
    yaw = pose.yaw
    if dist > 1e-4:
        c, s = math.cos(yaw), math.sin(yaw)
        along, across = c * dx + s * dy, -s * dx + c * dy
        if abs(across) > along_tol_m:
            bearing = math.atan2(dy, dx)
            fwd_turn = wrap_angle(bearing - yaw)
            rev_turn = wrap_angle(bearing + math.pi - yaw)
            turn = fwd_turn if abs(fwd_turn) <= abs(rev_turn) else rev_turn
            _add_pivot(rows, pose.x, pose.y, yaw, turn)
            yaw = wrap_angle(yaw + turn)
            c, s = math.cos(yaw), math.sin(yaw)
            along = c * dx + s * dy
        direction = FORWARD if along > 0 else REVERSE
        n = max(2, math.ceil(dist / 0.02) + 1)
        for t in np.linspace(0.0, 1.0, n)[1:]:
            rows.append([pose.x + t * dx, pose.y + t * dy, yaw, direction])
    turn = wrap_angle(goal.yaw - yaw)
    if abs(turn) > 1e-4:
        _add_pivot(rows, goal.x, goal.y, yaw, turn)
    rows[-1][0], rows[-1][1] = goal.x, goal.y
    return Path(np.array(rows), planner="fine")


SIDESTEP_ANGLES_DEG = (45.0, 30.0, 20.0, 10.0)


def sidestep_path(pose: Pose2D, goal: Pose2D, angle_rad: float, gear: float) -> Path:
    """Fix a sideways error without turning across: pivot by a small angle, drive until the
    sideways error is gone, pivot back, drive the rest along the heading, pivot to the goal yaw.

    ``fine_positioning_path`` turns base_link to face the goal, up to 90 deg for a purely
    sideways error: a 1.55 m long forklift next to a wall cannot. Here the swing is
    ``angle_rad``; ``gear`` +1 drives the slanted leg forward, -1 backward (pivoting the other way).
    """
    if not (0.0 < angle_rad < math.pi / 2) or gear not in (1.0, -1.0):
        raise ValueError(f"sidestep needs 0 < angle < 90 deg and gear +-1, got {angle_rad}, {gear}")
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = goal.x - pose.x, goal.y - pose.y
    along, across = c * dx + s * dy, -s * dx + c * dy
    rows: list[list[float]] = [[pose.x, pose.y, pose.yaw, FORWARD]]
    beta = math.copysign(angle_rad, across) * gear  # forward: turn towards the side; reverse: away
    slant = across / math.sin(beta)
    _add_pivot(rows, pose.x, pose.y, pose.yaw, beta)
    yaw1 = pose.yaw + beta
    x1, y1 = pose.x + slant * math.cos(yaw1), pose.y + slant * math.sin(yaw1)
    _add_straight(rows, pose.x, pose.y, x1, y1, yaw1, FORWARD if slant > 0 else REVERSE)
    _add_pivot(rows, x1, y1, yaw1, -beta)
    rest = along - slant * math.cos(beta)
    if abs(rest) > 1e-4:
        _add_straight(rows, x1, y1, goal.x, goal.y, pose.yaw, FORWARD if rest > 0 else REVERSE)
    turn = wrap_angle(goal.yaw - pose.yaw)
    if abs(turn) > 1e-4:
        _add_pivot(rows, goal.x, goal.y, pose.yaw, turn)
    rows[-1][0], rows[-1][1] = goal.x, goal.y
    return Path(np.array(rows), planner="fine")


def fine_positioning_paths(pose: Pose2D, goal: Pose2D) -> list[Path]:
    """Candidate manoeuvres from ``pose`` to ``goal``, simplest first: pivot-straight-pivot, then
    sidesteps with ever smaller swings (for use next to walls), each in both gears."""
    paths = [fine_positioning_path(pose, goal)]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    across = -s * (goal.x - pose.x) + c * (goal.y - pose.y)
    if abs(across) > 1e-3:
        for deg in SIDESTEP_ANGLES_DEG:
            for gear in (1.0, -1.0):
                paths.append(sidestep_path(pose, goal, math.radians(deg), gear))
    return paths


def _add_straight(rows: list[list[float]], x0: float, y0: float, x1: float, y1: float, yaw: float,
                  direction: float, spacing_m: float = 0.02) -> None:
    n = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / spacing_m))
    for t in np.linspace(0.0, 1.0, n + 1)[1:]:
        rows.append([x0 + t * (x1 - x0), y0 + t * (y1 - y0), yaw, direction])


def _add_pivot(rows: list[list[float]], x: float, y: float, yaw: float, turn: float) -> None:
    n = max(1, math.ceil(abs(turn) / math.radians(10.0)))
    for k in range(1, n + 1):
        rows.append([x, y, wrap_angle(yaw + turn * k / n), PIVOT])


def path_clearance(path: Path, obstacles: object, params: RobotParams) -> np.ndarray | None:
    """Footprint clearance (m, capped) at every pose of the path, pivots swept every 2 deg.

    None when ``obstacles`` gives no lethal grid (nothing to collide with).
    """
    field = ObstacleField.from_any(obstacles)
    if field is None:
        return None
    p = path.poses
    dense = [p[:1, :3]]
    for i in range(1, len(p)):
        if p[i, 3] == PIVOT:
            turn = wrap_angle(p[i, 2] - p[i - 1, 2])
            n = max(1, math.ceil(abs(turn) / math.radians(2.0)))
            t = np.arange(1, n + 1) / n
            dense.append(np.column_stack([np.full(n, p[i, 0]), np.full(n, p[i, 1]), p[i - 1, 2] + t * turn]))
        else:
            dense.append(p[i:i + 1, :3])
    poses = np.vstack(dense)
    cx, cy = float(poses[:, 0].mean()), float(poses[:, 1].mean())
    reach = float(np.hypot(poses[:, 0] - cx, poses[:, 1] - cy).max()) + 1.2
    return field.local(cx, cy, reach).clearance(poses, outline_points(params))


def path_is_free(path: Path, obstacles: object, params: RobotParams, margin_m: float = 0.02) -> bool:
    """Every pose of the path (pivots swept every 2 deg) keeps ``margin_m`` from lethal cells."""
    clear = path_clearance(path, obstacles, params)
    return clear is None or bool(clear.min() >= margin_m)


def arc_path(start: Pose2D, distance_m: float, radius_m: float, spacing_m: float = 0.05) -> Path:
    """Drive an arc of base_link: ``distance_m`` signed by gear, ``radius_m`` > 0 turns left."""
    if not (math.isfinite(distance_m) and abs(distance_m) > 1e-6 and math.isfinite(radius_m)
            and abs(radius_m) > 1e-6):
        raise ValueError(f"arc needs a finite non-zero distance and radius, got {distance_m}, {radius_m}")
    n = max(2, math.ceil(abs(distance_m) / spacing_m) + 1)
    d = np.linspace(0.0, distance_m, n)
    th = d / radius_m
    lx, ly = radius_m * np.sin(th), radius_m * (1.0 - np.cos(th))
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    direction = FORWARD if distance_m > 0 else REVERSE
    poses = np.column_stack([start.x + c * lx - s * ly, start.y + s * lx + c * ly,
                             wrap_angles(start.yaw + th), np.full(n, direction)])
    return Path(poses, planner="arc")


def pivot_path(start: Pose2D, turn_rad: float) -> Path:
    """Turn on the spot about base_link by ``turn_rad`` (the wheel at +-90 deg)."""
    rows: list[list[float]] = [[start.x, start.y, start.yaw, FORWARD]]
    _add_pivot(rows, start.x, start.y, start.yaw, turn_rad)
    return Path(np.array(rows), planner="pivot")


ESCAPE_PIVOTS_DEG = tuple(range(5, 50, 5))
ESCAPE_ARC_RADII_M = (1.7, 0.86)


def escape_path(pose: Pose2D, obstacles: object, params: RobotParams, planner_margin_m: float,
                preferred_m: float = 0.3, max_m: float = 0.6, sweep_margin_m: float = 0.02) -> Path | None:
    """A short move to a pose the planners accept as a start: straight first, else pivot or arc.

    A controller may bring the robot closer to a wall than a planner's conservative check allows
    (the planner then reports "start in collision"). This looks for the shortest straight move,
    back or forth, whose end pose is free under a ``FootprintChecker`` with ``planner_margin_m``
    and whose whole sweep keeps ``sweep_margin_m`` (the controllers' margin); at least
    ``preferred_m`` when possible (room to turn), never more than ``max_m``. When the robot
    stands along an obstacle (a tine beside a box's long side) no straight move of that length
    frees it; then the smallest pivot (up to 45 deg), then the shortest arc (either gear, either
    way, the lattice's radii) that does. None if nothing does.

    A robot that already stands closer than ``sweep_margin_m`` (the collision monitor let it
    approach a box the plan had not known) may still move, as long as no pose of the move comes
    closer than it already is: otherwise the one manoeuvre that frees it would be refused for
    the very closeness it is meant to cure.
    """
    from robot.nav.collision import FootprintChecker

    field = ObstacleField.from_any(obstacles)
    if field is None:
        return straight_path(pose, -preferred_m)
    checker = FootprintChecker(field.lethal, field.resolution, field.origin, params,
                               margin_m=planner_margin_m)

    def frees(path: Path) -> bool:
        end = path.poses[-1]
        if checker.collides(end[0], end[1], end[2]):
            return False
        clear = path_clearance(path, field, params)
        return clear is None or bool(clear[1:].min() >= min(sweep_margin_m, clear[0]))

    steps = np.arange(0.05, max_m + 1e-9, 0.05)
    found: list[Path] = []
    for d in steps:
        for sign in (-1.0, 1.0):
            path = straight_path(pose, sign * d)
            if frees(path):
                found.append(path)
        if found and d >= preferred_m - 1e-9:
            break
    if found:
        return found[-1] if abs(found[-1].length_m) >= preferred_m - 1e-9 else found[0]
    for deg in ESCAPE_PIVOTS_DEG:
        for sign in (-1.0, 1.0):
            path = pivot_path(pose, sign * math.radians(deg))
            if frees(path):
                return path
    for d in steps[1:]:
        for gear in (-1.0, 1.0):
            for radius in ESCAPE_ARC_RADII_M:
                for side in (1.0, -1.0):
                    path = arc_path(pose, gear * d, side * radius)
                    if frees(path):
                        return path
    return None
