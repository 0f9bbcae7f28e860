"""The local-controller interface, the registry by name, and the leg sequencing all share.

Every controller follows a global path (``robot.nav.path``) leg by leg (see ``tracking``): it
stops at each cusp and lets the wheel swing before moving on, turns pivots with the wheel at
+-90 deg and zero forward speed, slows down towards every stop, and at the end corrects the yaw by
a final pivot (which leaves base_link where it is, so position and yaw are met independently).
What differs between controllers is only how a drive leg is tracked (``_drive``).

The output is a wheel set point, not only a twist: ``(wheel_speed, steering_rad)`` is what the
drives must receive. A twist cannot say "swing the wheel to 90 deg while standing still", which is
exactly what a pivot or a cusp needs. ``(v, w)`` is the twist that set point produces once the
wheel has reached its angle (for the collision monitor and for logging).

No threads, no clocks: time comes in as ``now``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.kinematics import WheelCommand, limit_wheel_command, wheel_to_twist
from robot.nav.controllers.clearance import FootprintProbe, LocalField, local_field, outline_points
from robot.nav.controllers.model import wheel_speed_from_state
from robot.nav.controllers.tracking import (
    Leg,
    Projection,
    pivot_remaining,
    project,
    remaining_along,
    split_legs,
)
from robot.nav.path import Path
from robot.params import DEFAULT_PARAMS, RobotParams

HALF_PI = math.pi / 2.0


@dataclass
class ControlOutput:
    v: float  # base_link twist the set point produces (m/s, rad/s)
    w: float
    wheel_speed: float  # rear-wheel set point for the drives (signed m/s)
    steering_rad: float  # rear-wheel angle set point (rad, within +-90 deg)
    at_goal: bool = False  # the whole path is done and the robot stands
    done_segment: bool = False  # a leg finished during this cycle
    blocked: bool = False  # no collision-free way to continue: the robot is told to stand
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class DriveContext:
    """What a controller's ``_drive`` gets for one cycle on a drive leg."""

    pose: Pose2D
    leg: Leg
    proj: Projection
    remaining: float  # m to the leg's end along the direction of travel
    v_ref: float  # speed allowed by the stop profile (>= 0, base_link)
    phi: float  # measured wheel angle
    s: float  # measured wheel speed (signed)
    field: LocalField | None
    dt: float
    final: bool  # this leg ends at the goal


COMMON_DEFAULTS: dict[str, float] = {
    "v_max": DEFAULT_PARAMS.nominal_speed_mps,  # m/s base_link cruise speed
    "v_creep": 0.03,  # m/s: slowest motion while a stop point is still ahead
    "wheel_speed_max": 0.7,  # m/s at the wheel (large steering angles need more than v)
    "decel": 0.25,  # m/s^2 used for stop profiles (half the drive's limit: lag margin)
    "stop_tol_m": 0.004,  # along-track tolerance at the goal and before pivots
    "cusp_tol_m": 0.02,  # along-track tolerance at a gear change
    "stand_speed": 0.01,  # |wheel speed| below which the robot counts as standing
    "pivot_speed_max": 0.25,  # m/s wheel speed while pivoting (w = s / l)
    "pivot_tol_rad": math.radians(1.0),  # intermediate pivots
    "steer_ready_rad": math.radians(3.0),  # wheel this close to +-90 deg before a pivot turns
    "presteer_rad": math.radians(8.0),  # wheel this close to the leg's first angle before driving
    "off_path_m": 0.5,  # farther from the leg than this: stop and report off_path
    "docking_speed": 0.12,  # m/s on the last docking_zone_m of a docking goal
    "docking_zone_m": 1.0,
    # footprint clearance below this counts as a collision: half the outline sample spacing, and
    # below the half cell the lattice planner keeps (3 cm made freshly certified plans "blocked")
    "safety_margin_m": 0.02,
    "field_radius_m": 2.2,  # half-size of the local clearance field around the robot
    "outline_spacing_m": 0.04,  # footprint outline sample spacing for clearance checks
    "final_yaw_correction": 1.0,  # 1: pivot at the end when the yaw is off by more than half the tol
    "curvature_window_m": 1.0,  # look this far ahead on the path for tight arcs ...
    "curve_radius_m": 1.5,  # ... and slow down in proportion below this radius
}

MARGIN_SLACK_M = 0.002
"""Clearance a move may lose when the robot already stands inside the safety margin (outline
sampling makes the clearance of a parallel move wobble by a few millimetres)."""

_REGISTRY: dict[str, type[Controller]] = {}


def register(cls: type[Controller]) -> type[Controller]:
    """Class decorator: make a controller available to ``make_controller`` by its ``name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    _REGISTRY[cls.name] = cls
    return cls


def available_controllers() -> list[str]:
    return sorted(_REGISTRY)


def make_controller(name: str, params: RobotParams = DEFAULT_PARAMS, **cfg: float) -> Controller:
    """A controller by registry name (``"dwa"``, ``"rpp"``, ``"mppi"``) with config overrides."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; available: {', '.join(available_controllers())}") \
            from None
    return cls(params, **cfg)


