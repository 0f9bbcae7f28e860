"""The battery pack the forklift carries: its figures, where it sits on the forks, the loaded footprint.

One place for the payload, shared by the simulator (packs as world objects), the robot stack
(loaded mode) and the station server (where a pack must be after a place). Figures not in the
thesis are *assumed*.

Geometry (base_link frame, x forward): the chassis ends at x = 0.10 m, the two tines reach from
0.10 to 0.70 m, the laser's optical centre sits at x = 0.12 m between them. A pack on the forks
is centred at x = 0.40 m, y = 0 (the middle of the tines). It is 0.54 m along the forks so that
its back face (x = 0.13 m) keeps 3 cm from the chassis and 1 cm from the laser: a 0.70 m pack
centred there would reach 5 cm into the chassis, and the docking rule "the chassis never touches
a pack" could not hold at any docking pose.

Heights (above the lowered tines' top, the lift's 0): a pack on its stand (rack or shelf slot, van)
rests with its bottom ``ENGAGE_HEIGHT_M`` above the lowered tines, so they slide under it free;
lifting past that height takes the pack's weight; ``CARRY_HEIGHT_M`` lifts it clear of its stand.
The laser's scan plane lies at ``LASER_PLANE_HEIGHT_M``: it cuts packs resting on stands (the
laser sees them in slots and vans) and passes under a pack lifted to carry height (the laser
looks ahead under the load, so a carrying robot is not blind).
"""

from __future__ import annotations

import math

import numpy as np

from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS, RobotParams

PACK_MASS_KG = 600.0  # the thesis: a van battery of about 600 kg (650 kg lift in the product)
PACK_LENGTH_M = 0.54  # along the forks, *assumed* (see the module docstring)
PACK_WIDTH_M = 0.60  # across the forks, *assumed*
PACK_CAPACITY_KWH = 40.0  # *assumed*
PACK_CENTRE_X_M = 0.40  # base_link x of the pack's centre on the forks (middle of the tines), *assumed*

ENGAGE_HEIGHT_M = 0.04  # lift height where the tines meet a pack's bottom on its stand, *assumed*
CARRY_HEIGHT_M = 0.10  # lift height that carries a pack clear of its stand, *assumed*
LASER_PLANE_HEIGHT_M = 0.07  # scan plane above the lowered tines, *assumed*


def pack_pose_for_dock(dock_pose: Pose2D, centre_x_m: float = PACK_CENTRE_X_M) -> Pose2D:
    """Where a pack is when the forklift is docked at ``dock_pose`` under it (forks first):
    the dock pose moved ``centre_x_m`` along its yaw, same yaw."""
    return Pose2D(dock_pose.x + centre_x_m * math.cos(dock_pose.yaw),
                  dock_pose.y + centre_x_m * math.sin(dock_pose.yaw), dock_pose.yaw)


def pack_polygon(pose: Pose2D, length_m: float = PACK_LENGTH_M, width_m: float = PACK_WIDTH_M) -> np.ndarray:
    """The pack's outline (4, 2), CCW, in the frame of ``pose`` (its centre and yaw)."""
    hl, hw = length_m / 2.0, width_m / 2.0
    return pose.transform_points(np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]], dtype=float))


def load_box(params: RobotParams = DEFAULT_PARAMS) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) in base_link of the loaded footprint's front part: the pack on the forks and
    the tines under it in one rectangle, from the chassis front to the farther of tine tips and pack
    front, as wide as the wider of pack and tines."""
    hl, hw = PACK_LENGTH_M / 2.0, PACK_WIDTH_M / 2.0
    tine_outer = max(abs(y) for y in params.tine_centres_y_m) + params.tine_width_m / 2.0
    x0 = params.chassis_x_m[1]
    x1 = max(params.tine_x_m[1], PACK_CENTRE_X_M + hl)
    half = max(hw, tine_outer)
    return (x0, x1, -half, half)


def loaded_params(params: RobotParams = DEFAULT_PARAMS) -> RobotParams:
    """The robot's figures while it carries a pack: the same robot with the load box as its front
    part (``robot.footprint.footprint_parts`` then gives chassis + load box)."""
    return params.with_(payload_box_m=load_box(params))


def loaded_footprint_parts(params: RobotParams = DEFAULT_PARAMS) -> list[np.ndarray]:
    """The loaded footprint as convex parts: [chassis, load box], each (4, 2), CCW, base_link."""
    return footprint_parts(loaded_params(params))
