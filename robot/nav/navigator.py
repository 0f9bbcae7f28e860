"""The navigator (the move_base role): one goal at a time, plan, follow, replan, recover, finish.

The runtime calls ``update`` once per control cycle with the pose in the map frame, the measured
twist and wheel angle, and the newest scan; it gets back the wheel set point for the drives and
the navigation state. Nothing here sleeps or reads a clock: time comes in as ``now``.

States: idle -> planning -> following -> succeeded | aborted(reason) | canceled, with recovering
(clear the costmap, back up, wait; bounded) between, and paused on request. Why each rule:
- Planning runs in a worker thread (``ThreadPoolExecutor``; the planners' numba kernels release
  the GIL), so the control loop keeps its 20 Hz; the robot stands while it waits. A plan that
  exceeds its budget is abandoned with a reason. ``synchronous=True`` plans inside ``update``
  for deterministic fast simulations; ``last_plan_wall_s`` tells the caller how long it took.
- A path blocked by something not on the map (the costmap is fed from the scans) makes the
  controller stop and report ``blocked``; after ``blocked_replan_s`` the navigator replans around
  it. If no plan is found it recovers a bounded number of times before it aborts.
- The goal counts as reached only within the tolerance, measured on the pose it is given; if the
  controller stops short, a fine-positioning manoeuvre (pivot-straight-pivot, footprint checked)
  closes the gap.
- The collision monitor may only slow down or stop what the controller commands; an e-stop
  overrides everything (zero speed, this cycle, whatever the state).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot.footprint import circumscribed_radius
from robot.geometry import Pose2D, wrap_angle
from robot.grid import OccupancyGrid, cells_near_polygon
from robot.messages import LaserScan
from robot.nav.collision import FootprintChecker
from robot.nav.controllers import Controller, ControlOutput, make_controller
from robot.nav.path import FORWARD, Path
from robot.nav.recovery import escape_path, fine_positioning_path, fine_positioning_paths, path_is_free
from robot.navstate import TERMINAL, AbortReason, NavState
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass
class NavigatorConfig:
    plan_budget_s: float = 2.0  # a plan taking longer is abandoned
    synchronous: bool = False  # plan inside update() (deterministic simulation)
    blocked_replan_s: float = 1.0  # controller blocked this long: replan
    max_replans: int = 6  # replans for blocked paths per goal before recovering
    max_recoveries: int = 3  # recovery actions per goal before aborting
    recoveries: tuple[str, ...] = ("clear", "backup", "wait")  # cycled in this order
    backup_m: float = 0.3
    wait_s: float = 2.0
    recovery_timeout_s: float = 15.0
    stuck_s: float = 10.0  # no motion while following this long: stuck
    stuck_motion_m: float = 0.03
    stuck_rotation_rad: float = math.radians(3.0)
    localization_abort_s: float = 3.0  # localization lost this long: abort
    monitor_stop_abort_s: float = 8.0  # collision monitor holding the robot this long: recover
    max_fine_attempts: int = 2
    wall_halo_cells: int = 1  # scan marks this close to a mapped wall are ignored (0: keep all)
    # Plans keep this much more room from obstacles the map does not know than the planner's own
    # check does, so the collision monitor's stop zone (5 cm around the footprint) does not halt
    # the robot on a plan that brushes a box; 0 turns it off. Marks near the robot stay as they are
    # so it can always plan its way off an obstacle it already stands close to.
    unmapped_clearance_m: float = 0.10
    # A goal given before any scan has reached the costmap (right after start-up) waits this long
    # for one before planning on the map alone: a plan made blind brushes the boxes the first
    # scan would have shown, and the robot then has to back away from them (0: never wait).
    first_scan_wait_s: float = 1.0
    # The navigator's own manoeuvres (the escape/back-up move, fine positioning) are exact short
    # paths of pivots and straights; this controller drives them whatever controller follows the
    # plans ("" : that one). Sampling controllers optimise a cost over rollouts, not the
    # geometry: on a 30 cm escape beside a box DWA swung the wheel between -62 and +80 deg for
    # 15 s without moving; the path tracker drives such a path exactly.
    maneuver_controller: str = "rpp"
    # While following, every path_check_s the next path_check_ahead_m of the plan are checked
    # against what the sensors have added since (with the unmapped clearance, as a new plan
    # would be): a box that now stands on or beside the plan triggers a replan early, before a
    # controller that leaves the path (DWA, MPPI) squeezes past it (0: no check).
    path_check_s: float = 0.5
    path_check_ahead_m: float = 4.0
    xy_tolerance_m: float = DEFAULT_PARAMS.goal_xy_tolerance_m
    yaw_tolerance_rad: float = DEFAULT_PARAMS.goal_yaw_tolerance_rad

    def __post_init__(self) -> None:
        for name in ("plan_budget_s", "blocked_replan_s", "wait_s", "recovery_timeout_s", "stuck_s",
                     "localization_abort_s", "monitor_stop_abort_s", "xy_tolerance_m", "yaw_tolerance_rad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"navigator config {name} must be a positive number, got {v!r}")
        for name in ("first_scan_wait_s", "unmapped_clearance_m", "path_check_s", "path_check_ahead_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"navigator config {name} must be a number >= 0, got {v!r}")
        unknown = [r for r in self.recoveries if r not in ("clear", "backup", "wait")]
        if unknown or not self.recoveries:
            raise ValueError("recoveries must be a non-empty sequence of clear/backup/wait, "
                             f"got {self.recoveries}")


@dataclass
class NavOutput:
    v: float  # base_link twist of the set point (for logging and the collision monitor)
    w: float
    wheel_speed: float  # rear-wheel set point: send these two to the drive train
    steering_rad: float
    state: str
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Window:
    lethal: np.ndarray
    resolution: float
    origin: Pose2D

    def lethal_mask(self, unknown_is_lethal: bool | None = None) -> np.ndarray:
        return self.lethal


class WallHaloFilter:
    """The costmap as planners and controllers see it: scan marks hugging a mapped wall dropped.

    Laser returns off a mapped wall scatter by the sensor noise (about 1 cm) and land in the free
    cell in front of the wall about as often as in the wall's own cell, so the obstacle layer
    thickens every wall by a cell on the robot's side. In a lane that leaves the forklift 7 cm,
    that cell turns a feasible plan into "start in collision". Marks within ``halo_cells`` of a
    static lethal cell are the wall itself and are ignored here; anything farther out (a box, a
    person) stays lethal. The wrapped costmap is unchanged (display, inflation).
    """

    def __init__(self, costmap: Any, grid: OccupancyGrid, halo_cells: int = 1, threshold: int = 65) -> None:
        from scipy.ndimage import binary_dilation

        self.costmap = costmap
        self.resolution = grid.resolution
        self.origin = grid.origin
        static = grid.occupied_mask(threshold)
        keepout = getattr(costmap, "keepout", None)
        if keepout is not None and np.shape(keepout) == static.shape:
            static = static | np.asarray(keepout, dtype=bool)
        if halo_cells > 0:
            grown = binary_dilation(static, np.ones((3, 3), bool), iterations=halo_cells)
            self.halo = grown & ~static
        else:
            self.halo = np.zeros_like(static)
        self._static = static
        self._wall_halo = self.halo
        self._grid = grid

    def set_exempt(self, polygons: Sequence[np.ndarray] | None) -> None:
        """Also drop the marks in the cells that touch ``polygons`` (map frame; None: none), except
        the map's own walls: pack spaces at a docking goal (``Navigator.set_dock_exempt``)."""
        halo = self._wall_halo
        for poly in polygons or ():
            halo = halo | (cells_near_polygon(self._grid, poly) & ~self._static)
        self.halo = halo

    def lethal_mask(self, unknown_is_lethal: bool | None = None) -> np.ndarray:
        try:
            mask = self.costmap.lethal_mask(unknown_is_lethal=unknown_is_lethal)
        except TypeError:
            mask = self.costmap.lethal_mask()
        return np.asarray(mask, dtype=bool) & ~self.halo

    def window(self, center: Pose2D | tuple[float, float], size_m: float) -> _Window:
        cx, cy = (center.x, center.y) if isinstance(center, Pose2D) else center
        win_fn = getattr(self.costmap, "window", None)
        if not callable(win_fn):
            return _Window(self.lethal_mask(), self.resolution, self.origin)
        win = win_fn((cx, cy), size_m)
        lethal = np.asarray(win.lethal_mask(), dtype=bool).copy()
        # the window's cell (0, 0) in map cells, from its origin corner
        g = OccupancyGrid(np.zeros((1, 1), np.int8), self.resolution, self.origin)
        half = 0.5 * self.resolution
        c = math.cos(win.origin.yaw)
        sn = math.sin(win.origin.yaw)
        col0, row0 = g.world_to_cell(win.origin.x + half * (c - sn), win.origin.y + half * (sn + c))
        h, w = lethal.shape
        hh, ww = self.halo.shape
        r0, c0 = int(row0), int(col0)
        rs0, rs1 = max(r0, 0), min(r0 + h, hh)
        cs0, cs1 = max(c0, 0), min(c0 + w, ww)
        if rs0 < rs1 and cs0 < cs1:
            lethal[rs0 - r0:rs1 - r0, cs0 - c0:cs1 - c0] &= ~self.halo[rs0:rs1, cs0:cs1]
        return _Window(lethal, win.resolution, win.origin)


