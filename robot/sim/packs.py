"""Battery packs as objects of the simulated world: on stands, riding on the forks, set down.

Rules (heights from ``robot.payload``):
- A pack rests on its stand (rack or shelf slot, van) with its bottom ``ENGAGE_HEIGHT_M`` above the
  lowered tines. When the lift rises above that height with the tines under the pack (its centre
  over the forks, its yaw within ``PICK_MAX_YAW_RAD`` of the robot's), the pack rides: its pose
  keeps the offset to base_link it had at that moment (no snapping to the forks' middle).
- When the lift goes down to the engage height again the pack is set down exactly where it is.
  If it cannot rest there (it overlaps another pack, a wall or an obstacle) it stays on the forks,
  the lift stops at the engage height (something is under the load) and a fault is reported.
- The sensors see a pack whose bottom is at or below the laser's scan plane: packs on stands, and a
  riding pack until it is lifted above the plane.
- Contact (ground truth, ``colliding``): the chassis touching any pack that is not on the forks; a
  tine inside a pack on its stand while the lift is above the engage height (below it the tines pass
  under the pack); a pack on the forks touching a wall, an obstacle or another pack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.footprint import footprint_parts
from robot.geometry import Pose2D, wrap_angle
from robot.params import RobotParams
from robot.payload import (
    ENGAGE_HEIGHT_M,
    LASER_PLANE_HEIGHT_M,
    PACK_LENGTH_M,
    PACK_MASS_KG,
    PACK_WIDTH_M,
    pack_polygon,
)
from robot.sim.drives import LiftDriveModel
from robot.sim.world import World, _polygons_overlap

PICK_MAX_YAW_RAD = math.radians(10.0)
PACK_RADIUS_M = 0.5 * math.hypot(PACK_LENGTH_M, PACK_WIDTH_M)
VISIBLE_MOVE_M = 0.002  # a visible riding pack that moved this far is burnt into the truth raster anew


class PackRefused(ValueError):
    """A pack command the simulated world refuses (id taken or unknown, no room)."""


@dataclass
class Pack:
    pack_id: str
    pose: Pose2D
    on_forks: bool = False
    offset: Pose2D | None = None  # pose in base_link while on the forks


class PackWorld:
    """The packs of one simulated world; ``step`` after every physics step."""

    def __init__(self, world: World, params: RobotParams, lift: LiftDriveModel) -> None:
        self.world = world
        self.params = params
        self.lift = lift
        self.packs: dict[str, Pack] = {}
        self.faults: list[str] = []  # messages for the robot's state, taken by whoever reports them
        self._parts = footprint_parts(params)  # chassis, tines (the simulated robot's own, unloaded)
        tine_outer = max(abs(y) for y in params.tine_centres_y_m) + params.tine_width_m / 2.0
        self._fork_box = (params.tine_x_m[0], params.tine_x_m[1], -tine_outer, tine_outer)
        self._shown: list[tuple[str, Pose2D]] = []
        self._set_down_blocked = False
        self._lift_h = lift.height_m_true

    # --- commands ---------------------------------------------------------------------------
    def spawn(self, pack_id: str, pose: Pose2D, robot_pose: Pose2D) -> None:
        if not isinstance(pack_id, str) or not pack_id:
            raise PackRefused(f"pack id must be a non-empty string, got {pack_id!r}")
        if not all(math.isfinite(v) for v in pose.as_tuple()):
            raise PackRefused(f"pack pose must be finite, got {pose}")
        if pack_id in self.packs:
            raise PackRefused(f"pack {pack_id!r} already exists")
        poly = pack_polygon(pose)
        other = self._overlapping_pack(poly, exclude=None)
        if other is not None:
            raise PackRefused(f"pack {pack_id!r} would overlap pack {other!r}")
        # where the robot could not drive in without touching it (tines low under a stand are fine)
        robot_parts = self._parts if self.lift.height_m_true > ENGAGE_HEIGHT_M else self._parts[:1]
        if any(_polygons_overlap(poly, robot_pose.transform_points(p)) for p in robot_parts):
            raise PackRefused(f"pack {pack_id!r} would overlap the robot")
        if self.world.polygon_hits(poly):
            raise PackRefused(f"pack {pack_id!r} would overlap a wall or an obstacle")
        self.packs[pack_id] = Pack(pack_id, pose)
        self._show()

    def remove(self, pack_id: str) -> None:
        if pack_id not in self.packs:
            raise PackRefused(f"no pack {pack_id!r} in the world")
        if self.packs[pack_id].on_forks:
            self._release_floor()
            self.lift.load_kg = 0.0
        del self.packs[pack_id]
        self._show()

    # --- physics ----------------------------------------------------------------------------
    def step(self, robot_pose: Pose2D) -> None:
        """Pick, carry, set down, after the body and the lift have moved."""
        lift = self.lift
        h = self._lift_h = lift.height_m_true
        riding = self.on_forks()
        if riding is not None:
            riding.pose = robot_pose.compose(riding.offset)
            if h <= ENGAGE_HEIGHT_M + 1e-9:
                self._set_down(riding)
        elif h > ENGAGE_HEIGHT_M:
            for pack in self.packs.values():
                if self._under_forks(pack, robot_pose):
                    pack.on_forks = True
                    pack.offset = pack.pose.relative_to(robot_pose)
                    break
        lift.load_kg = PACK_MASS_KG if self.on_forks() is not None else 0.0
        self._show()

    def _set_down(self, pack: Pack) -> None:
        poly = pack_polygon(pack.pose)
        other = self._overlapping_pack(poly, exclude=pack.pack_id)
        if other is not None or self.world.polygon_hits(poly):
            what = f"pack {other!r}" if other is not None else "a wall or an obstacle"
            if not self._set_down_blocked:
                self.faults.append(f"pack {pack.pack_id!r} cannot be set down at ({pack.pose.x:.3f}, "
                                   f"{pack.pose.y:.3f}): it overlaps {what}; it stays on the forks")
            self._set_down_blocked = True
            self.lift.floor_m = ENGAGE_HEIGHT_M + 1e-6  # the load sits on what is under it
            return
        pack.on_forks = False
        pack.offset = None
        self._release_floor()

    def _release_floor(self) -> None:
        self._set_down_blocked = False
        self.lift.floor_m = self.params.lift_stroke_m[0]

    def _under_forks(self, pack: Pack, robot_pose: Pose2D) -> bool:
        rel = pack.pose.relative_to(robot_pose)
        x0, x1, y0, y1 = self._fork_box
        return (x0 <= rel.x <= x1 and y0 <= rel.y <= y1
                and abs(wrap_angle(rel.yaw)) <= PICK_MAX_YAW_RAD)

    def _overlapping_pack(self, poly: np.ndarray, exclude: str | None) -> str | None:
        cx, cy = poly.mean(axis=0)
        for p in self.packs.values():
            if p.pack_id == exclude:
                continue
            if math.hypot(p.pose.x - cx, p.pose.y - cy) > 2 * PACK_RADIUS_M + 1e-6:
                continue
            if _polygons_overlap(poly, pack_polygon(p.pose)):
                return p.pack_id
        return None

    # --- what the sensors and the judge see --------------------------------------------------
    def on_forks(self) -> Pack | None:
        return next((p for p in self.packs.values() if p.on_forks), None)

    def _show(self) -> None:
        """Burn the visible packs into the world's truth raster when they changed."""
        shown = [(p.pack_id, p.pose) for p in self.packs.values() if not p.on_forks]
        riding = self.on_forks()
        if riding is not None and self._lift_h <= LASER_PLANE_HEIGHT_M:
            shown.append((riding.pack_id, riding.pose))
        if len(shown) == len(self._shown) and all(
                a == c and b.distance_to(d) < VISIBLE_MOVE_M and abs(wrap_angle(b.yaw - d.yaw)) < 1e-3
                for (a, b), (c, d) in zip(shown, self._shown, strict=True)):
            return
        self._shown = shown
        self.world.set_visible_packs([pack_polygon(pose) for _, pose in shown])

    def colliding(self, robot_pose: Pose2D) -> bool:
        """Ground truth: does the robot or the pack it carries touch what it must not (module doc)?"""
        chassis = robot_pose.transform_points(self._parts[0])
        tines = [robot_pose.transform_points(p) for p in self._parts[1:]]
        for p in self.packs.values():
            if p.on_forks:
                continue
            if math.hypot(p.pose.x - robot_pose.x, p.pose.y - robot_pose.y) > PACK_RADIUS_M + 1.0:
                continue
            poly = pack_polygon(p.pose)
            if _polygons_overlap(chassis, poly):
                return True
            if self._lift_h > ENGAGE_HEIGHT_M and any(_polygons_overlap(t, poly) for t in tines):
                return True
        riding = self.on_forks()
        if riding is not None:
            poly = pack_polygon(riding.pose)
            if self._overlapping_pack(poly, riding.pack_id) is not None or self.world.polygon_hits(poly):
                return True
        return False

    def states(self) -> list[tuple[str, Pose2D, bool]]:
        return [(p.pack_id, p.pose, p.on_forks) for p in self.packs.values()]
