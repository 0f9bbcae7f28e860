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
    pack_id: str = ""  # that pack's id ("" : none, or not known)
    pack_pose: Pose2D | None = None  # its pose (centre, yaw)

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
            lift_height_m: float = 0.0, pack_id: str = "") -> Body:
    """The body of a forklift with true figures ``params`` at its true ``pose`` (unloaded parts:
    the simulated forklift's footprint; the pack it carries is its own outline)."""
    parts = tuple(pose.transform_points(p) for p in footprint_parts(params))
    pack = pack_polygon(pack_pose) if pack_pose is not None else None
    seen = pack is not None and lift_height_m <= LASER_PLANE_HEIGHT_M
    return Body(serial, float(t), pose, parts, pack, seen, pack_id if pack is not None else "", pack_pose)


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
            "pack": None if body.pack is None else _poly(body.pack), "pack_seen": body.pack_seen,
            "pack_id": body.pack_id,
            "pack_pose": None if body.pack_pose is None else list(body.pack_pose.as_tuple())}


def from_message(msg: dict) -> Body:
    """A body from its wire form; ``ValueError`` naming what is wrong."""
    try:
        serial = str(msg["serial"])
        t = float(msg["t"])
        x, y, yaw = (float(v) for v in msg["pose"])
        parts = tuple(np.asarray(p, dtype=float) for p in msg["parts"])
        pack = None if msg.get("pack") is None else np.asarray(msg["pack"], dtype=float)
        pack_seen = bool(msg.get("pack_seen", False))
        pack_id = str(msg.get("pack_id") or "")
        pp = msg.get("pack_pose")
        pack_pose = None if pp is None else Pose2D(*(float(v) for v in pp))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"bad body message: {exc!r}") from None
    polys = [*parts, *([] if pack is None else [pack])]
    if not parts or any(p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 for p in polys):
        raise ValueError("bad body message: parts must be polygons of at least 3 (x, y) points")
    if not (math.isfinite(t) and all(np.isfinite(p).all() for p in polys)):
        raise ValueError("bad body message: not finite")
    if pack_pose is not None and not all(math.isfinite(v) for v in pack_pose.as_tuple()):
        raise ValueError("bad body message: pack pose not finite")
    return Body(serial, t, Pose2D(x, y, yaw), parts, pack, pack_seen, pack_id, pack_pose)


class PackMirror:
    """Packs moved by the other forklifts, mirrored into this process' own simulated world.

    Every process simulates the packs of its world itself (``robot.sim.packs``). A pack another
    forklift picks up leaves this world's stands (it rides in that forklift's body, seen and judged
    there) and is put back, on the floor or a stand, where that forklift set it down (its last pose
    on the forks: a pack is set down exactly where it is). ``sim``: anything with ``pack_states``,
    ``spawn_pack``, ``remove_pack`` (``ForkliftSimulator``). Returns what it could not do.
    """

    def __init__(self) -> None:
        self.carried: dict[str, tuple[str, Pose2D]] = {}  # serial -> (pack id, its last pose)

    def follow(self, body: Body, sim: object) -> list[str]:
        problems: list[str] = []
        here = {pid: on for pid, _, on in sim.pack_states()}  # type: ignore[attr-defined]
        before = self.carried.get(body.serial)
        if body.pack_id and body.pack_pose is not None:
            self.carried[body.serial] = (body.pack_id, body.pack_pose)
            if here.get(body.pack_id) is False:  # on a stand here: it is on that forklift's forks
                sim.remove_pack(body.pack_id)  # type: ignore[attr-defined]
        else:
            self.carried.pop(body.serial, None)
        if before is not None and before[0] != body.pack_id:
            pid, pose = before
            if pid not in {p for p, _, _ in sim.pack_states()}:  # type: ignore[attr-defined]
                try:
                    sim.spawn_pack(pid, pose)  # type: ignore[attr-defined]
                except ValueError as exc:
                    problems.append(f"pack {pid!r} set down by {body.serial} cannot be mirrored here: {exc}")
        return problems


class ContactJudge:
    """Robot-robot contact judged at equal instants, whatever the others' lag.

    The sensors may see the others a little late (``robot.runtime.world_link``: a process may run a
    period ahead of the slowest), but the judge pairs this forklift's outlines at world time ``t``
    with each other one's body of that same ``t``, whichever of the two arrives second, so a contact
    is judged exactly and once. ``steps`` counts the control periods that ended in contact.
    """

    KEEP = 200  # instants kept waiting for their pair (a peer lags by a few periods at most)

    def __init__(self) -> None:
        self._own: dict[float, list[np.ndarray]] = {}
        self._ahead: dict[str, dict[float, Body]] = {}  # peers' bodies of instants not reached yet
        self._hits: dict[float, None] = {}  # recent instants in contact (a set, in order)
        self.steps = 0
        self.last_judged: dict[str, tuple[float, bool]] = {}  # serial -> (instant, touching)

    @staticmethod
    def _key(t: float) -> float:
        return round(t, 4)  # periods are 0.05 s; float sums differ only in the last bits

    def own(self, t: float, solids: list[np.ndarray], still: list[Body] = ()) -> None:
        """This forklift at world time ``t``; ``still``: bodies that no longer move (their process
        died: the forklift stands where it stopped), judged against every instant."""
        k = self._key(t)
        self._own[k] = solids
        for bodies in self._ahead.values():
            body = bodies.pop(k, None)
            if body is not None:
                self._judge(k, solids, body)
        for body in still:
            self._judge(k, solids, body)
        _trim(self._own, self.KEEP)

    def peer(self, body: Body) -> None:
        k = self._key(body.t)
        solids = self._own.get(k)
        if solids is not None:
            self._judge(k, solids, body)
            return
        bodies = self._ahead.setdefault(body.serial, {})
        bodies[k] = body
        _trim(bodies, self.KEEP)

    def forget(self, serial: str) -> None:
        self._ahead.pop(serial, None)
        self.last_judged.pop(serial, None)

    def _judge(self, k: float, solids: list[np.ndarray], body: Body) -> None:
        hit = bool(touching(solids, [body]))
        self.last_judged[body.serial] = (k, hit)
        if hit and k not in self._hits:
            self._hits[k] = None
            self.steps += 1
            _trim(self._hits, self.KEEP)

    def touching_now(self) -> list[str]:
        """Serials touching this forklift at the latest instant judged for each."""
        return sorted(s for s, (_, hit) in self.last_judged.items() if hit)


def _trim(d: dict, keep: int) -> None:
    while len(d) > keep:
        d.pop(next(iter(d)))