class Navigator:
    """One goal at a time; see the module docstring. ``update`` once per control cycle."""

    def __init__(self, params: RobotParams, bundle_or_grid: Any, planner: str | Any = "lattice",
                 controller: str | Controller = "rpp", config: NavigatorConfig | None = None, *,
                 costmap: Any = None, collision_monitor: Any = None,
                 planner_cfg: dict[str, Any] | None = None,
                 controller_cfg: dict[str, float] | None = None) -> None:
        grid = getattr(bundle_or_grid, "grid", bundle_or_grid)
        self._specs = (planner if isinstance(planner, str) else None, dict(planner_cfg or {}),
                       controller if isinstance(controller, str) else None, dict(controller_cfg or {}))
        if not isinstance(grid, OccupancyGrid):
            raise ValueError("navigator needs an OccupancyGrid or a map bundle, "
                             f"got {type(bundle_or_grid).__name__}")
        self.params = params
        self.grid = grid
        self.config = config or NavigatorConfig()
        if isinstance(planner, str):
            from robot.nav.planners import make_planner

            planner = make_planner(planner, params, **(planner_cfg or {}))
        if not callable(getattr(planner, "plan", None)):
            raise ValueError("planner must be a planner name or an object with plan(start, goal, world, ...)")
        self.planner = planner
        if isinstance(controller, str):
            controller = make_controller(controller, params, **(controller_cfg or {}))
        self.controller: Controller = controller
        name = self.config.maneuver_controller
        if name and name != getattr(controller, "name", None):
            self.maneuver_controller: Controller = make_controller(name, params)
        else:
            self.maneuver_controller = controller
        self._driver: Controller = controller  # the one driving the current path
        # per footprint (payload_box_m): planner, controller, manoeuvre controller (see set_params)
        self._by_footprint: dict[Any, tuple[Any, Controller, Controller]] = {
            params.payload_box_m: (planner, controller, self.maneuver_controller)}
        self.speed_cap_mps: float | None = None  # e.g. while loaded; None: no cap beyond the controller's
        self._exempt_poly: list[np.ndarray] | None = None  # docking: marks in these map polygons are ignored
        self._ahead_checker: FootprintChecker | None = None
        if costmap is None:
            from robot.nav.costmap import Costmap

            costmap = Costmap(grid, getattr(bundle_or_grid, "zones", None), params=params)
        self.costmap = costmap
        for m in ("lethal_mask", "clear_obstacles", "update_from_scan"):
            if not callable(getattr(self.costmap, m, None)):
                raise ValueError(f"costmap lacks {m}()")
        self.world = WallHaloFilter(costmap, grid, self.config.wall_halo_cells)  # what plans/controls see
        self.monitor = collision_monitor
        self._pool: ThreadPoolExecutor | None = None
        self.last_plan_wall_s = 0.0
        self.last_plan_stats: dict[str, Any] = {}
        self._state = NavState.IDLE
        self._reason = ""
        self.goal: Pose2D | None = None
        self._global_path: Path | None = None
        self._estop = False
        self._last_scan: LaserScan | list[LaserScan] | None = None
        self._seen_scans: dict[str, float] = {}
        self._reset_goal_state()

    # --- commands ----------------------------------------------------------------------------
    def set_goal(self, goal: Pose2D, xy_tol: float | None = None, yaw_tol: float | None = None,
                 docking: bool = False) -> None:
        """Start navigating to ``goal`` (map frame); replaces any goal in progress."""
        if not isinstance(goal, Pose2D) or not all(math.isfinite(v) for v in goal.as_tuple()):
            raise ValueError(f"goal must be a finite Pose2D, got {goal!r}")
        xy = self.config.xy_tolerance_m if xy_tol is None else float(xy_tol)
        yaw = self.config.yaw_tolerance_rad if yaw_tol is None else float(yaw_tol)
        if not (xy > 0 and yaw > 0 and math.isfinite(xy) and math.isfinite(yaw)):
            raise ValueError(f"goal tolerances must be positive, got xy={xy_tol}, yaw={yaw_tol}")
        self._reset_goal_state()
        self.goal = goal
        self.xy_tol, self.yaw_tol, self.docking = xy, yaw, bool(docking)
        self._global_path = None
        self._clear_paths()
        self._set_state(NavState.PLANNING, "")
        self._plan_wanted = True

    def set_params(self, params: RobotParams) -> None:
        """Another footprint (a pack taken up or set down, ``robot.payload``): planner, controllers
        and the costmap's inflation use it from now on, and a plan made with the old one is made
        again (a path that fit the empty forklift may not fit the loaded one)."""
        if params == self.params:
            return
        self._footprint_set(params)
        self.params = params
        self.planner, self.controller, self.maneuver_controller = self._by_footprint[params.payload_box_m]
        self._driver = self.controller
        set_costmap = getattr(self.costmap, "set_params", None)
        if callable(set_costmap):
            set_costmap(params)
        self._ahead_checker = None
        if self._state in (NavState.PLANNING, NavState.FOLLOWING, NavState.RECOVERING):
            self._request_replan(0.0)
            self._set_state(NavState.PLANNING, "footprint changed: replanning")
        elif self._state == NavState.PAUSED:
            self._paused_from = NavState.PLANNING

    def prepare_params(self, params: RobotParams) -> None:
        """Build (and prepare on the map) the planner and controllers for another footprint now,
        so that switching to it later does not stall a control cycle."""
        planner = self._footprint_set(params)[0]
        prepare = getattr(planner, "prepare", None)
        if callable(prepare):
            prepare(self._snapshot())

    def _footprint_set(self, params: RobotParams) -> tuple[Any, Controller, Controller]:
        key = params.payload_box_m
        if key not in self._by_footprint:
            pname, pcfg, cname, ccfg = self._specs
            if pname is None or cname is None:
                raise ValueError("a navigator built with planner or controller objects cannot change "
                                 "its footprint; build it with their names")
            from robot.nav.planners import make_planner

            planner = make_planner(pname, params, **pcfg)
            controller = make_controller(cname, params, **ccfg)
            name = self.config.maneuver_controller
            maneuver = make_controller(name, params) if name and name != cname else controller
            self._by_footprint[key] = (planner, controller, maneuver)
        return self._by_footprint[key]

    def set_dock_exempt(self, polygons: Sequence[np.ndarray] | None) -> None:
        """Docking under a pack: obstacle marks (not the map's walls) inside ``polygons`` (map frame)
        are ignored by planner and controllers, and the collision monitor ignores scan points there.
        The caller makes them the pack spaces the tines may be in: at a docking goal while the forks
        are empty (they go under the pack; the chassis, outside the polygon, never touches it), and
        where the robot stands when the goal is given (the tines under the pack it leaves, or the
        pack it has just taken up)."""
        polys = [np.asarray(p, dtype=float) for p in polygons or ()]
        self._exempt_poly = polys or None
        self.world.set_exempt(self._exempt_poly)

    def cancel(self) -> None:
        if self._state not in TERMINAL:
            self._abandon_plan()
            self._clear_paths()
            self._set_state(NavState.CANCELED, "canceled")

    def pause(self) -> None:
        if self._state in (NavState.PLANNING, NavState.FOLLOWING, NavState.RECOVERING):
            self._paused_from = self._state
            self._set_state(NavState.PAUSED, "paused")

    def resume(self) -> None:
        if self._state == NavState.PAUSED:
            # the robot may have been moved while paused: plan again from where it is now
            self._abandon_plan()
            self._plan_wanted = True
            self._set_state(NavState.PLANNING, "resumed")

    def close(self) -> None:
        """Stop the planning worker (a running plan finishes in the background)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    # --- properties ----------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._state

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def global_path(self) -> Path | None:
        return self._global_path

    @property
    def local_path(self) -> np.ndarray | None:
        return self._driver.local_plan

    @property
    def recoveries_used(self) -> int:
        return self._recoveries

    @property
    def replans(self) -> int:
        return self._replans

    def warm_up(self, pose: Pose2D) -> None:
        """Compile the planner's and controller's numba kernels and prepare the map, once, now.

        In a fresh install the first plan otherwise compiles for seconds: inside the planning
        budget ("planning took longer than 2 s"), and, in real time, holding the interpreter while
        the drives wait for the host heartbeat. Call it before the drives are started.
        """
        snap = self._snapshot()
        # the path check's checker, built here and only updated in the control loop (a first
        # build on a 1.7 M cell map takes 0.2 s)
        self._ahead_checker = FootprintChecker(snap.lethal, snap.resolution, snap.origin, self.params)
        prepare = getattr(self.planner, "prepare", None)
        if callable(prepare):
            prepare(snap)
        else:
            self.planner.plan(pose, pose, snap, time_budget_s=30.0)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        self.controller.set_path(np.array([[pose.x, pose.y, pose.yaw, FORWARD],
                                           [pose.x + 0.3 * c, pose.y + 0.3 * s, pose.yaw, FORWARD]]))
        self.controller.compute(pose, 0.0, 0.0, 0.0, self.world, 0.0)
        self._clear_paths()
        if self.maneuver_controller is not self.controller:
            turn = fine_positioning_path(pose, Pose2D(pose.x, pose.y, pose.yaw + 0.1))
            self.maneuver_controller.set_path(turn)
            self.maneuver_controller.compute(pose, 0.0, 0.0, 0.0, self.world, 0.0)
            self.maneuver_controller.clear_path()

    # --- the cycle -----------------------------------------------------------------------------
    def update(self, now: float, pose_map: Pose2D, v: float, w: float, steering_rad: float,
               scan: LaserScan | Sequence[LaserScan] | None = None, *, localized: bool = True,
               estop: bool = False, mark_obstacles: bool = True,
               mark_wall_margin_m: float = 0.0) -> NavOutput:
        """One control cycle. ``pose_map``: base_link in the map frame (AMCL, or truth in tests).

        ``scan``: the newest scan(s) (laser, depth pseudo-scan); each new one (by stamp and frame)
        goes into the costmap once; all of them go to the collision monitor.
        ``mark_obstacles``: False while the pose is too uncertain to place a scan in the map (a
        scan placed 6 cm off paints a ghost wall 6 cm in front of every real one, beyond the
        wall halo; in a 90 cm door that closes the door): such scans reach only the monitor.
        ``mark_wall_margin_m``: while the pose is a few cm uncertain, scans are marked only where
        they land this far from any mapped wall (see ``Costmap.update_from_scan``).
        """
        vals = (now, pose_map.x, pose_map.y, pose_map.yaw, v, w, steering_rad)
        if not all(math.isfinite(a) for a in vals):
            raise ValueError(f"navigator input is not finite: {vals}")
        scans = [] if scan is None else ([scan] if isinstance(scan, LaserScan) else [s for s in scan if s])
        for sc in scans if mark_obstacles else ():
            if self._seen_scans.get(sc.frame_id) != sc.stamp:
                self._seen_scans[sc.frame_id] = sc.stamp
                if mark_wall_margin_m > 0:
                    self.costmap.update_from_scan(sc, pose_map.compose(sc.sensor_pose), now,
                                                  wall_margin_m=mark_wall_margin_m)
                else:
                    self.costmap.update_from_scan(sc, pose_map.compose(sc.sensor_pose), now)
        if scans:
            self._last_scan = scans[0] if len(scans) == 1 else scans
        if estop:
            self._estop = True
            return self._zero(steering_rad, reason="e-stop")
        if self._estop:  # released: the world may have changed, plan again
            self._estop = False
            if self._state in (NavState.FOLLOWING, NavState.RECOVERING, NavState.PLANNING):
                self._request_replan(now)
        st = self._state
        if st in TERMINAL or st == NavState.PAUSED:
            return self._zero(steering_rad)
        if not localized:
            if self._lost_since is None:
                self._lost_since = now
            if now - self._lost_since > self.config.localization_abort_s:
                self._abort(AbortReason.LOCALIZATION_LOST)
            why = self._reason if self._state == NavState.ABORTED else AbortReason.LOCALIZATION_LOST
            return self._zero(steering_rad, reason=why)
        self._lost_since = None
        self._last_pose = pose_map
        if self._state == NavState.PLANNING:
            return self._planning(now, pose_map, steering_rad)
        if self._state == NavState.RECOVERING:
            return self._recovering(now, pose_map, v, w, steering_rad)
        return self._following(now, pose_map, v, w, steering_rad)

    # --- states --------------------------------------------------------------------------------
    def _planning(self, now: float, pose: Pose2D, steering_rad: float) -> NavOutput:
        assert self.goal is not None
        if self._plan_wanted and not self._seen_scans and self.config.first_scan_wait_s > 0:
            if self._scan_wait_since is None:
                self._scan_wait_since = now
            if now - self._scan_wait_since < self.config.first_scan_wait_s:
                return self._zero(steering_rad, reason="waiting for the first scan")
        if self._plan_wanted:
            self._plan_wanted = False
            self._start_plan(now, pose, steering_rad)
        fut = self._future
        result = None
        if self._sync_result is not None:
            result, self._sync_result = self._sync_result, None
        elif fut is not None and fut.done():
            self._future = None
            try:
                result = fut.result()
            except Exception as exc:  # a planner bug must not kill the control loop
                result = (None, f"planner error: {exc}", {}, 0.0)
        elif fut is not None and now - self._plan_started > self.config.plan_budget_s + 0.5:
            self._abandon_plan()
            return self._plan_failed(now, f"planning took longer than {self.config.plan_budget_s:.1f} s")
        if result is None:
            if self._future is None:  # nothing running (e.g. abandoned): plan again next cycle
                self._plan_wanted = True
            return self._zero(steering_rad, info={"planning_s": now - self._plan_started})
        path, why, stats, wall = result
        self.last_plan_wall_s = wall
        self.last_plan_stats = dict(stats)
        if path is None:
            return self._plan_failed(now, why)
        self._global_path = path
        self._drive(self.controller, path, self.xy_tol, self.yaw_tol, self.docking)
        self._set_state(NavState.FOLLOWING, "")
        self._mark_motion(now, pose)
        self._blocked_since = None
        return self._zero(steering_rad, info={"plan_s": wall})

    def _following(self, now: float, pose: Pose2D, v: float, w: float, steering_rad: float) -> NavOutput:
        assert self.goal is not None
        if self._replans < self.config.max_replans and self._new_obstacle_ahead(now, pose):
            self._replans += 1
            self._request_replan(now)
            return self._zero(steering_rad, reason="new obstacle on the path: replanning")
        out = self._driver.compute(pose, v, w, steering_rad, self.world, now)
        if out.at_goal:
            return self._arrived(now, pose, steering_rad)
        if out.info.get("off_path"):
            if self._replans >= self.config.max_replans:
                return self._fail(now, f"{AbortReason.STUCK}: keeps leaving the path", steering_rad)
            self._replans += 1
            self._request_replan(now)
            return self._zero(steering_rad, reason="off path: replanning")
        if out.blocked:
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since > self.config.blocked_replan_s:
                self._blocked_since = None
                if self._replans >= self.config.max_replans:
                    return self._fail(now, f"{AbortReason.COLLISION_RISK}: path stays blocked", steering_rad)
                self._replans += 1
                self._request_replan(now)
                return self._zero(steering_rad, reason="path blocked: replanning")
            self._mark_motion(now, pose)  # standing because blocked is not being stuck
            return self._emit(out, now, reason="path blocked")
        self._blocked_since = None
        if self._moved(pose):
            self._mark_motion(now, pose)
        elif now - self._motion_t > self.config.stuck_s:
            why = f"{AbortReason.STUCK}: no motion for {self.config.stuck_s:.0f} s"
            return self._fail(now, why, steering_rad)
        return self._emit(out, now)

    def _recovering(self, now: float, pose: Pose2D, v: float, w: float, steering_rad: float) -> NavOutput:
        kind = self._recovery_kind
        elapsed = now - self._recovery_t0
        if kind == "wait":
            if elapsed >= self.config.wait_s:
                return self._after_recovery(now, steering_rad)
            return self._zero(steering_rad, reason="recovering: wait")
        # backup: the escape move, driven by the manoeuvre controller
        out = self._driver.compute(pose, v, w, steering_rad, self.world, now)
        if out.blocked:  # a cell at a box's surface flickers in and out of the costmap: not at once
            if self._blocked_since is None:
                self._blocked_since = now
        else:
            self._blocked_since = None
        blocked = self._blocked_since is not None and now - self._blocked_since > self.config.blocked_replan_s
        if out.at_goal or blocked or elapsed > self.config.recovery_timeout_s:
            self._blocked_since = None
            self._clear_paths()
            return self._after_recovery(now, steering_rad)
        return self._emit(out, now, reason="recovering: backup")

    # --- transitions ---------------------------------------------------------------------------
    def _arrived(self, now: float, pose: Pose2D, steering_rad: float) -> NavOutput:
        assert self.goal is not None
        dxy = pose.distance_to(self.goal)
        dyaw = abs(wrap_angle(self.goal.yaw - pose.yaw))
        info = {"xy_error": dxy, "yaw_error": dyaw}
        if dxy <= self.xy_tol and dyaw <= self.yaw_tol:
            self._clear_paths()
            self._set_state(NavState.SUCCEEDED, "")
            return self._zero(steering_rad, info=info)
        if self._fine_attempts < self.config.max_fine_attempts:
            self._fine_attempts += 1
            for fine in fine_positioning_paths(pose, self.goal):
                if path_is_free(fine, self.world, self.params):
                    self._drive(self.maneuver_controller, fine, self.xy_tol, self.yaw_tol, docking=True)
                    self._mark_motion(now, pose)
                    return self._zero(steering_rad, reason="fine positioning", info=info)
        self._clear_paths()
        self._abort(f"{AbortReason.TOLERANCE_NOT_MET}: {dxy * 100:.1f} cm, {math.degrees(dyaw):.1f} deg")
        return self._zero(steering_rad, info=info)

    def _plan_failed(self, now: float, why: str) -> NavOutput:
        return self._fail(now, f"{AbortReason.NO_PLAN}: {why}", self.controller_steer_hint)

    def _fail(self, now: float, reason: str, steering_rad: float) -> NavOutput:
        """Something went wrong: start the next recovery, or abort when they are used up."""
        self._clear_paths()
        if self._recoveries >= self.config.max_recoveries:
            self._abort(reason)
            return self._zero(steering_rad)
        kinds = self.config.recoveries
        kind = kinds[self._recoveries % len(kinds)]
        self._recoveries += 1
        self._last_failure = reason
        self._recovery_kind = kind
        self._recovery_t0 = now
        self._set_state(NavState.RECOVERING, f"recovering ({kind}) after: {reason}")
        if kind == "clear":
            self.costmap.clear_obstacles()
            return self._after_recovery(now, steering_rad)
        if kind == "backup":
            p = self._last_pose
            move = None
            if p is not None:
                margin = 0.5 * self.grid.resolution + 0.01  # what the lattice planner checks, plus 1 cm
                move = escape_path(p, self._snapshot(), self.params, margin, self.config.backup_m)
            if move is None:
                return self._after_recovery(now, steering_rad)
            self._drive(self.maneuver_controller, move, 0.1, math.radians(45.0))
        return self._zero(steering_rad)

    def _after_recovery(self, now: float, steering_rad: float) -> NavOutput:
        self._request_replan(now)
        return self._zero(steering_rad, reason=f"replanning after {self._recovery_kind}")

    def _request_replan(self, now: float) -> None:
        self._abandon_plan()
        self._clear_paths()
        self._plan_wanted = True
        self._set_state(NavState.PLANNING, self._reason)

    def _abort(self, reason: str) -> None:
        self._abandon_plan()
        self._clear_paths()
        self._set_state(NavState.ABORTED, reason)

    # --- planning worker -----------------------------------------------------------------------
    def _snapshot(self) -> _Snapshot:
        """A copy of the costmap's lethal cells (unknown space counts as lethal for planning),
        with obstacles seen by the sensors (not on the map) grown by ``unmapped_clearance_m``."""
        lethal = np.array(self.world.lethal_mask(unknown_is_lethal=True), dtype=bool)
        grown = self._grown_unmapped(lethal)
        if grown is not None:
            lethal |= grown
        return _Snapshot(lethal, self.grid.resolution, self.grid.origin)

    def _grown_unmapped(self, lethal: np.ndarray) -> np.ndarray | None:
        r = self.config.unmapped_clearance_m
        marks = getattr(self.costmap, "obstacles", None)
        if r <= 0 or marks is None or np.shape(marks) != lethal.shape:
            return None
        unmapped = lethal & np.asarray(marks, dtype=bool)
        if not unmapped.any():
            return None
        from scipy.ndimage import distance_transform_edt

        # only around the marks (the path check calls this twice a second on maps of 1.7 M cells)
        res = self.grid.resolution
        rows, cols = np.nonzero(unmapped)
        pad = math.ceil(r / res) + 1
        r0, r1 = max(int(rows.min()) - pad, 0), min(int(rows.max()) + pad + 1, lethal.shape[0])
        c0, c1 = max(int(cols.min()) - pad, 0), min(int(cols.max()) + pad + 1, lethal.shape[1])
        crop = distance_transform_edt(~unmapped[r0:r1, c0:c1]) * res <= r
        if self._last_pose is not None:
            near = circumscribed_radius(self.params) + r
            col, row = self.grid.world_to_cell(self._last_pose.x, self._last_pose.y)
            rr, cc = np.ogrid[r0:r1, c0:c1]
            crop &= (rr - row) ** 2 + (cc - col) ** 2 > (near / res) ** 2
        grown = np.zeros_like(lethal)
        grown[r0:r1, c0:c1] = crop
        return grown

    def _start_plan(self, now: float, pose: Pose2D, steering_rad: float) -> None:
        assert self.goal is not None
        world = self._snapshot()
        job = (self.planner, pose, self.goal, world, self.config.plan_budget_s, self.docking, steering_rad)
        self._plan_started = now
        if self.config.synchronous:
            # on a stepped clock the budget counts this thread's CPU time, not the wall: a loaded
            # machine must not turn a plan into "took too long" (the same seed, the same result)
            self._sync_result = _run_plan(*job, time.thread_time)
            return
        if self._pool is None:
            # one worker: a planner object is not shared between threads; an abandoned plan ends
            # on its own time budget before the next one starts
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")
        self._future = self._pool.submit(_run_plan, *job)

    @property
    def plan_in_flight(self) -> bool:
        """Is an asynchronous plan running (or done and not yet taken up by ``update``)?"""
        return self._state == NavState.PLANNING and self._future is not None

    def _abandon_plan(self) -> None:
        if self._future is not None:
            self._future.cancel()  # a running plan ends on its own budget; its result is ignored
            self._future = None
        self._sync_result = None
        self._plan_wanted = False

    # --- helpers -------------------------------------------------------------------------------
    def _reset_goal_state(self) -> None:
        self.xy_tol = self.config.xy_tolerance_m
        self.yaw_tol = self.config.yaw_tolerance_rad
        self.docking = False
        self._future: Future | None = None
        self._sync_result: tuple | None = None
        self._plan_wanted = False
        self._plan_started = 0.0
        self._recoveries = 0
        self._replans = 0
        self._fine_attempts = 0
        self._recovery_kind = ""
        self._recovery_t0 = 0.0
        self._last_failure = ""
        self._blocked_since: float | None = None
        self._monitor_stop_since: float | None = None
        self._lost_since: float | None = None
        self._scan_wait_since: float | None = None
        self._path_checked_t = -math.inf
        self._path_i = 0
        self._arc: np.ndarray | None = None
        self._motion_pose: Pose2D | None = None
        self._motion_t = 0.0
        self._last_pose: Pose2D | None = None
        self._paused_from = ""
        self.controller_steer_hint = 0.0

    def _new_obstacle_ahead(self, now: float, pose: Pose2D) -> bool:
        """Does the plan ahead now collide with obstacles the sensors found (see path_check_s)?"""
        cfg = self.config
        path = self._global_path
        if cfg.path_check_s <= 0 or path is None or self._driver is not self.controller:
            return False
        if now - self._path_checked_t < cfg.path_check_s:
            return False
        self._path_checked_t = now
        marks = getattr(self.costmap, "obstacles", None)
        if marks is None or not np.any(marks):
            return False  # the plan was certified against the map itself
        ahead = self._path_ahead(path, pose)
        if len(ahead) == 0:
            return False
        snap = self._snapshot()
        if self._ahead_checker is None or self._ahead_checker.lethal.shape != snap.lethal.shape:
            self._ahead_checker = FootprintChecker(snap.lethal, snap.resolution, snap.origin, self.params)
        else:
            self._ahead_checker = self._ahead_checker.updated(snap.lethal)
        return self._ahead_checker.any_collision(ahead)

    def _path_ahead(self, path: Path, pose: Pose2D) -> np.ndarray:
        """The plan's poses from the robot's place on it to ``path_check_ahead_m`` beyond.

        The place only moves forward (searched within a metre of the last one), so a path that
        comes back past the same spot (a turning manoeuvre) is not confused with its later part.
        """
        poses = path.poses
        if self._arc is None or len(self._arc) != len(poses):
            steps = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
            self._arc = np.concatenate([[0.0], np.cumsum(steps)])
        arc = self._arc
        i = min(self._path_i, len(poses) - 1)
        j1 = int(np.searchsorted(arc, arc[i] + 1.0, side="right"))
        window = poses[i:max(j1, i + 1)]
        i += int(np.argmin(np.hypot(window[:, 0] - pose.x, window[:, 1] - pose.y)))
        self._path_i = i
        j = int(np.searchsorted(arc, arc[i] + self.config.path_check_ahead_m, side="right"))
        return poses[i:j, :3]

    def _drive(self, controller: Controller, path: Path, xy_tol: float, yaw_tol: float,
               docking: bool = False) -> None:
        """Hand ``path`` to ``controller``, which drives from now on (the other one stands)."""
        self._clear_paths()
        controller.set_path(path, xy_tol, yaw_tol, docking)
        self._driver = controller
        self._path_i, self._arc = 0, None

    def _clear_paths(self) -> None:
        self.controller.clear_path()
        if self.maneuver_controller is not self.controller:
            self.maneuver_controller.clear_path()

    def _set_state(self, state: str, reason: str) -> None:
        self._state = state
        self._reason = reason

    def _mark_motion(self, now: float, pose: Pose2D) -> None:
        self._motion_pose = pose
        self._motion_t = now

    def _moved(self, pose: Pose2D) -> bool:
        ref = self._motion_pose
        if ref is None:
            return True
        return (pose.distance_to(ref) > self.config.stuck_motion_m
                or abs(wrap_angle(pose.yaw - ref.yaw)) > self.config.stuck_rotation_rad)

    def _zero(self, steering_rad: float, reason: str | None = None, info: dict | None = None) -> NavOutput:
        self.controller_steer_hint = steering_rad
        return NavOutput(0.0, 0.0, 0.0, steering_rad, self._state,
                         self._reason if reason is None else reason, info or {})

    def _emit(self, out: ControlOutput, now: float, reason: str | None = None) -> NavOutput:
        """Pass the controller's set point through the collision monitor."""
        wheel, steer, v, w = out.wheel_speed, out.steering_rad, out.v, out.w
        info = dict(out.info)
        zone_limit = getattr(self.costmap, "speed_limit_at", None)
        if callable(zone_limit) and self._last_pose is not None:  # speed zones of the map
            vmax = zone_limit(self._last_pose.x, self._last_pose.y)
            if vmax is not None and abs(v) > vmax:
                f = max(vmax, 0.0) / abs(v)
                wheel, v, w = wheel * f, v * f, w * f
                info["speed_zone_mps"] = vmax
        cap = self.speed_cap_mps
        if cap is not None and abs(v) > cap:
            f = max(cap, 0.0) / abs(v)
            wheel, v, w = wheel * f, v * f, w * f
            info["speed_cap_mps"] = cap
        if self.monitor is not None and (abs(v) > 1e-9 or abs(w) > 1e-9):
            ignore = None
            if self._exempt_poly is not None and self._last_pose is not None:
                inv = self._last_pose.inverse()
                ignore = [inv.transform_points(p) for p in self._exempt_poly]
            extra = {} if ignore is None else {"ignore": ignore}
            v2, w2, action = self.monitor.limit(v, w, self._last_scan, now, **extra)
            scale = _scale_of(v, w, v2, w2)
            wheel *= scale
            v, w = v * scale, w * scale
            info["monitor"] = action
            if scale < 1e-6:
                if self._monitor_stop_since is None:
                    self._monitor_stop_since = now
                self._mark_motion(now, self._last_pose or Pose2D())
                if now - self._monitor_stop_since > self.config.monitor_stop_abort_s:
                    self._monitor_stop_since = None
                    why = f"{AbortReason.COLLISION_RISK}: collision monitor stopped the robot"
                    return self._fail(now, why, steer)
                reason = reason or f"{AbortReason.COLLISION_RISK}: monitor {action}"
            else:
                self._monitor_stop_since = None
        self.controller_steer_hint = steer
        return NavOutput(v, w, wheel, steer, self._state, self._reason if reason is None else reason, info)


