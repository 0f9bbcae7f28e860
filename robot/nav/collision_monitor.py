"""Collision monitor: the last check between any planner or controller and the drives.

Independent of maps, costmaps and localization, it looks only at the raw scan points (in
base_link) and the commanded twist (v, w), as Nav2's collision monitor does:

- Stop zone: the real footprint (chassis and fork tines, ``robot.footprint``), grown by
  ``stop_margin_m``, swept along the commanded arc for the time the robot needs to come to a
  standstill (reaction time plus braking at ``decel_mps2`` / ``yaw_decel_rad_s2``). So the zone
  grows with speed and lies where the robot is going: ahead when driving forward, behind when
  reversing, a sector around base_link when pivoting. A scan point inside it means the robot
  could not stop in time at this speed: the command is scaled down (curvature kept) to the
  fastest of a few candidate speeds whose own stop zone is clear ("slow"), or zeroed ("stop").
  A point the zone already covers where the robot stands blocks only motions that bring the
  footprint closer to it, so the robot can always move away from what it has come close to.
- Slow zone: the footprint grown by ``slow_margin_m``, swept further (``slow_horizon_s`` more):
  something there caps the speed at ``slow_speed_mps`` / ``slow_yaw_rate_rad_s`` ("slow").
- Stale data: no scan, or the newest one older than ``scan_timeout_s``: stop ("stale_scan").
- Reversing into the laser's blind area (the LMS100 sees 270 deg from the front, not behind the
  chassis): the reverse speed is capped at ``blind_reverse_speed_mps`` ("slow").
- Memory (``robot.nav.obstacle_memory``, fed by ``observe`` with each scan and the odometry
  pose): points seen earlier and now out of view or in the sensor's blind zone (the depth camera's
  58 deg and 0.7 m minimum range leave the tines, the chassis' sides and the rear unseen) count
  like scan points, so a pivot or a reverse move is checked against what was seen; and motion
  whose swept footprint reaches space no beam has ever looked at is capped at
  ``unobserved_speed_mps`` / ``unobserved_yaw_rate_rad_s`` ("slow"). Reversing with the forward
  camera relies entirely on that memory.

``limit`` returns ``(v, w, action)``; ``action`` is a ``str`` ("none", "slow", "stop",
"stale_scan") that also carries ``.reason``, a sentence for logs and the operator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.grid import points_in_polygon
from robot.messages import LaserScan
from robot.nav.obstacle_memory import ObstacleMemory
from robot.params import DEFAULT_PARAMS, RobotParams

NONE, SLOW, STOP, STALE = "none", "slow", "stop", "stale_scan"
APPROACH_SLOPE = 0.02
"""A point already in the stop zone blocks a motion that brings the footprint closer to it by
more than this per metre the footprint's rim travels: a straight move away that drifts by a
hair of yaw passes; a move at more than about 1 deg towards the point does not. A fixed tolerance
per cycle would instead let a slow robot creep into the point a little every cycle."""


class MonitorAction(str):
    """One of "none", "slow", "stop", "stale_scan", with a human-readable ``reason``."""

    reason: str

    def __new__(cls, kind: str, reason: str = "") -> MonitorAction:
        if kind not in (NONE, SLOW, STOP, STALE):
            raise ValueError(f"unknown monitor action {kind!r}")
        obj = super().__new__(cls, kind)
        obj.reason = reason
        return obj


def twist_scale(v: float, w: float, v_max: float, w_max: float) -> float:
    """The share (0..1] of the twist (v, w) that keeps both within v_max and w_max."""
    f = 1.0
    if abs(v) > v_max:
        f = min(f, v_max / abs(v))
    if abs(w) > w_max:
        f = min(f, w_max / abs(w))
    return f


class Limit(NamedTuple):
    v: float
    w: float
    action: MonitorAction


@dataclass(frozen=True)
class CollisionMonitorConfig:
    # around the footprint at any speed: under the 90 cm door's 14 cm a side, over the laser noise
    stop_margin_m: float = 0.03
    slow_margin_m: float = 0.25
    reaction_time_s: float = 0.25  # scan age + control period + drive latency
    decel_mps2: float = 0.5  # braking the monitor may count on (the robot's planned deceleration)
    yaw_decel_rad_s2: float = 1.0
    slow_horizon_s: float = 1.5  # the slow zone reaches this much travel time beyond the stop zone
    slow_speed_mps: float = 0.2
    slow_yaw_rate_rad_s: float = 0.3
    min_points: int = 2  # points needed inside a zone (a single spurious return is ignored)
    scan_timeout_s: float = 0.3
    blind_reverse_speed_mps: float = 0.2  # cap when reversing where no scan looks; inf disables
    sweep_step_m: float = 0.05  # spacing of the sampled poses along the arc (at the footprint rim)
    speed_candidates: tuple[float, ...] = (0.75, 0.5, 0.35, 0.25, 0.15, 0.1)
    memory: bool = True  # remember what the scans showed (see the module docstring)
    unobserved_speed_mps: float = 0.15  # cap when the swept footprint reaches never-observed space
    unobserved_yaw_rate_rad_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("stop_margin_m", "slow_margin_m", "reaction_time_s", "slow_horizon_s",
                     "slow_speed_mps", "slow_yaw_rate_rad_s", "blind_reverse_speed_mps",
                     "unobserved_speed_mps", "unobserved_yaw_rate_rad_s"):
            val = getattr(self, name)
            if not val >= 0 or math.isnan(val):
                raise ValueError(f"collision monitor {name} must be >= 0, got {val!r}")
        for name in ("decel_mps2", "yaw_decel_rad_s2", "scan_timeout_s", "sweep_step_m"):
            val = getattr(self, name)
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"collision monitor {name} must be positive and finite, got {val!r}")
        if self.slow_margin_m < self.stop_margin_m:
            raise ValueError("slow_margin_m must be at least stop_margin_m")
        if self.min_points < 1:
            raise ValueError("min_points must be >= 1")
        if not all(0 < s < 1 for s in self.speed_candidates):
            raise ValueError("speed_candidates must be fractions in (0, 1)")


@njit(cache=True, nogil=True)
def _gap(px: float, py: float, x: float, y: float, c: float, s: float,
         boxes: np.ndarray) -> float:  # pragma: no cover
    """How far (px, py) lies outside the footprint at pose (x, y, cos, sin), per axis of the
    nearest part (the larger of the x and y overhangs: the zone's grown boxes are square)."""
    dx, dy = px - x, py - y
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    gap = math.inf
    for b in range(boxes.shape[0]):
        out = max(max(boxes[b, 0] - lx, lx - boxes[b, 1]), max(boxes[b, 2] - ly, ly - boxes[b, 3]))
        gap = min(gap, max(out, 0.0))
    return gap


@njit(cache=True, nogil=True)
def _zone_hits(p: np.ndarray, poses: np.ndarray, cos: np.ndarray, sin: np.ndarray, boxes: np.ndarray,
               margin: float, approaching_only: bool, travel: np.ndarray, slope: float,
               reach: float) -> np.ndarray:  # pragma: no cover
    """Per point: does the footprint grown by ``margin`` cover it at any of ``poses`` (the tests of
    ``CollisionMonitor.points_in_zone``, compiled). Points farther than ``reach`` from every pose
    are out without the box test (first a bounding box of the poses, then the distances); a point
    stops at its first covering pose."""
    out = np.zeros(p.shape[0], dtype=np.bool_)
    x0, x1 = poses[:, 0].min() - reach, poses[:, 0].max() + reach
    y0, y1 = poses[:, 1].min() - reach, poses[:, 1].max() + reach
    for i in range(p.shape[0]):
        px, py = p[i, 0], p[i, 1]
        if not (x0 <= px <= x1 and y0 <= py <= y1):
            continue
        d = math.inf
        for k in range(poses.shape[0]):
            d = min(d, math.hypot(px - poses[k, 0], py - poses[k, 1]))
        if not d <= reach:
            continue
        gap_now = _gap(px, py, 0.0, 0.0, 1.0, 0.0, boxes) if approaching_only else 0.0
        for k in range(poses.shape[0]):
            gap = _gap(px, py, poses[k, 0], poses[k, 1], cos[k], sin[k], boxes)
            hit = gap <= margin
            if approaching_only:
                hit = hit and (gap_now > margin or gap < gap_now - slope * travel[k] - 1e-9)
            if hit:
                out[i] = True
                break
    return out


class CollisionMonitor:
    """Limits a commanded twist from raw scans; see the module docstring."""

    def __init__(self, params: RobotParams = DEFAULT_PARAMS,
                 config: CollisionMonitorConfig | None = None) -> None:
        self.params = params
        self.config = config or CollisionMonitorConfig()
        parts = footprint_parts(params)
        # Axis-aligned boxes in base_link: (x0, x1, y0, y1) per part.
        self._boxes = np.array([[p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()] for p in parts])
        self._rim = float(max(np.hypot(p[:, 0], p[:, 1]).max() for p in parts))
        self.memory = ObstacleMemory() if self.config.memory else None
        self._cover, self._outline = _box_samples(self._boxes, 0.05)

    def observe(self, scan: LaserScan, odom_pose: Pose2D) -> None:
        """Feed one scan and base_link's odometry pose at its time into the memory."""
        if self.memory is not None:
            self.memory.observe(scan, odom_pose, self._cover)

    # --- zones ---------------------------------------------------------------------------
    def stop_time(self, v: float, w: float) -> float:
        c = self.config
        return c.reaction_time_s + max(abs(v) / c.decel_mps2, abs(w) / c.yaw_decel_rad_s2)

    def _sweep_poses(self, v: float, w: float, t0: float, t1: float) -> np.ndarray:
        """(K, 3) poses of base_link along the arc (v, w) at times in [t0, t1], from the origin.

        The pose at t = 0 itself is left out: what the footprint already overlaps but moves away
        from (a wall just behind the chassis when driving forward) must not block the motion.
        """
        travel = (abs(v) + abs(w) * self._rim) * (t1 - t0)  # rim distance covered
        k = max(1, math.ceil(travel / self.config.sweep_step_m))
        t = np.linspace(t0, t1, k + 1)
        if t0 == 0.0:
            t = t[1:]
        th = w * t
        if abs(w) < 1e-9:
            x, y = v * t, np.zeros_like(t)
        else:
            r = v / w
            x, y = r * np.sin(th), r * (1.0 - np.cos(th))
        return np.column_stack([x, y, th])

    def points_in_zone(self, points: np.ndarray, v: float, w: float, t0: float, t1: float,
                       margin: float, approaching_only: bool = False) -> np.ndarray:
        """Which (N, 2) base_link points the footprint grown by ``margin`` sweeps over in (t0, t1].

        ``approaching_only``: a point the grown footprint already covers where the robot stands
        counts only if the motion brings the footprint closer to it. Without that, a box the
        robot has come to stand next to (within the margin) would forbid every motion, including
        the one straight away from it.
        """
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        poses = self._sweep_poses(v, w, t0, t1)
        # Cheap pre-filter: only points within ``reach`` of a swept pose can be inside.
        reach = self._rim + margin + self.config.sweep_step_m
        travel = np.hypot(poses[:, 0], poses[:, 1]) + np.abs(poses[:, 2]) * self._rim
        return _zone_hits(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(poses),
                          np.cos(poses[:, 2]), np.sin(poses[:, 2]), self._boxes, margin, approaching_only,
                          travel, APPROACH_SLOPE, reach)

    # --- the check -----------------------------------------------------------------------
    def limit(self, v: float, w: float, scan: LaserScan | Sequence[LaserScan] | None, now: float,
              ignore: Sequence[np.ndarray] | None = None) -> Limit:
        """The twist to send instead of (v, w), and why. ``ignore``: polygons (base_link) whose scan
        points do not count (pack spaces at a docking goal, ``Navigator.set_dock_exempt``)."""
        if not (math.isfinite(v) and math.isfinite(w) and math.isfinite(now)):
            raise ValueError("collision monitor needs finite v, w and now")
        c = self.config
        scans = [] if scan is None else ([scan] if isinstance(scan, LaserScan) else list(scan))
        for sc in scans:
            if not isinstance(sc, LaserScan):
                raise ValueError(f"scan must be a robot.messages.LaserScan, got {type(sc).__name__}")
        if not scans:
            return Limit(0.0, 0.0, MonitorAction(STALE, "no scan received"))
        for sc in scans:
            age = now - sc.stamp
            if age > c.scan_timeout_s:
                return Limit(0.0, 0.0, MonitorAction(
                    STALE, f"{sc.frame_id} scan is {age:.2f} s old (timeout {c.scan_timeout_s:.2f} s)"))
        if v == 0.0 and w == 0.0:
            return Limit(0.0, 0.0, MonitorAction(NONE, "standing"))
        points = np.vstack([sc.points_in_base() for sc in scans] + self._remembered(scans))
        for poly in ignore or ():
            if len(points):
                points = points[~points_in_polygon(points, np.asarray(poly, dtype=float))]

        def stop_clear(sv: float, sw: float) -> tuple[bool, int]:
            n = int(self.points_in_zone(points, sv, sw, 0.0, self.stop_time(sv, sw), c.stop_margin_m,
                                        approaching_only=True).sum())
            return n < c.min_points, n

        clear, n_stop = stop_clear(v, w)
        if not clear:
            cap = self._slow_scale(v, w)
            for frac in sorted((f for f in c.speed_candidates if f <= cap), reverse=True):
                if stop_clear(v * frac, w * frac)[0]:
                    return Limit(v * frac, w * frac, MonitorAction(
                        SLOW, f"{n_stop} scan points within stopping distance at this speed; "
                              f"speed cut to {frac:.0%}"))
            return Limit(0.0, 0.0, MonitorAction(STOP, f"{n_stop} scan points in the stop zone "
                                                       f"(footprint + {c.stop_margin_m:.2f} m, swept)"))
        # Slow zone: where the robot would be from the moment it could stand still onwards.
        t_stop = self.stop_time(v, w)
        n_slow = int(self.points_in_zone(points, v, w, t_stop, t_stop + c.slow_horizon_s,
                                         c.slow_margin_m).sum())
        if n_slow >= c.min_points:
            f = self._slow_scale(v, w)
            if f < 1.0:
                return Limit(v * f, w * f, MonitorAction(SLOW, f"{n_slow} scan points in the slow zone"))
        unseen = self._unobserved_cap(v, w)
        if unseen < 1.0:
            return Limit(v * unseen, w * unseen,
                         MonitorAction(SLOW, "the footprint would sweep space no scan has seen"))
        if v < 0 and abs(v) > c.blind_reverse_speed_mps and not self._sees_behind(scans):
            f = c.blind_reverse_speed_mps / abs(v)
            return Limit(v * f, w * f,
                         MonitorAction(SLOW, "reversing where no scan looks (behind the chassis)"))
        return Limit(v, w, MonitorAction(NONE, "clear"))

    def _remembered(self, scans: list[LaserScan]) -> list[np.ndarray]:
        """Memory points not returned by the newest scan (out of view, or too close to be seen)."""
        m = self.memory
        if m is None or m.odom_pose is None or m.stamp < max(sc.stamp for sc in scans):
            return []  # the memory is not at the newest scan's pose (no observe): scans alone
        return [m.points_in_base(older_than=m.stamp)]

    def _unobserved_cap(self, v: float, w: float) -> float:
        """Speed share allowed when the footprint swept until standstill reaches unobserved cells."""
        c = self.config
        m = self.memory
        if m is None or m.odom_pose is None:
            return 1.0
        poses = self._sweep_poses(v, w, 0.0, self.stop_time(v, w))
        cs, sn = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        ox, oy = self._outline[:, 0], self._outline[:, 1]
        pts = np.column_stack([(poses[:, 0, None] + cs[:, None] * ox - sn[:, None] * oy).ravel(),
                               (poses[:, 1, None] + sn[:, None] * ox + cs[:, None] * oy).ravel()])
        if not m.unobserved(pts).any():
            return 1.0
        return twist_scale(v, w, c.unobserved_speed_mps, c.unobserved_yaw_rate_rad_s)

    def _slow_scale(self, v: float, w: float) -> float:
        return twist_scale(v, w, self.config.slow_speed_mps, self.config.slow_yaw_rate_rad_s)

    def _sees_behind(self, scans: list[LaserScan]) -> bool:
        """Does any scan have a beam pointing straight back past the chassis' rear edge?"""
        rear_x = float(self._boxes[:, 0].min())
        for sc in scans:
            sp = sc.sensor_pose
            if sp.x > rear_x:  # the sensor sits ahead of the rear edge: it must look backwards
                bearing = math.atan2(0.0 - sp.y, rear_x - 0.5 - sp.x) - sp.yaw
                rel = bearing - sc.angle_min
                a = math.atan2(math.sin(rel), math.cos(rel)) % (2 * math.pi)
                span = sc.angle_increment * (len(sc.ranges) - 1)
                if a <= span:
                    return True
            else:
                return True
        return False


def _box_samples(boxes: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points filling the (x0, x1, y0, y1) boxes, and points on their edges, ``step`` apart."""
    fill, rim = [], []
    for x0, x1, y0, y1 in boxes:
        xs = np.linspace(x0, x1, max(2, math.ceil((x1 - x0) / step) + 1))
        ys = np.linspace(y0, y1, max(2, math.ceil((y1 - y0) / step) + 1))
        gx, gy = np.meshgrid(xs, ys)
        fill.append(np.column_stack([gx.ravel(), gy.ravel()]))
        rim.append(np.vstack([np.column_stack([xs, np.full_like(xs, y0)]),
                              np.column_stack([xs, np.full_like(xs, y1)]),
                              np.column_stack([np.full_like(ys, x0), ys]),
                              np.column_stack([np.full_like(ys, x1), ys])]))
    return np.vstack(fill), np.vstack(rim)
