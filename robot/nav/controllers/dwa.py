"""The dynamic window approach adapted to the rear-steered forklift.

Classic DWA (Fox, Burgard, Thrun 1997) samples the twists reachable within one acceleration
window. For this robot the binding limit is not the acceleration but the steering: the wheel moves
at most 60 deg/s, so the window is a box in wheel coordinates: base_link speeds reachable within
the acceleration limit times ``window_s``, and wheel angles within the steering rate times
``window_s`` of the present angle (and the working range). Each candidate is the wheel set point
``(s, phi)`` for a twist ``(v, w)`` (``robot.kinematics``), held over the horizon and rolled out
with the lagging tricycle model, so the rollout shows what the robot will really do while the
wheel swings. Candidates whose real footprint hits a lethal cell are discarded; the rest are
scored on distance to the path, heading error, progress along the leg, distance to the leg's end
when it is in reach, clearance, and steering effort.

Thesis 6.2.1: TrajectoryPlannerROS lost to DWA on the real forklift; both sampled twists as for a
differential drive, with no steering state, so a sampled twist was assumed to act at once while
the wheel was still swinging. Here the swing is in every rollout. A contact late in the horizon
only costs (the command is re-chosen every cycle); a contact before the robot could stop makes
the candidate inadmissible. While standing, the whole steering range is in the window: the wheel
can swing before the robot moves, and the rollout shows that.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from robot.geometry import wrap_angles
from robot.nav.controllers.base import Controller, DriveContext, register
from robot.nav.controllers.model import rollout
from robot.nav.controllers.tracking import project_many


@register
class DynamicWindow(Controller):
    name: ClassVar[str] = "dwa"
    extra_defaults: ClassVar[dict[str, float]] = {
        "window_s": 0.5,
        "horizon_s": 2.0,
        "dt_s": 0.1,
        "n_speed": 5,
        "n_steer": 19,
        "phi_drive_max_rad": math.radians(80.0),
        "w_path": 12.0,
        "w_heading": 2.0,
        "w_progress": 3.0,
        "w_goal": 6.0,
        "w_clear": 1.0,
        "w_steer": 0.2,
        "clear_safe_m": 0.3,
        "stop_lag_s": 0.4,
        "proximity_m": 0.3,
        "w_late_hit": 4.0,
    }

    def _drive(self, ctx: DriveContext) -> tuple[float, float, bool, dict[str, Any]]:
        c = self.cfg
        prm = self.params
        tw = c["window_s"]
        v_now = abs(ctx.s) * math.cos(ctx.phi)
        v_ref = ctx.v_ref
        if ctx.field is not None:  # slow down in tight places (less tracking error from the lag)
            now_pose = np.array([[ctx.pose.x, ctx.pose.y, ctx.pose.yaw]])
            here = float(ctx.field.clearance(now_pose, self.outline)[0])
            if here < c["proximity_m"]:
                v_ref = max(v_ref * max(0.3, here / c["proximity_m"]), min(v_ref, c["v_creep"]))
        v_lo = max(0.0, v_now - prm.max_accel_mps2 * tw)
        v_hi = max(min(v_ref, v_now + prm.max_accel_mps2 * tw), min(v_ref, c["v_creep"]))
        v_lo = min(v_lo, v_hi)
        speeds = np.unique(np.linspace(v_lo, v_hi, int(c["n_speed"])))
        if v_hi > 0.0:
            speeds = speeds[speeds > 0.0]  # standing still is never chosen while v_ref > 0
        pmax = c["phi_drive_max_rad"]
        reach = prm.steering_rate_rad_s * tw
        if abs(ctx.s) < c["stand_speed"] * 3:  # standing: any angle is reachable (the rollout
            reach = 2.0 * pmax                  # shows the wheel swinging before the robot moves)
        p_lo, p_hi = max(ctx.phi - reach, -pmax), min(ctx.phi + reach, pmax)
        if p_lo > p_hi:  # wheel outside the driving range (e.g. after a pivot): come back into it
            p_lo = p_hi = min(max(ctx.phi, -pmax), pmax)
        steers = np.linspace(p_lo, p_hi, int(c["n_steer"]))
        vv, pp = np.meshgrid(speeds, steers, indexing="ij")
        vv, pp = vv.ravel(), pp.ravel()
        ss = ctx.leg.direction * vv / np.maximum(np.cos(pp), 1e-3)
        ss = np.clip(ss, -c["wheel_speed_max"], c["wheel_speed_max"])
        steps = max(2, round(c["horizon_s"] / c["dt_s"]))
        p = ctx.pose
        traj = rollout((p.x, p.y, p.yaw, ctx.phi, ctx.s), np.repeat(ss[:, None], steps, axis=1), pp[:, None],
                       c["dt_s"], prm)
        k = len(ss)
        if ctx.field is not None:
            clr_t = ctx.field.clearance(traj.reshape(-1, 5), self.outline).reshape(k, steps)
        else:
            clr_t = np.full((k, steps), 1.0)
        # admissible: no contact before the robot could have stopped (brake time plus a lag margin);
        # a contact later in the horizon only costs, since the command is re-chosen every cycle
        hit = clr_t < self._margin
        t_hit = np.where(hit.any(axis=1), (np.argmax(hit, axis=1) + 1) * c["dt_s"], np.inf)
        t_stop = np.abs(ss) / c["decel"] + c["stop_lag_s"]
        valid = t_hit > np.minimum(t_stop, c["horizon_s"] - 1e-9)
        before_hit = np.cumsum(hit, axis=1) == 0  # steps before the first contact
        clr = np.where(before_hit, clr_t, np.inf).min(axis=1)
        clr = np.where(np.isfinite(clr), clr, clr_t[:, 0])
        late_hit = np.isfinite(t_hit) & valid
        moving = np.abs(ss) > 1e-9
        n_ok = int(np.count_nonzero(valid & moving))
        info: dict[str, Any] = {"mode": "dwa", "candidates": k, "valid": n_ok}
        if not np.any(valid & moving):
            info["reason"] = "no collision-free candidate"
            return 0.0, ctx.phi, True, info
        # path terms at the end point and halfway
        s0 = ctx.proj.s
        reach_m = max(v_ref, v_now) * c["horizon_s"] + 0.3
        ends = traj[:, -1, :]
        qs = [steps // 4, steps // 2, (3 * steps) // 4, steps - 1]
        pts = traj[:, qs, :2].transpose(1, 0, 2).reshape(-1, 2)
        s_all, d_all, yaw_all = project_many(ctx.leg, pts, s0 - 0.3, s0 + reach_m)
        s_end, d_end, yaw_end = s_all[-k:], d_all[-k:], yaw_all[-k:]
        d_mid = d_all[:-k].reshape(3, k).sum(axis=0) / 1.5
        heading = np.abs(wrap_angles(ends[:, 2] - yaw_end))
        rem_arc = max(ctx.leg.length - s0, 0.0)
        progress = np.clip(s_end - s0, -1.0, rem_arc) / max(v_ref * c["horizon_s"], 0.05)
        cost = (c["w_path"] * (d_end + 0.5 * d_mid) + c["w_heading"] * heading - c["w_progress"] * progress
                + c["w_clear"] * np.maximum(0.0, c["clear_safe_m"] - clr) / c["clear_safe_m"]
                + c["w_steer"] * np.abs(pp - ctx.phi) / max(reach, 1e-6)
                + c["w_late_hit"] * late_hit * (1.0 - np.where(late_hit, t_hit, 0.0) / c["horizon_s"]))
        if ctx.remaining < reach_m:
            e = ctx.leg.end
            dg = np.hypot(traj[:, :, 0] - e[0], traj[:, :, 1] - e[1])
            j = np.argmin(dg, axis=1)
            rows = np.arange(k)
            cost += c["w_goal"] * (dg[rows, j] + 0.3 * np.abs(wrap_angles(traj[rows, j, 2] - e[2])))
        cost[~valid] = np.inf
        if v_ref > 0.0:
            cost[~moving] = np.inf  # standing still makes no progress; blocked is reported above
        best = int(np.argmin(cost))
        self._local_plan = traj[best, :, :3]
        info.update({"clearance_m": float(clr[best]), "cost": float(cost[best])})
        return float(ss[best]), float(pp[best]), False, info