class Controller(ABC):
    name: ClassVar[str] = ""
    extra_defaults: ClassVar[dict[str, float]] = {}

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, **cfg: float) -> None:
        allowed = {**COMMON_DEFAULTS, **self.extra_defaults}
        unknown = sorted(set(cfg) - set(allowed))
        if unknown:
            raise ValueError(f"unknown {self.name} controller option(s): {', '.join(unknown)}")
        for k, v in cfg.items():
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"controller option {k} must be a finite number, got {v!r}")
        self.params = params
        self.cfg: dict[str, float] = {**allowed, **{k: float(v) for k, v in cfg.items()}}
        self.outline = FootprintProbe.build(outline_points(params, self.cfg["outline_spacing_m"]), params)
        self._margin = self.cfg["safety_margin_m"]  # this cycle's collision threshold (see compute)
        self._legs: list[Leg] | None = None
        self.goal: np.ndarray | None = None
        self.xy_tol = params.goal_xy_tolerance_m
        self.yaw_tol = params.goal_yaw_tolerance_rad
        self.docking = False
        self._reset_progress()

    # --- path ------------------------------------------------------------------------------
    def set_path(self, path: Path | np.ndarray, xy_tol: float | None = None, yaw_tol: float | None = None,
                 docking: bool = False) -> None:
        """Follow ``path`` from its start; the last pose is the goal (met to the tolerances)."""
        poses = path.poses if isinstance(path, Path) else np.asarray(path, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 4 or len(poses) == 0:
            raise ValueError(f"path must be a non-empty (N, 4) array, got shape {poses.shape}")
        self._legs = split_legs(poses)
        self.goal = poses[-1, :3].copy()
        self.xy_tol = self.params.goal_xy_tolerance_m if xy_tol is None else float(xy_tol)
        self.yaw_tol = self.params.goal_yaw_tolerance_rad if yaw_tol is None else float(yaw_tol)
        if not (self.xy_tol > 0 and self.yaw_tol > 0):
            raise ValueError("goal tolerances must be positive")
        self.docking = bool(docking)
        self._reset_progress()

    def clear_path(self) -> None:
        self._legs = None
        self.goal = None
        self._reset_progress()

    @property
    def legs(self) -> list[Leg]:
        return list(self._legs or [])

    @property
    def leg_index(self) -> int:
        return self._leg_i

    @property
    def local_plan(self) -> np.ndarray | None:
        """The trajectory this controller predicted last cycle, (M, 3), for display."""
        return self._local_plan

    def _reset_progress(self) -> None:
        self._leg_i = 0
        self._s_hint: float | None = None
        self._stopping = False
        self._leg_start = True
        self._final_checked = False
        self._last_cmd = 0.0
        self._last_now: float | None = None
        self._local_plan: np.ndarray | None = None
        self._leg_reset()

    def _leg_reset(self) -> None:  # noqa: B027  (an optional hook, empty by default)
        """Hook for controllers that keep per-leg state (e.g. MPPI's warm start)."""

    # --- the cycle -----------------------------------------------------------------------
    def compute(self, pose: Pose2D, v: float, w: float, steering_rad: float, costmap_or_lethal: object,
                now: float) -> ControlOutput:
        """One control cycle: the set point for the drives given the measured state."""
        vals = (pose.x, pose.y, pose.yaw, v, w, steering_rad, now)
        if not all(math.isfinite(a) for a in vals):
            raise ValueError(f"controller input is not finite: {vals}")
        first = self._last_now is None
        dt = 0.05 if first else min(max(now - self._last_now, 0.0), 0.25)
        self._last_now = now
        if self._legs is None or self.goal is None:
            return self._stand(steering_rad, info={"reason": "no path"})
        local = local_field(costmap_or_lethal, pose.x, pose.y, self.cfg["field_radius_m"])
        self._margin = self._collision_margin(pose, local)
        s_now = wheel_speed_from_state(v, w, steering_rad, self.params.wheelbase_m)
        if first:
            self._last_cmd = s_now  # ramp from what the wheel does now
        done_segment = False
        for _ in range(len(self._legs) + 3):
            if self._leg_i >= len(self._legs):
                if not self._final_checked:
                    self._final_checked = True
                    yaw_err = wrap_angle(float(self.goal[2]) - pose.yaw)
                    if self.cfg["final_yaw_correction"] > 0 and abs(yaw_err) > 0.5 * self.yaw_tol:
                        ends = np.array([[pose.x, pose.y, pose.yaw], [pose.x, pose.y, pose.yaw + yaw_err]])
                        self._legs.append(Leg("pivot", math.copysign(1.0, yaw_err), ends, np.zeros(1),
                                              yaw_err))
                        continue
                out = self._stand(steering_rad, info=self._goal_errors(pose))
                out.at_goal = abs(s_now) < self.cfg["stand_speed"]
                out.done_segment = done_segment
                return out
            leg = self._legs[self._leg_i]
            if leg.kind == "pivot":
                out = self._pivot(pose, leg, steering_rad, s_now, local, dt)
            else:
                out = self._drive_leg(pose, leg, steering_rad, s_now, local, dt)
            if out is None:
                self._leg_i += 1
                self._s_hint = None
                self._stopping = False
                self._leg_start = True
                self._last_cmd = 0.0
                self._leg_reset()
                done_segment = True
                continue
            out.done_segment = done_segment
            out.info.setdefault("leg", self._leg_i)
            out.info.setdefault("legs", len(self._legs))
            return out
        return self._stand(steering_rad, info={"reason": "leg sequencing did not settle"})

    # --- helpers -------------------------------------------------------------------------
    def _collision_margin(self, pose: Pose2D, local: LocalField | None) -> float:
        """Footprint clearance below which a pose counts as a collision in this cycle.

        The safety margin; but when the robot already stands closer than that (the collision
        monitor let it approach a box no plan knew, or a planner accepted a start its half-cell
        check allows), a few millimetres less than its present clearance: a move that does not
        come closer is allowed, or the robot could never back away from where it stands.
        """
        margin = self.cfg["safety_margin_m"]
        if local is None:
            return margin
        here = float(local.clearance(np.array([[pose.x, pose.y, pose.yaw]]), self.outline)[0])
        return min(margin, here - MARGIN_SLACK_M)

    def _goal_errors(self, pose: Pose2D) -> dict[str, Any]:
        g = self.goal
        assert g is not None
        return {"xy_error": math.hypot(g[0] - pose.x, g[1] - pose.y),
                "yaw_error": abs(wrap_angle(float(g[2]) - pose.yaw))}

    def _output(self, s: float, phi: float, blocked: bool = False, info: dict | None = None) -> ControlOutput:
        cmd = limit_wheel_command(WheelCommand(s, phi), self.params)
        v, w = wheel_to_twist(cmd.speed_mps, cmd.steering_rad, self.params)
        if abs(cmd.speed_mps) < 1e-12:
            v, w = 0.0, 0.0
        self._last_cmd = cmd.speed_mps
        return ControlOutput(v, w, cmd.speed_mps, cmd.steering_rad, blocked=blocked, info=info or {})

    def _stand(self, phi: float, blocked: bool = False, info: dict | None = None) -> ControlOutput:
        return self._output(0.0, phi, blocked, info)

    def _ramp(self, s_cmd: float, dt: float) -> float:
        """Limit the change of the commanded wheel speed to the acceleration limit."""
        step = self.params.max_accel_mps2 * max(dt, 1e-3)
        return min(max(s_cmd, self._last_cmd - step), self._last_cmd + step)

    def _pivot(self, pose: Pose2D, leg: Leg, phi: float, s_now: float, local: LocalField | None,
               dt: float) -> ControlOutput | None:
        rem = pivot_remaining(leg, pose.yaw)
        last = self._leg_i == len(self._legs or []) - 1
        tol = 0.4 * self.yaw_tol if last else self.cfg["pivot_tol_rad"]
        if abs(rem) <= tol or self._stopping:
            self._stopping = True
            if abs(s_now) < self.cfg["stand_speed"]:
                return None
            return self._stand(phi, info={"mode": "pivot-stop"})
        # wheel at +-90 deg: take the side nearer the wheel's present angle
        phi_t = HALF_PI if phi >= 0.0 else -HALF_PI
        if local is not None:
            n = max(2, int(abs(rem) / math.radians(2.0)) + 1)
            yaws = pose.yaw + np.linspace(0.0, rem, n)
            sweep = np.column_stack([np.full(n, pose.x), np.full(n, pose.y), yaws])
            if float(local.clearance(sweep, self.outline).min()) < self._margin:
                return self._stand(phi_t, blocked=True,
                                   info={"mode": "pivot", "reason": "pivot sweep collides"})
        if abs(phi - phi_t) > self.cfg["steer_ready_rad"]:
            return self._stand(phi_t, info={"mode": "pivot-steer"})
        l = self.params.wheelbase_m
        alpha = 0.5 * self.params.max_accel_mps2 / l  # rad/s^2 braking on the pivot
        w_max = self.cfg["pivot_speed_max"] / l
        w_min = self.cfg["v_creep"] / l
        w_des = min(w_max, max(w_min, math.sqrt(2.0 * alpha * max(abs(rem) - 0.5 * tol, 0.0))))
        w_des = math.copysign(w_des, rem)
        s = -w_des * l / math.sin(phi_t)  # w = -s sin(phi) / l
        s = self._ramp(s, dt)
        self._local_plan = np.array([[pose.x, pose.y, pose.yaw], [pose.x, pose.y, pose.yaw + rem]])
        return self._output(s, phi_t, info={"mode": "pivot", "remaining_rad": rem})

    def _drive_leg(self, pose: Pose2D, leg: Leg, phi: float, s_now: float, local: LocalField | None,
                   dt: float) -> ControlOutput | None:
        legs = self._legs or []
        nxt = legs[self._leg_i + 1] if self._leg_i + 1 < len(legs) else None
        final = nxt is None or all(lg.kind == "pivot" for lg in legs[self._leg_i + 1:])
        tol = self.cfg["cusp_tol_m"] if (nxt is not None and nxt.kind == "drive") else self.cfg["stop_tol_m"]
        if self._s_hint is None:  # first look at this leg: search all of it
            proj = project(leg, pose.x, pose.y, 0.0, back_m=0.0, ahead_m=leg.length + 1.0)
        else:
            proj = project(leg, pose.x, pose.y, self._s_hint)
        self._s_hint = proj.s
        rem = remaining_along(leg, pose.x, pose.y, proj.s)
        if self._stopping or rem <= tol:
            self._stopping = True
            if abs(s_now) < self.cfg["stand_speed"]:
                return None
            return self._stand(phi, info={"mode": "stop", "remaining_m": rem})
        if proj.distance > self.cfg["off_path_m"]:
            return self._stand(phi, blocked=True, info={"mode": "off_path", "reason": "off path",
                                                        "off_path": True, "distance_m": proj.distance})
        v_ref = min(self.cfg["v_max"],
                    self.cfg["v_creep"] + math.sqrt(2.0 * self.cfg["decel"] * max(rem - tol, 0.0)))
        if self.docking and final and rem < self.cfg["docking_zone_m"]:
            v_ref = min(v_ref, self.cfg["docking_speed"])
        kappa = _curvature_ahead(leg, proj.s, self.cfg["curvature_window_m"])
        if kappa * self.cfg["curve_radius_m"] > 1.0:  # tight arcs ahead: slow down in time
            v_ref = max(v_ref / (kappa * self.cfg["curve_radius_m"]), min(v_ref, self.cfg["v_creep"]))
        ctx = DriveContext(pose, leg, proj, rem, v_ref, phi, s_now, local, dt, final)
        s_cmd, phi_cmd, blocked, info = self._drive(ctx)
        info.update({"remaining_m": rem, "lateral_m": proj.lateral, "v_ref": v_ref})
        if blocked:
            return self._stand(phi_cmd, blocked=True, info=info)
        if self._leg_start:
            if abs(phi_cmd - phi) > self.cfg["presteer_rad"] and abs(s_now) < 0.05:
                info["mode"] = "presteer"
                return self._stand(phi_cmd, info=info)
            self._leg_start = False
        return self._output(self._ramp(s_cmd, dt), phi_cmd, info=info)

    def _path_block_distance(self, ctx: DriveContext, ahead_m: float) -> float:
        """Arc length ahead on the leg to its first pose whose footprint collides (inf: none)."""
        if ctx.field is None:
            return math.inf
        leg = ctx.leg
        i0 = max(ctx.proj.index, 0)
        i1 = int(np.searchsorted(leg.arc, ctx.proj.s + ahead_m)) + 1
        poses = leg.poses[i0:i1:2]
        if len(poses) == 0:
            return math.inf
        c = ctx.field.clearance(poses, self.outline)
        bad = np.flatnonzero(c < self._margin)
        if len(bad) == 0:
            return math.inf
        return max(float(leg.arc[i0 + 2 * bad[0]] - ctx.proj.s), 0.0)

    @abstractmethod
    def _drive(self, ctx: DriveContext) -> tuple[float, float, bool, dict[str, Any]]:
        """Track a drive leg: return (wheel speed, wheel angle, blocked, info)."""


def _curvature_ahead(leg: Leg, s: float, window_m: float) -> float:
    """Largest |d yaw / d s| of the leg on [s, s + window_m] (1/m), over 0.2 m chords."""
    arc = leg.arc
    i0 = int(np.searchsorted(arc, s))
    i1 = int(np.searchsorted(arc, s + window_m)) + 1
    seg = leg.poses[i0:i1]
    a = arc[i0:i1]
    if len(seg) < 3:
        return 0.0
    j = np.searchsorted(a, a + 0.2)
    j = np.minimum(j, len(a) - 1)
    ds = a[j] - a
    ok = ds > 0.1
    if not ok.any():
        return 0.0
    return float(np.max(np.abs(seg[j[ok], 2] - seg[ok, 2]) / ds[ok]))
