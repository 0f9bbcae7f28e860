"""Regulated pure pursuit for the rear-steered forklift, aware of its slow steering.

Why pure pursuit suits this robot better than a sampling optimiser as the default tracker: the
lattice planner already delivers kinematically feasible paths (cusps, pivots, the footprint
checked), so the local job is precise, repeatable tracking to +-5 cm, not re-planning. base_link
(the fixed front axle) moves like a unicycle, so the pursuit circle through the lookahead point is
exact for it in both directions of travel, and the wheel angle for a curvature is
``atan(-l * kappa)`` forward and reverse alike. It is deterministic (no sampling noise on a wheel
that needs 1.5 s for 90 deg), costs microseconds, and needs few parameters.

Regulations on top of the classic law (Macenski et al.'s curvature and proximity regulation,
plus one this robot needs):
- curvature: slow down on tight arcs;
- steering lag: if the wheel is far from the angle the arc needs, drive slower (or stand and let it
  swing) so the robot does not travel a long way on the wrong curvature;
- obstacles: slow near obstacles and stop short of the first pose on the path ahead whose real
  footprint collides (then ``blocked`` is reported and the navigator replans);
- stop profile: handled by the shared leg logic (cusps, pivots, goal).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from robot.nav.controllers.base import Controller, DriveContext, register
from robot.nav.controllers.model import rollout
from robot.nav.controllers.tracking import point_at


@register
class RegulatedPurePursuit(Controller):
    name: ClassVar[str] = "rpp"
    extra_defaults: ClassVar[dict[str, float]] = {
        "lookahead_time_s": 1.2,
        "lookahead_min_m": 0.3,
        "lookahead_max_m": 0.9,
        "min_radius_m": 0.8,  # curvature regulation starts below this turning radius
        "phi_drive_max_rad": math.radians(80.0),
        "lag_hold_rad": math.radians(35.0),  # stand and let the wheel swing beyond this error
        "lag_resume_rad": math.radians(8.0),
        "lag_slow_rad": math.radians(45.0),
        "proximity_m": 0.3,  # slow down when the footprint is closer than this to an obstacle
        "check_ahead_m": 1.5,
        "rollout_s": 1.0,
    }

    def _leg_reset(self) -> None:
        self._holding = False

    def _drive(self, ctx: DriveContext) -> tuple[float, float, bool, dict[str, Any]]:
        c = self.cfg
        l = self.params.wheelbase_m
        speed = max(abs(ctx.s), 0.1)
        ld = min(max(c["lookahead_time_s"] * speed, c["lookahead_min_m"]), c["lookahead_max_m"])
        tx, ty, _ = point_at(ctx.leg, ctx.proj.s + ld)
        p = ctx.pose
        dx, dy = tx - p.x, ty - p.y
        cy, sy = math.cos(p.yaw), math.sin(p.yaw)
        xl, yl = cy * dx + sy * dy, -sy * dx + cy * dy
        kappa = 2.0 * yl / max(xl * xl + yl * yl, 1e-6)
        phi_cmd = math.atan(-l * kappa)
        phi_cmd = min(max(phi_cmd, -c["phi_drive_max_rad"]), c["phi_drive_max_rad"])
        v = ctx.v_ref
        info: dict[str, Any] = {"mode": "track", "lookahead_m": ld, "kappa": kappa}
        # curvature regulation
        if abs(kappa) * c["min_radius_m"] > 1.0:
            v = max(v / (abs(kappa) * c["min_radius_m"]), c["v_creep"])
        # steering-lag regulation with hysteresis
        err = abs(phi_cmd - ctx.phi)
        if self._holding and err < c["lag_resume_rad"]:
            self._holding = False
        elif not self._holding and err > c["lag_hold_rad"]:
            self._holding = True
        if self._holding:
            info["mode"] = "wait-steer"
            return 0.0, phi_cmd, False, info
        v = max(v * max(0.25, 1.0 - err / c["lag_slow_rad"]), min(c["v_creep"], v))
        # obstacles: the path ahead, then the actual arc with the wheel's lag
        d_block = self._path_block_distance(ctx, c["check_ahead_m"])
        info["block_distance_m"] = d_block
        if math.isfinite(d_block):
            v = min(v, math.sqrt(2.0 * c["decel"] * max(d_block - 0.15, 0.0)))
            if v < 0.5 * c["v_creep"] and d_block < 0.2:
                info["reason"] = "path blocked"
                return 0.0, phi_cmd, True, info
        s_cmd = ctx.leg.direction * v / max(math.cos(phi_cmd), 1e-3)
        s_cmd = math.copysign(min(abs(s_cmd), c["wheel_speed_max"]), s_cmd)
        if ctx.field is not None and abs(s_cmd) > 0:
            steps = max(2, int(c["rollout_s"] / 0.1))
            traj = rollout((p.x, p.y, p.yaw, ctx.phi, ctx.s), np.full((1, steps), s_cmd),
                           np.full((1, steps), phi_cmd), 0.1, self.params)[0]
            clr = ctx.field.clearance(traj, self.outline)
            self._local_plan = traj[:, :3]
            hit = np.flatnonzero(clr < self._margin)
            if len(hit):
                t_hit = 0.1 * (hit[0] + 1)
                s_cmd *= min(1.0, t_hit / c["rollout_s"]) ** 2
                if t_hit <= 0.3:
                    info["reason"] = "arc collides"
                    return 0.0, phi_cmd, True, info
            cmin = float(clr.min())
            if cmin < c["proximity_m"]:
                s_cmd *= max(0.35, cmin / c["proximity_m"])
            info["clearance_m"] = cmin
        return s_cmd, phi_cmd, False, info