def _scale_of(v: float, w: float, v2: float, w2: float) -> float:
    """The factor the monitor applied (it scales a twist; the wheel speed scales the same)."""
    n = math.hypot(v, w)
    if n < 1e-12:
        return 1.0
    if not (math.isfinite(v2) and math.isfinite(w2)):
        return 0.0
    # project the limited twist on the commanded one; a monitor never reverses the motion
    s = (v * v2 + w * w2) / (n * n)
    return min(max(s, 0.0), 1.0)


@dataclass
class _Snapshot:
    """A frozen copy of the costmap's lethal cells for the planner thread."""

    lethal: np.ndarray
    resolution: float
    origin: Pose2D

    def lethal_mask(self) -> np.ndarray:
        return self.lethal


def _run_plan(planner: Any, start: Pose2D, goal: Pose2D, world: _Snapshot, budget: float, docking: bool,
              steering: float, budget_clock: Callable[[], float] | None = None,
              ) -> tuple[Path | None, str, dict[str, Any], float]:
    """One plan; ``budget_clock`` (default: the planner's, wall time) measures its time budget."""
    t0 = time.perf_counter()
    res = planner.plan(start, goal, world, time_budget_s=budget, docking=docking, start_steering_rad=steering,
                       clock=budget_clock)
    wall = time.perf_counter() - t0
    path = getattr(res, "path", None)
    reason = getattr(res, "reason", "")
    if path is not None and not isinstance(path, Path):
        path = Path(np.asarray(path))
    if path is not None and len(path) < 1:
        path, reason = None, "empty path"
    return path, reason, dict(getattr(res, "stats", {}) or {}), wall


__all__ = ["NavOutput", "Navigator", "NavigatorConfig"]
