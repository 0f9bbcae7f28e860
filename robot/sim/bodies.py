"""Other forklifts in this simulated world: their true outlines at one instant, and contact with them.

With several forklifts in one world (``forklift serve --robots N``) each robot process simulates
only its own forklift; the others reach it as ``Body`` snapshots (their simulators' ground truth,
exchanged over MQTT by ``robot.runtime.world_link``). A body is a moving obstacle of this world:
the sensors ray cast its outline (``World.set_bodies``) and the simulator's judge counts a touch of
this forklift's true footprint (or the pack it carries) as a robot-robot collision.

What the laser sees of another forklift: its whole footprint, chassis and tines (*assumed*: the fork
carriage and the tines' uprights stand in the scan plane), and a pack on its forks while the pack's
bottom is at or below the scan plane (``robot.payload.LASER_PLANE_HEIGHT_M``, as for this forklift's
own packs). Contact counts every part, a carried pack too, at whatever height.

Pure: dataclasses and numpy; the wire format is a plain JSON-able dict (``to_message``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.params import RobotParams
from robot.payload import LASER_PLANE_HEIGHT_M, pack_polygon
from robot.sim.world import _polygons_overlap


@dataclass(frozen=True)
class Body:
    """Another forklift at world time ``t``: true pose, outline parts (convex, map frame)."""

    serial: str
    t: float
    pose: Pose2D
    parts: tuple[np.ndarray, ...]  # chassis, tines (each (4, 2), map frame)
    pack: np.ndarray | None = None  # the outline of a pack on its forks (map frame), if any
    pack_seen: bool = False  # that pack's bottom is at or below the laser's scan plane

    def seen(self) -> list[np.ndarray]:
        """The outlines the sensors see."""
        out = list(self.parts)
        if self.pack is not None and self.pack_seen:
            out.append(self.pack)
        return out

    def solids(self) -> list[np.ndarray]:
        """The outlines contact is judged against."""
        return [*self.parts, self.pack] if self.pack is not None else list(self.parts)


def body_of(serial: str, t: float, pose: Pose2D, params: RobotParams, pack_pose: Pose2D | None = None,
            lift_height_m: float = 0.0) -> Body:
    """The body of a forklift with true figures ``params`` at its true ``pose`` (unloaded parts:
    the simulated forklift's footprint; the pack it carries is its own outline)."""
    parts = tuple(pose.transform_points(p) for p in footprint_parts(params))
    pack = pack_polygon(pack_pose) if pack_pose is not None else None
    seen = pack is not None and lift_height_m <= LASER_PLANE_HEIGHT_M
    return Body(serial, float(t), pose, parts, pack, seen)


def _bound(poly: np.ndarray) -> tuple[float, float, float]:
    cx, cy = poly.mean(axis=0)
    return float(cx), float(cy), float(np.hypot(poly[:, 0] - cx, poly[:, 1] - cy).max())


def touching(own: list[np.ndarray], bodies: list[Body]) -> list[str]:
    """Serials of the bodies that any of ``own`` (convex outlines, map frame) touches or overlaps."""
    out: list[str] = []
    own_b = [_bound(p) for p in own]
    for body in bodies:
        hit = False
        for solid in body.solids():
            sx, sy, sr = _bound(solid)
            for poly, (ox, oy, orad) in zip(own, own_b, strict=True):
                if math.hypot(ox - sx, oy - sy) > orad + sr + 1e-9:
                    continue
                if _polygons_overlap(poly, solid):
                    hit = True
                    break
            if hit:
                break
        if hit:
            out.append(body.serial)
    return out


def _poly(p: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 5), round(float(y), 5)] for x, y in p]


def to_message(body: Body) -> dict:
    """The wire form (JSON-able) of a body."""
    return {"serial": body.serial, "t": body.t, "pose": [body.pose.x, body.pose.y, body.pose.yaw],
            "parts": [_poly(p) for p in body.parts],
            "pack": None if body.pack is None else _poly(body.pack), "pack_seen": body.pack_seen}


def from_message(msg: dict) -> Body:
    """A body from its wire form; ``ValueError`` naming what is wrong."""
    try:
        serial = str(msg["serial"])
        t = float(msg["t"])
        x, y, yaw = (float(v) for v in msg["pose"])
        parts = tuple(np.asarray(p, dtype=float) for p in msg["parts"])
        pack = None if msg.get("pack") is None else np.asarray(msg["pack"], dtype=float)
        pack_seen = bool(msg.get("pack_seen", False))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"bad body message: {exc!r}") from None
    polys = [*parts, *([] if pack is None else [pack])]
    if not parts or any(p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 for p in polys):
        raise ValueError("bad body message: parts must be polygons of at least 3 (x, y) points")
    if not (math.isfinite(t) and all(np.isfinite(p).all() for p in polys)):
        raise ValueError("bad body message: not finite")
    return Body(serial, t, Pose2D(x, y, yaw), parts, pack, pack_seen)
