"""Model predictive path integral control over the TRUE tricycle model of the forklift.

Nav2's MPPI offers an "Ackermann" motion model that only bounds the turning radius: the
curvature may jump from one step to the next. On this robot the curvature is set by the rear
wheel's angle, which moves at 60 deg/s, so such a controller plans arcs the robot cannot enter in
time. Here the steering angle is part of the state and its rate is a hard limit inside every
rollout (``model.rollout``); the controls are the drives' own set points, wheel speed and wheel
angle, so what is optimised is exactly what is sent.

Each cycle: K noisy copies of the warm-started nominal control sequence (T steps) are rolled
out; each rollout is scored on distance and heading to the path at every step, progress along
the leg, the distance to the leg's end when it is within reach, footprint clearance (a contact
is a large cost), speed above the stop profile, and steering effort; the nominal sequence moves
to the exponentially weighted (temperature ``lambda``) average of the samples. The first control
is sent, the sequence is shifted for the next cycle. Sampling uses a seeded generator, so runs
are reproducible. Cusps, pivots and the final yaw are the shared leg logic's job (``base``).

Where it stands against ``rpp`` (the default): comparable final errors at about 8x the compute
(``benchmarks/bench_controllers.py``); its strength is bending around small obstacles near the
path within the planner's corridor.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from robot.geometry import wrap_angles
from robot.nav.controllers.base import Controller, DriveContext, register
from robot.nav.controllers.model import rollout
from robot.nav.controllers.tracking import point_at, project_many


@register
class Mppi(Controller):
    name: ClassVar[str] = "mppi"
    extra_defaults: ClassVar[dict[str, float]] = {
        "samples": 128,
        "horizon_s": 2.0,
        "dt_s": 0.1,
        "temperature": 0.3,
        "sigma_speed": 0.08,  # m/s wheel speed noise
        "sigma_steer": 0.25,  # rad wheel angle noise
        "phi_drive_max_rad": math.radians(80.0),
        "w_path": 100.0,
        "w_heading": 3.0,
        "w_progress": 6.0,
        "w_goal": 20.0,
        "w_speed": 20.0,
        "w_clear": 2.0,
        "w_collision": 1000.0,
        "w_steer_rate": 0.5,
        "clear_safe_m": 0.25,
        "seed": 7.0,
    }

    def _leg_reset(self) -> None:
        self._u: np.ndarray | None = None
        if not hasattr(self, "_rng"):
            self._rng = np.random.default_rng(int(self.cfg["seed"]))

    def _prior(self, ctx: DriveContext, steps: int) -> np.ndarray:
        """A pure-pursuit guess: wheel angle for the arc to a point 0.6 m ahead, at v_ref."""
        p = ctx.pose
        tx, ty, _ = point_at(ctx.leg, ctx.proj.s + 0.6)
        dx, dy = tx - p.x, ty - p.y
        xl = math.cos(p.yaw) * dx + math.sin(p.yaw) * dy
        yl = -math.sin(p.yaw) * dx + math.cos(p.yaw) * dy
        kappa = 2.0 * yl / max(xl * xl + yl * yl, 1e-6)
        phi = math.atan(-self.params.wheelbase_m * kappa)
        u = np.empty((steps, 2))
        u[:, 0] = ctx.v_ref / max(math.cos(phi), 0.3)
        u[:, 1] = phi
        return u

    def _drive(self, ctx: DriveContext) -> tuple[float, float, bool, dict[str, Any]]:
        c = self.cfg
        prm = self.params
        steps = max(2, round(c["horizon_s"] / c["dt_s"]))
        k = int(c["samples"])
        pmax = c["phi_drive_max_rad"]
        if self._u is None or len(self._u) != steps:
            self._u = self._prior(ctx, steps)
        u = self._u
        # samples: noise around the nominal; the last eighth around the pure-pursuit prior
        eps = self._rng.standard_normal((k, steps, 2)) * np.array([c["sigma_speed"], c["sigma_steer"]])
        base = np.broadcast_to(u, (k, steps, 2)).copy()
        n_prior = max(1, k // 8)
        base[-n_prior:] = self._prior(ctx, steps)
        eps[0] = 0.0  # the nominal itself
        ctrl = base + eps
        speed_cap = min(c["wheel_speed_max"], ctx.v_ref / max(math.cos(pmax), 0.1))
        ctrl[..., 0] = np.clip(ctrl[..., 0], 0.0, speed_cap)
        ctrl[..., 1] = np.clip(ctrl[..., 1], -pmax, pmax)
        direction = ctx.leg.direction
        p = ctx.pose
        x0 = (p.x, p.y, p.yaw, ctx.phi, ctx.s)
        traj = rollout(x0, direction * ctrl[..., 0], ctrl[..., 1], c["dt_s"], prm)
        flat = traj.reshape(-1, 5)
        # path terms at every step
        s0 = ctx.proj.s
        reach = max(ctx.v_ref, abs(ctx.s)) * c["horizon_s"] + 0.4
        s_all, d_all, yaw_all = project_many(ctx.leg, flat[:, :2], s0 - 0.3, s0 + reach)
        d_all = d_all.reshape(k, steps)
        head = np.abs(wrap_angles(flat[:, 2] - yaw_all)).reshape(k, steps)
        cost = c["w_path"] * (d_all**2).mean(axis=1) * 10.0 + c["w_heading"] * (head**2).mean(axis=1)
        s_end = s_all.reshape(k, steps)[:, -1]
        rem_arc = max(ctx.leg.length - s0, 0.0)
        cost -= c["w_progress"] * np.clip(s_end - s0, -1.0, rem_arc) / max(ctx.v_ref * c["horizon_s"], 0.05)
        v_base = np.abs(traj[..., 4]) * np.cos(traj[..., 3])
        cost += c["w_speed"] * (np.maximum(v_base - ctx.v_ref, 0.0) ** 2).mean(axis=1)
        cost += c["w_steer_rate"] * (np.diff(ctrl[..., 1], axis=1) ** 2).sum(axis=1)
        if ctx.remaining < reach:
            e = ctx.leg.end
            dg = np.hypot(traj[..., 0] - e[0], traj[..., 1] - e[1])
            j = np.argmin(dg, axis=1)
            rows = np.arange(k)
            cost += c["w_goal"] * (dg[rows, j] + 0.3 * np.abs(wrap_angles(traj[rows, j, 2] - e[2])))
        hit_any = np.zeros(k, dtype=bool)
        clr_min = np.full(k, 1.0)
        first = np.full(k, steps)
        if ctx.field is not None:
            clr = ctx.field.clearance(flat, self.outline).reshape(k, steps)
            hit = clr < self._margin
            hit_any = hit.any(axis=1)
            clr_min = clr.min(axis=1)
            cost += c["w_clear"] * (np.maximum(0.0, c["clear_safe_m"] - clr) / c["clear_safe_m"]).mean(axis=1)
            # a contact costs more the sooner it comes
            first = np.where(hit_any, np.argmax(hit, axis=1), steps)
            cost += c["w_collision"] * hit_any * (1.0 - first / steps)
        info: dict[str, Any] = {"mode": "mppi", "samples": k, "colliding": int(hit_any.sum())}
        if hit_any.all():
            t_hit = (int(first.min()) + 1) * c["dt_s"]
            if t_hit <= abs(ctx.s) / c["decel"] + 0.5:
                self._u = None
                info["reason"] = "every sample collides"
                return 0.0, ctx.phi, True, info
        beta = float(cost.min())
        wts = np.exp(-(cost - beta) / c["temperature"])
        wts /= wts.sum()
        new_u = np.tensordot(wts, ctrl, axes=(0, 0))
        # re-run the averaged sequence: if it collides early, fall back to the best sample
        check = rollout((p.x, p.y, p.yaw, ctx.phi, ctx.s), direction * new_u[None, :, 0], new_u[None, :, 1],
                        c["dt_s"], prm)[0]
        if ctx.field is not None:
            cc = ctx.field.clearance(check, self.outline)
            if np.any(cc[: max(2, steps // 2)] < self._margin):
                best = int(np.argmin(cost))
                new_u = ctrl[best].copy()
                check = traj[best]
        self._local_plan = check[:, :3]
        s_cmd, phi_cmd = float(new_u[0, 0]), float(new_u[0, 1])
        self._u = np.vstack([new_u[1:], new_u[-1:]])
        info.update({"cost": beta, "clearance_m": float(clr_min[int(np.argmin(cost))])})
        return direction * s_cmd, phi_cmd, False, info
