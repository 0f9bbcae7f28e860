"""A global path cut into legs the controllers execute one at a time.

A leg is either a drive (constant direction, forward or reverse, densified to a few cm) or an
in-place pivot about base_link. Every change of direction is a stop: the robot halts at the end of
a leg, the wheel swings to what the next leg needs, and only then moves on. This is how the
forklift has to drive: a cusp at speed would drag the rear wheel sideways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from robot.geometry import wrap_angle, wrap_angles


@dataclass
class Leg:
    kind: str  # "drive" | "pivot"
    direction: float  # drive: +1 forward / -1 reverse; pivot: sign of the rotation
    poses: np.ndarray  # drive: (M, 3) densified, yaw unwrapped; pivot: (2, 3) start and end
    arc: np.ndarray  # drive: cumulative arc length (M,); pivot: [0]
    rotation: float = 0.0  # pivot: signed total rotation (rad)

    @property
    def length(self) -> float:
        return float(self.arc[-1]) if self.kind == "drive" else 0.0

    @property
    def end(self) -> np.ndarray:
        return self.poses[-1]


def _densify(pts: np.ndarray, spacing: float) -> np.ndarray:
    yaw = np.unwrap(pts[:, 2])
    out = [pts[:1, :2].copy()]
    yaws = [yaw[:1]]
    for i in range(1, len(pts)):
        a, b = pts[i - 1, :2], pts[i, :2]
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing))
        t = (np.arange(1, n + 1) / n)[:, None]
        out.append(a + t * (b - a))
        yaws.append(yaw[i - 1] + t[:, 0] * (yaw[i] - yaw[i - 1]))
    xy = np.vstack(out)
    return np.column_stack([xy, np.concatenate(yaws)])


def split_legs(poses: np.ndarray, spacing: float = 0.05) -> list[Leg]:
    """Cut an (N, 4) path (see ``robot.nav.path``) into drive and pivot legs.

    Row i's direction describes the motion from row i-1 to row i. Zero-length drive steps are
    dropped; consecutive pivot steps merge into one pivot with their summed rotation.
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"path must be (N, 4) rows of x, y, yaw, direction; got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("path contains non-finite values")
    legs: list[Leg] = []
    i = 1
    n = len(p)
    while i < n:
        d = p[i, 3]
        j = i
        while j + 1 < n and p[j + 1, 3] == d:
            j += 1
        block = p[i - 1:j + 1]
        if d == 0.0:
            rot = float(np.sum(wrap_angles(np.diff(block[:, 2]))))
            if abs(rot) > 1e-6:
                ends = np.array([block[0, :3], [block[0, 0], block[0, 1], block[0, 2] + rot]])
                legs.append(Leg("pivot", math.copysign(1.0, rot), ends, np.zeros(1), rot))
        else:
            dense = _densify(block[:, :3], spacing)
            seg = np.hypot(*np.diff(dense[:, :2], axis=0).T)
            keep = np.concatenate([[True], seg > 1e-9])
            dense = dense[keep]
            if len(dense) >= 2:
                arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense[:, :2], axis=0).T))])
                legs.append(Leg("drive", math.copysign(1.0, d), dense, arc))
        i = j + 1
    return legs


@dataclass
class Projection:
    s: float  # arc length of the closest point
    index: int  # segment index (closest point lies between poses[index] and poses[index + 1])
    lateral: float  # signed: positive when the robot is left of the path's tangent
    distance: float  # unsigned distance to the path
    yaw: float  # path yaw at the closest point


def project(leg: Leg, x: float, y: float, hint_s: float = 0.0, back_m: float = 0.5,
            ahead_m: float = 1.5) -> Projection:
    """Closest point of a drive leg to (x, y), searched in ``[hint_s - back_m, hint_s + ahead_m]``.

    The window keeps progress monotone on paths that pass close to themselves.
    """
    arc = leg.arc
    p = leg.poses
    lo = max(int(np.searchsorted(arc, hint_s - back_m)) - 1, 0)
    hi = min(int(np.searchsorted(arc, hint_s + ahead_m)) + 1, len(p) - 1)
    hi = max(hi, lo + 1)
    a = p[lo:hi, :2]
    b = p[lo + 1:hi + 1, :2]
    ab = b - a
    l2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(((x - a[:, 0]) * ab[:, 0] + (y - a[:, 1]) * ab[:, 1]) / l2, 0.0, 1.0)
    cx = a[:, 0] + t * ab[:, 0]
    cy = a[:, 1] + t * ab[:, 1]
    d2 = (x - cx) ** 2 + (y - cy) ** 2
    k = int(np.argmin(d2))
    idx = lo + k
    s = float(arc[idx] + t[k] * (arc[idx + 1] - arc[idx]))
    yaw = float(p[idx, 2] + t[k] * (p[idx + 1, 2] - p[idx, 2]))
    tx, ty = math.cos(yaw), math.sin(yaw)
    lateral = tx * (y - cy[k]) - ty * (x - cx[k])
    return Projection(s, idx, float(lateral), math.sqrt(float(d2[k])), yaw)


@numba.njit(cache=True, fastmath=True, nogil=True)
def _project_points(xy: np.ndarray, poses: np.ndarray, arc: np.ndarray, lo: int, hi: int) -> np.ndarray:
    n = xy.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        best, bs, byaw = np.inf, 0.0, 0.0
        for j in range(lo, hi):
            ax, ay = poses[j, 0], poses[j, 1]
            dx, dy = poses[j + 1, 0] - ax, poses[j + 1, 1] - ay
            l2 = max(dx * dx + dy * dy, 1e-12)
            t = min(max(((x - ax) * dx + (y - ay) * dy) / l2, 0.0), 1.0)
            ex, ey = x - ax - t * dx, y - ay - t * dy
            d2 = ex * ex + ey * ey
            if d2 < best:
                best = d2
                bs = arc[j] + t * (arc[j + 1] - arc[j])
                byaw = poses[j, 2] + t * (poses[j + 1, 2] - poses[j, 2])
        out[i, 0] = bs
        out[i, 1] = math.sqrt(best)
        out[i, 2] = byaw
    return out


def project_many(leg: Leg, xy: np.ndarray, s_lo: float, s_hi: float) -> tuple[np.ndarray, np.ndarray,
                                                                               np.ndarray]:
    """Vectorised projection of (P, 2) points on the leg between arc lengths s_lo and s_hi.

    Returns (arc length, distance, path yaw) of each point's closest point.
    """
    arc = leg.arc
    lo = max(int(np.searchsorted(arc, s_lo)) - 1, 0)
    hi = min(int(np.searchsorted(arc, s_hi)) + 1, len(arc) - 1)
    hi = max(hi, lo + 1)
    res = _project_points(np.ascontiguousarray(xy, dtype=float), leg.poses, arc, lo, hi)
    return res[:, 0], res[:, 1], res[:, 2]


def point_at(leg: Leg, s: float) -> np.ndarray:
    """Pose (x, y, yaw) at arc length s; beyond either end the leg is extended straight.

    The extension runs along the end pose's heading (both directions): it gives pure pursuit a
    lookahead point past the goal so the final approach stays straight instead of collapsing.
    """
    arc = leg.arc
    p = leg.poses
    if s >= arc[-1]:
        e = p[-1]
        d = s - arc[-1]
        return np.array([e[0] + leg.direction * d * math.cos(e[2]),
                         e[1] + leg.direction * d * math.sin(e[2]), e[2]])
    if s <= 0.0:
        e = p[0]
        return np.array([e[0] + leg.direction * s * math.cos(e[2]),
                         e[1] + leg.direction * s * math.sin(e[2]), e[2]])
    i = int(np.searchsorted(arc, s)) - 1
    i = min(max(i, 0), len(p) - 2)
    t = (s - arc[i]) / max(arc[i + 1] - arc[i], 1e-12)
    return p[i] + t * (p[i + 1] - p[i])


def remaining_along(leg: Leg, x: float, y: float, s_proj: float, near_m: float = 0.5) -> float:
    """Distance left to the leg's end in the direction of travel (negative once past it).

    Far from the end this is the arc length left; near it, the projection on the end pose's
    heading, which stays meaningful when the robot is beside or beyond the last point.
    """
    rem = leg.length - s_proj
    if rem > near_m:
        return rem
    e = leg.end
    return leg.direction * ((e[0] - x) * math.cos(e[2]) + (e[1] - y) * math.sin(e[2]))


def pivot_remaining(leg: Leg, yaw: float) -> float:
    """Signed rotation still to do on a pivot leg (keeps the planned sense for near-180 turns)."""
    target = leg.poses[-1, 2]
    rem = wrap_angle(target - yaw)
    if abs(leg.rotation) > math.pi - 0.3 and rem * leg.rotation < 0 and abs(rem) > 0.5:
        rem += math.copysign(2.0 * math.pi, leg.rotation)
    return rem
