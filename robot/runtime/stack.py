"""The robot, one control cycle at a time: drives -> odometry -> AMCL -> navigator/teleop -> drives.

``RobotStack`` wires the parts together and nothing else: every algorithm lives in its own
module and gets time passed in. A cycle (``step``) reads the drive feedback, integrates
odometry, feeds a new scan (if any) to AMCL, asks the navigator (or the operator's teleop, which
expires after its deadman time) for a twist, lets the collision monitor slow or stop it, turns it
into a wheel command within the robot's limits and sends that to the ``DriveTrain``. The e-stop
wins over everything: it quick-stops the drives and nothing else is commanded until ``Reset``.

An initial pose is checked before AMCL starts on it: the next scan is matched against the map
around it (``robot.nav.pose_refine``), AMCL is seeded at the match, and a navigation waits for
that; a pose the scan fits nowhere near leaves the robot lost with a ``cannot_localize`` error and
aborts navigation instead of driving, until a new pose or a global localization.

Simulation: ``robot.runtime.simbuild`` builds the simulated forklift and hands back only what
hardware would offer (a ``DriveTrain``, a scan source, a clock) plus a ground-truth probe used
solely to fill ``RobotState.sim_truth``; the control path below never sees the simulator.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from robot.drivetrain import DriveTrain
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid, points_in_polygon
from robot.kinematics import WheelCommand, limit_wheel_command, twist_to_limited_wheel, wheel_to_twist
from robot.load import LoadDetector
from robot.mapfile import MapBundle, MapFileError, load_map
from robot.messages import DriveFeedback, LaserScan, Odometry
from robot.nav.localization import (
    GLOBAL_SEARCH,
    NO_POSE,
    POSE_UNCHECKED,
    LocalizationJudgement,
    judge_localization,
)
from robot.navstate import ACTIVE, TERMINAL, NavState
from robot.payload import (
    PACK_LENGTH_M,
    PACK_WIDTH_M,
    loaded_params,
    pack_face_offset,
    pack_polygon,
    pack_pose_for_dock,
)
from robot.runtime import interface as ri
from robot.runtime.clock import Clock, SteppedClock
from robot.runtime.config import RuntimeConfig

ScanSource = Callable[[], "LaserScan | None"]  # the newest scan not yet returned, or None

DEFAULT_INITIAL_COV = np.diag([0.05**2, 0.05**2, 0.05**2])
MAX_ERRORS = 20


MARKING_MAX_STD_M = 0.03
MARKING_MAX_STD_YAW_RAD = math.radians(1.5)
"""Scans go into the costmap only while the pose is this certain: a scan placed by a pose that is
off paints ghost obstacles that far in front of every wall, and the wall halo that hides scan
returns on mapped walls from the planners is one 5 cm cell wide."""


MARKING_LOOSE_MAX_STD_M = 0.10
MARKING_LOOSE_MAX_STD_YAW_RAD = math.radians(3.0)
MARKING_LOOSE_RANGE_M = 4.5
"""Beyond MARKING_MAX_STD_M but within these, scans mark only away from mapped walls (see
``RobotStack.marking_wall_margin_m``); the range is the depth camera's, over which a heading
error moves a return sideways."""


ALIGN_STOP_RAD = math.radians(30.0)
DOCK_ODOMETRY_M = 0.5
"""The last this much of a docking approach under a pack runs on odometry alone (AMCL paused): with
the slot's end wall hidden behind the pack the scan says little about the position along the slot,
and AMCL's estimate wandered by 4 mm over the last 35 cm, more than the wheels drift (0.2 %). Into
an empty slot AMCL keeps running: there the end wall pins it down."""
FACE_SAMPLE_RANGE_M = (0.2, 1.6)  # the pack's back face is measured from this far from the dock...
FACE_MAX_OFFSET_M = 0.03  # ...a larger offset is no pack face (something else, or no pack)
DOCK_EXEMPT_GROWTH_M = 0.02
"""The pack space the tines may enter at a docking goal is the nominal pack grown by this much on
every side (a pack placed within 1 cm, scan noise), still 1 cm clear of the chassis front."""

REFINE_WAIT_S = 2.0
"""An initial pose waits this long (robot time) for a scan to refine it by; without one (no laser
yet) it is kept as given, unchecked, as before refinement existed."""
CANNOT_LOCALIZE = "cannot_localize"
MAPPING_LOCALIZED = LocalizationJudgement("localized", "mapping: localized by the map being built")
REFINED_COV = np.diag([0.05**2, 0.05**2, 0.03**2])  # AMCL's spread around a scan-matched pose
# ... around a match that is not unique or only loosely constrained (at most; a tighter pose given
# stays tighter): wide enough for AMCL to settle, tight enough to count as localized meanwhile
LOOSE_COV = np.diag([0.15**2, 0.15**2, 0.1**2])


@dataclass
class _PendingRefinement:
    pose: Pose2D
    covariance: np.ndarray
    since: float


def _open_hardware(config: RuntimeConfig) -> tuple[DriveTrain, Clock]:
    """The real drives over the configured CAN adapter (homed), on wall-clock time.

    No laser driver exists yet: without a scan source AMCL holds the set pose and the collision
    monitor reports stale scans, so nothing moves until a scan source is given to the stack.
    """
    from robot.can.drivetrain import CanDriveTrain
    from robot.can.master import MasterConfig
    from robot.runtime.clock import RealTimeClock

    clock = RealTimeClock(1.0)
    bus = config.can
    return CanDriveTrain.open(clock, MasterConfig(bus=bus), config.params, home=True), clock


def steering_alignment_factor(error_rad: float) -> float:
    """Share of the wheel speed allowed while the wheel still swings towards its set point.

    A wheel that rolls while pointing elsewhere moves the robot where nobody asked (a pivot
    commanded from straight ahead would drive forward for the 1.5 s swing). Full speed within a
    few degrees, none beyond ``ALIGN_STOP_RAD``, smooth in between (cosine-shaped).
    """
    c = math.cos(min(abs(error_rad), math.pi))
    return min(max((c - math.cos(ALIGN_STOP_RAD)) / (1.0 - math.cos(ALIGN_STOP_RAD)), 0.0), 1.0)


def _scale_factor(v: float, w: float, v2: float, w2: float) -> float:
    """How much of the twist (v, w) the limited twist (v2, w2) keeps, in [0, 1]."""
    n2 = v * v + w * w
    if n2 < 1e-18:
        return 1.0
    return min(max((v * v2 + w * w2) / n2, 0.0), 1.0)


def _warm_up_slam() -> None:
    """Load (or compile) the live mapper's numba kernels, so a StartMapping does not stall the loop."""
    from robot.slam.occupancy import warm_up as warm_up_grid
    from robot.slam.scanmatch import warm_up

    warm_up()
    warm_up_grid()


class _WarmUp:
    """``Navigator.warm_up`` in a daemon thread; ``error`` is why it failed ("" : it did not)."""

    def __init__(self, navigator: Any, pose: Pose2D) -> None:
        self.error = ""
        self.slam_ready = False  # the mapping kernels are loaded (first: mapping need not wait)
        self._thread = threading.Thread(target=self._run, args=(navigator, pose), name="nav-warm-up",
                                        daemon=True)
        self._thread.start()

    def _run(self, navigator: Any, pose: Pose2D) -> None:
        try:
            _warm_up_slam()
            self.slam_ready = True
            navigator.warm_up(pose)
            navigator.prepare_params(loaded_params(navigator.params))
        except Exception as exc:  # reported by the stack; navigation then compiles on its first plan
            self.error = f"{type(exc).__name__}: {exc}"

    @property
    def running(self) -> bool:
        return self._thread.is_alive()


@dataclass
class _Teleop:
    v: float
    w: float
    deadline: float


class RobotStack:
    """The robot process' state machine, stepped by whoever owns the loop (process, runner, tests).

    ``config``: what to build. ``drivetrain``/``scan_source``/``clock`` may be injected (hardware
    drivers, tests); in simulation they are built from the config when omitted.

    ``warm_up_in_background``: compile the navigator's kernels and prepare its map in a thread
    started once the drives are up, instead of before them. The robot process uses it so that a
    (re)started robot reports, takes e-stops and teleop within seconds instead of after the warm-up
    (most of a start: numba's typed containers and the map preparation are per process, a cold
    cache compiles everything); a navigation requested meanwhile waits in state ``planning``
    until the warm-up is done (``waiting_for_warm_up``), and ``warming_up`` says so. Simulation in
    real time only: there the drives' heartbeat runs in simulated time; on hardware the warm-up
    stays before the drives start, and so it does on a stepped clock that plans inline.
    """

    def __init__(self, config: RuntimeConfig, *, drivetrain: DriveTrain | None = None,
                 scan_source: ScanSource | None = None, clock: Clock | None = None,
                 warm_up_in_background: bool = False) -> None:
        self.config = config
        self.params = config.params
        self.errors: list[ri.RobotError] = []
        self.map_yaml = config.map_yaml
        self._map_answer = (0, "")  # (id of the last SetMap answered, why it was refused or "")
        self.bundle: MapBundle = self._load_start_map(config)
        self._sim: Any = None  # simulation handle (truth probe, collision flag); None on hardware
        # Navigation first: its JIT warm-up must not run while the drives watch the heartbeat.
        self._synchronous_planning = config.fast if clock is None else isinstance(clock, SteppedClock)
        self._build_algorithms()
        # not on a stepped clock that plans inline (as fast as possible): there the warm-up's wall
        # time must not decide how much simulated time passes before a goal starts
        background = warm_up_in_background and config.sim and not self._synchronous_planning
        self._warm_up: _WarmUp | None = None
        self._pending_goal: ri.NavigateTo | None = None  # asked for during the warm-up
        self._nav_command_id = 0  # the NavigateTo whose outcome _nav_state reports
        if self.navigator is not None and not background:
            self.navigator.warm_up(config.start_pose or self.bundle.station("start"))
            self._prepare_loaded()
        if not config.sim:  # on hardware a StartMapping must not compile while the drives run
            _warm_up_slam()
        if config.sim and drivetrain is None:
            from robot.runtime.simbuild import build_simulation

            self._sim = build_simulation(config, self.bundle)
            drivetrain = self._sim.drivetrain
            for w in self._sim.warnings:
                self.record_error("backend_fallback", w)
            scan_source = self._sim.scan_source
            clock = self._sim.clock
        if not config.sim and drivetrain is None:
            drivetrain, clock = _open_hardware(config)
        if drivetrain is None or clock is None:
            raise ValueError("RobotStack needs a drivetrain and a clock (given, or built from the config)")
        self.drivetrain = drivetrain
        self.scan_source: ScanSource = scan_source or (lambda: None)
        self.clock = clock
        self._estop = False
        self._teleop: _Teleop | None = None
        self._cmd_v = 0.0
        self._cmd_w = 0.0
        self._last_scan: LaserScan | None = None
        self._last_feedback: DriveFeedback | None = None
        self._odom: Odometry | None = None
        self._map_to_odom = Pose2D()
        self._localization: LocalizationJudgement = NO_POSE  # the navigator and the state read this
        self._score = 0.0
        self._covariance = DEFAULT_INITIAL_COV.copy()
        self._particles: np.ndarray | None = None
        self._nav_state = NavState.IDLE
        self._nav_reason = ""
        self._goal: Pose2D | None = None
        self._lift_target = 0.0
        self._load = LoadDetector()
        self._pack_space_polys: list[np.ndarray] = []
        self._docked_last = False  # the last navigation asked for was a docking one
        self._face_dock: Pose2D | None = None  # docking under a pack: its face still to be measured
        self._dock_goal: Pose2D | None = None  # the goal of a docking navigation under a pack
        self._face_samples: list[float] = []
        self._loaded = False
        self._refine: _PendingRefinement | None = None  # an initial pose waiting for its scan match
        self._refine_failed: LocalizationJudgement | None = None  # no match: lost until a new pose
        self.last_refinement: Any = None  # robot.nav.pose_refine.Refinement of the last initial pose
        self._refiner: Any = None
        self._refiner_for: Any = None
        self._mapping: Any = None  # robot.runtime.mapping_mode.MappingSession while mapping
        self._mapping_status: ri.MappingStatus | None = None
        self._mapping_answer = (0, "")  # (id of the last Start/StopMapping answered, why refused or "")
        self._grid_published = 0  # grid_version of the last mapping grid put into a state
        self._map_before_mapping = ""  # the map YAML run on when mapping started (for a discard)
        self._exploration: Any = None  # robot.runtime.exploration_mode.ExplorationSession (last one)
        self.cycles = 0
        self._step_odometry()
        if self._sim is not None:  # a simulated robot starts localized where it stands
            est = config.initial_estimate or self._sim.start_pose
            sxy, syaw = max(config.initial_sigma_xy, 1e-3), max(config.initial_sigma_yaw, 1e-3)
            cov = np.diag([sxy**2, sxy**2, syaw**2])
            self.handle(ri.SetInitialPose(est, cov))
        if self.navigator is not None and background:  # drives homed: now the navigator's turn
            self._warm_up = _WarmUp(self.navigator, config.start_pose or self.bundle.station("start"))

    # --- construction ------------------------------------------------------------------
    def _load_start_map(self, config: RuntimeConfig) -> MapBundle:
        """The configured map; if it cannot be loaded, the map the robot ran on before (when the
        config names one) with an error for the operator, so a bad map cannot crash-loop the robot."""
        try:
            return load_map(config.map_yaml)
        except MapFileError as exc:
            fallback = config.fallback_map_yaml
            if not fallback or fallback == config.map_yaml:
                raise
            bundle = load_map(fallback)
            self.map_yaml = fallback
            self.record_error("map_fallback", f"cannot load the map {config.map_yaml} ({exc}); running on "
                              f"the last map loaded, {fallback}: activate a valid map")
            return bundle

    def _build_algorithms(self) -> None:
        from robot.odometry import WheelOdometry

        self.odometry = WheelOdometry(self.params)
        self.amcl = self._make_amcl()
        self._monitors = {False: self._make_collision_monitor(), True: None}
        self.collision_monitor = self._monitors[False]
        self.navigator = self._make_navigator()

    def _make_amcl(self) -> Any:
        try:
            from robot.nav.amcl import Amcl
        except ImportError:
            return None
        return Amcl(self.bundle.grid, params=self.params, seed=self.config.seed)

    def _make_navigator(self) -> Any:
        try:
            from robot.nav.navigator import Navigator, NavigatorConfig
        except ImportError:
            return None
        # On a stepped clock the plan is made inside the cycle (deterministic; simulated time does
        # not pass while planning); in real time it runs in the navigator's worker thread.
        return Navigator(self.params, self.bundle, planner=self.config.planner,
                         controller=self.config.controller,
                         config=NavigatorConfig(synchronous=self._synchronous_planning),
                         collision_monitor=self.collision_monitor)

    def _make_collision_monitor(self, params: Any = None, loaded: bool = False) -> Any:
        try:
            from robot.nav.collision_monitor import CollisionMonitor, CollisionMonitorConfig
        except ImportError:
            return None
        # The obstacle memory is for the depth camera's narrow view (58 deg, blind below 0.7 m): the
        # laser's 270 deg keeps the chassis' surroundings in sight, and remembered noisy returns of a
        # pack's face would stop the forks going under it at a docking goal.
        figures: dict[str, Any] = {"memory": self.config.sensor == "depth"}
        if loaded:
            figures["decel_mps2"] = self.params.loaded_decel_mps2
        return CollisionMonitor(params or self.params, CollisionMonitorConfig(**figures))

    def _prepare_loaded(self) -> None:
        """Build the loaded footprint's planner and controllers now, not at the first pick."""
        try:
            self.navigator.prepare_params(loaded_params(self.params))
        except ValueError as exc:  # a navigator that cannot change footprints: said, not fatal
            self.record_error("loaded_footprint", str(exc))

    # --- loaded mode ---------------------------------------------------------------------
    @property
    def loaded(self) -> bool:
        """Loaded mode: the load sensor says the forks bear a pack."""
        return self._loaded

    @property
    def active_params(self) -> Any:
        """The figures the robot drives by now: loaded ones (footprint with the pack) or not."""
        return loaded_params(self.params) if self._loaded else self.params

    def _update_load(self, fb: DriveFeedback, now: float) -> None:
        detected = self._load.update(fb.lift_current_a, now, valid=fb.ok)
        if detected != self._loaded:
            self._set_loaded(detected)

    def _set_loaded(self, loaded: bool) -> None:
        """Switch the footprint of planner, controllers, costmap and monitor, the speed cap and the
        monitor's braking (loaded mass); a plan in progress is made again with the new footprint."""
        self._loaded = loaded
        params = self.active_params
        if self._monitors[loaded] is None:
            self._monitors[loaded] = self._make_collision_monitor(params, loaded=True)
        self.collision_monitor = self._monitors[loaded]
        if not self.warming_up:  # else when the warm navigator takes its first goal
            self._sync_navigator()
            if loaded and self.navigator is not None:  # the pack rides: no docking goal's space is free
                self.navigator.set_dock_exempt(self._pack_spaces(None))

    def _sync_navigator(self) -> None:
        """Give the navigator the footprint, monitor and speed cap of the present load."""
        nav = self.navigator
        if nav is None:
            return
        nav.monitor = self.collision_monitor
        try:
            nav.set_params(self.active_params)
        except ValueError as exc:
            self.record_error("loaded_footprint", str(exc))
        nav.speed_cap_mps = self.params.loaded_max_speed_mps if self._loaded else None

    def _pack_spaces(self, docking_goal: Pose2D | None) -> list[np.ndarray]:
        """Pack spaces the tines may be in (see ``Navigator.set_dock_exempt``): where the robot
        stands, and at a docking goal while the forks are empty."""
        def space(dock: Pose2D) -> np.ndarray:
            g = 2.0 * DOCK_EXEMPT_GROWTH_M
            return pack_polygon(pack_pose_for_dock(dock), PACK_LENGTH_M + g, PACK_WIDTH_M + g)

        # where it stands only after a docking goal (tines under a pack, or the pack just taken up):
        # elsewhere an obstacle before the forks is no pack and stays one
        spaces = [space(self.pose)] if self._docked_last else []
        if docking_goal is not None and not self._loaded:
            spaces.append(space(docking_goal))
        self._pack_space_polys = spaces
        return spaces

    # --- one control cycle ---------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.clock.now()

    def _step_odometry(self) -> Odometry:
        fb = self.drivetrain.feedback()
        self._last_feedback = fb
        self._odom = self.odometry.update(fb)
        return self._odom

    @property
    def pose(self) -> Pose2D:
        """The robot's belief of base_link in the map frame."""
        assert self._odom is not None
        return self._map_to_odom.compose(self._odom.pose)

    def step(self) -> None:
        """One control cycle at ``clock.now()``; does not advance time."""
        now = self.clock.now()
        odom = self._step_odometry()
        fb = self._last_feedback
        assert fb is not None
        self._update_load(fb, now)
        if self._sim is not None:
            for fault in self._sim.take_pack_faults():
                self.record_error("pack_cannot_rest", fault, "fatal")
        scan = self.scan_source()
        if self._refine is not None:
            self._refine_initial_pose(scan, now)
        if scan is not None:
            self._last_scan = scan
            observe = getattr(self.collision_monitor, "observe", None)
            if callable(observe):  # what the scan showed stays with the monitor once out of view
                observe(scan, odom.pose)
            # AMCL waits for the refined pose, and rests on the last 0.5 m of a pick approach;
            # while mapping, the map being built localizes the robot instead
            if (self.amcl is not None and self._refine is None and self._mapping is None
                    and not self._final_docking()):
                self._update_amcl(odom, scan, now)
            self._pack_face_correction(scan)
        if self._mapping is not None:
            self._mapping_step(odom, scan, now)
            if self._exploration is not None and self._exploration.active:
                self._exploration_step(now)
        cmd = self._decide(now, scan, fb)
        self._command(cmd, fb)
        self.cycles += 1

    @property
    def planning_in_flight(self) -> bool:
        """A plan runs in the navigator's worker thread (the robot stands meanwhile); see process.py."""
        nav = self.navigator
        return nav is not None and not self._synchronous_planning and nav.plan_in_flight

    @property
    def waiting_for_warm_up(self) -> bool:
        """A navigation was asked for and waits for the navigator's warm-up (it stands meanwhile)."""
        return self._pending_goal is not None and self.warming_up

    def advance(self, dt: float) -> None:
        """Let ``dt`` of robot time pass: steps a stepped (simulated) clock; real time passes by itself."""
        if isinstance(self.clock, SteppedClock):
            self.clock.sleep(dt)

    def tick(self) -> None:
        """``step`` then one control period of simulated time (for headless runs on a stepped clock)."""
        self.step()
        self.advance(self.config.control_period_s)

    def _without_pack_spaces(self, scan: LaserScan) -> LaserScan:
        """The scan with the returns from the pack spaces the tines may be in dropped: a pack is not
        on the map, and AMCL pulled by its face (the slot's end wall hidden behind it) put the robot
        5 cm short of a docking pose under it."""
        if not self._pack_space_polys:
            return scan
        r = scan.ranges
        a = scan.angles
        local = np.column_stack([r * np.cos(a), r * np.sin(a)])
        local = np.nan_to_num(local, posinf=1e6, neginf=-1e6)
        pts = self.pose.compose(scan.sensor_pose).transform_points(local)
        inside = np.zeros(len(r), dtype=bool)
        for poly in self._pack_space_polys:
            inside |= points_in_polygon(pts, poly)
        if not inside.any():
            return scan
        return replace(scan, ranges=np.where(inside, np.nan, r))

    def _final_docking(self) -> bool:
        g = self._dock_goal
        return g is not None and self._navigating and self.pose.distance_to(g) < DOCK_ODOMETRY_M

    def _pack_face_correction(self, scan: LaserScan) -> None:
        """Docking forks-first under a pack: measure its back face on the way in and, once, move the
        pose estimate along the docking axis so the face is where it must be for the pack to sit in
        the middle of the tines. Inside a slot the end wall is hidden behind the pack, so AMCL alone
        knows the position along the slot only from odometry; the face is the landmark there (as a
        pallet's front is for a real forklift). Measured between ``FACE_SAMPLE_RANGE_M`` from the
        dock (the laser's 0.2 m minimum range hides the face closer in), applied when the robot
        comes nearer, from the median of the last samples (AMCL is paused there, ``DOCK_ODOMETRY_M``)."""
        dock = self._face_dock
        if dock is None or not self._navigating or not self.localized:
            return
        d = self.pose.distance_to(dock)
        if d > FACE_SAMPLE_RANGE_M[1]:
            return
        if d >= FACE_SAMPLE_RANGE_M[0]:
            pts = self.pose.transform_points(scan.points_in_base())
            du = pack_face_offset(pts, dock)
            if du is not None and abs(du) <= FACE_MAX_OFFSET_M:
                self._face_samples = [*self._face_samples[-4:], du]
            return
        self._face_dock = None
        if len(self._face_samples) < 3:
            return
        du = float(np.median(self._face_samples))
        shift = np.array([-du * math.cos(dock.yaw), -du * math.sin(dock.yaw)])
        m = self._map_to_odom
        self._map_to_odom = Pose2D(m.x + shift[0], m.y + shift[1], m.yaw)
        if self.amcl is not None and len(getattr(self.amcl, "particles", ())):
            self.amcl.particles[:, :2] += shift

    def _update_amcl(self, odom: Odometry, scan: LaserScan, now: float) -> None:
        # The costmap's unmapped-obstacle cells: beams ending on them do not count against the pose.
        costmap = getattr(self.navigator, "costmap", None) if not self.warming_up else None
        marks = getattr(costmap, "obstacles", None)
        est = self.amcl.update(odom, self._without_pack_spaces(scan), now, unmapped=marks)
        if est is None:
            return
        self._map_to_odom = est.map_to_odom
        self._covariance = np.asarray(est.covariance, dtype=float)
        self._particles = getattr(est, "particles", None)
        self._score = float(getattr(est, "score", 0.0))
        self._localization = self._refine_failed or judge_localization(est)

    # --- initial pose refinement ------------------------------------------------------------
    def _pose_refiner(self) -> Any:
        """The scan matcher for the current map (on AMCL's distance field; rebuilt with the map)."""
        if self._refiner is None or self._refiner_for is not self.amcl:
            from robot.nav.pose_refine import PoseRefiner

            frame = getattr(getattr(self.amcl, "model", None), "frame", None)
            self._refiner = PoseRefiner(self.bundle.grid, frame=frame)
            self._refiner_for = self.amcl
        return self._refiner

    def _refine_initial_pose(self, scan: LaserScan | None, now: float) -> None:
        """Match the first scan after an initial pose against the map around it (before AMCL sees
        the scan): a match seeds AMCL there; no match leaves the robot lost, saying so, with
        global localization as the way out; no scan for REFINE_WAIT_S keeps the pose as given."""
        pending = self._refine
        assert pending is not None
        if self.amcl is None:
            self._refine = None
            return
        if scan is None:
            if now - pending.since > REFINE_WAIT_S:  # no laser: the pose as given, unchecked
                self._refine = None
                self._seed_pose(pending.pose, pending.covariance)
            return
        result = self._pose_refiner().refine(scan, pending.pose)  # nothing in range: kept as given
        self._refine = None
        self.last_refinement = result
        if result.ok:
            # AMCL is seeded once, here (same draws as without refinement), around the matched pose:
            # tight where one place fits clearly best, else with the uncertainty the pose came with
            cap = REFINED_COV if result.unique else LOOSE_COV
            self._seed_pose(result.pose, np.diag(np.minimum(np.diag(pending.covariance), np.diag(cap))))
            return
        self._seed_pose(pending.pose, pending.covariance)
        msg = (f"cannot localize at the initial pose ({pending.pose.x:.2f}, {pending.pose.y:.2f}, "
               f"{math.degrees(pending.pose.yaw):.0f} deg): {result.reason}; set the pose again, or "
               "start global localization")
        self._refine_failed = LocalizationJudgement("lost", msg)
        self._localization = self._refine_failed
        self.record_error(CANNOT_LOCALIZE, msg, "fatal")

    def _clear_refinement(self) -> None:
        self._refine = None
        self._refine_failed = None
        self.errors = [e for e in self.errors if e.code != CANNOT_LOCALIZE]

    def _decide(self, now: float, scan: LaserScan | None, fb: DriveFeedback) -> WheelCommand | None:
        """The wheel set point of this cycle: None while e-stopped (nothing is commanded)."""
        if self._estop:
            return None
        if self._teleop is not None:
            if now <= self._teleop.deadline:
                return self._teleop_command(now, fb)
            self._teleop = None
        if self._pending_goal is not None and not self._start_pending_goal(fb):
            return WheelCommand(0.0, fb.steering_angle_rad)  # stands until the navigator is warm
        if self.navigator is not None and self._navigating and self._pending_goal is None:
            if self._refine is not None:  # a rough initial pose: stand until the scan has checked it
                self._nav_reason = "waiting for the initial pose's scan match"
                return WheelCommand(0.0, fb.steering_angle_rad)
            if self._refine_failed is not None:  # no match: do not drive on a pose that fits nowhere
                self.navigator.cancel()
                self._nav_state, self._nav_reason = NavState.ABORTED, self._refine_failed.reason
                return WheelCommand(0.0, fb.steering_angle_rad)
        if self.navigator is not None and self._navigating and not fb.ok:
            # a drive that lost the host or faulted stops itself; the navigation it served ends
            # here, so the mission fails with the reason instead of waiting on a robot that stands
            self.navigator.cancel()
            faults = "; ".join(fb.faults) or "drives not ready"
            self._nav_state, self._nav_reason = NavState.ABORTED, f"drive fault: {faults}"
            return WheelCommand(0.0, fb.steering_angle_rad)
        if self.navigator is not None and self._navigating:
            margin = self.marking_wall_margin_m
            if scan is not None and margin is not None:
                self._mark_remembered(now, margin)
            mv, mw = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad, self.params)
            out = self.navigator.update(now, self.pose, mv, mw, fb.steering_angle_rad, scan,
                                        localized=self._localization.localized,
                                        mark_obstacles=margin is not None, mark_wall_margin_m=margin or 0.0)
            self._nav_state, self._nav_reason = out.state, out.reason
            return WheelCommand(out.wheel_speed, out.steering_rad)
        return WheelCommand(0.0, fb.steering_angle_rad)

    def _mark_remembered(self, now: float, margin: float) -> None:
        """Put what the collision monitor remembers but the newest scan no longer shows (out of
        view, or in the camera's blind zone) into the costmap, so plans keep clear of it too."""
        memory = getattr(self.collision_monitor, "memory", None)
        costmap = getattr(self.navigator, "costmap", None)
        if memory is None or costmap is None or memory.odom_pose is None or not len(memory):
            return
        pts = memory.points_in_base(older_than=memory.stamp)  # base_link at this cycle's scan
        if len(pts):
            costmap.mark_points(self.pose.transform_points(pts), now, wall_margin_m=margin)

    @property
    def warming_up(self) -> bool:
        """The navigator's background warm-up still runs (navigation waits for it)."""
        w = self._warm_up
        if w is None:
            return False
        if w.running:
            return True
        self._warm_up = None
        if w.error:  # the first plan then compiles by itself (slow, but it works)
            self.record_error("warm_up_failed", f"navigator warm-up failed: {w.error}")
        return False

    def _start_pending_goal(self, fb: DriveFeedback) -> bool:
        """Hand the navigation asked for during the warm-up to the navigator once it is warm;
        True when it was (or was ended: drive fault), False while it still waits."""
        cmd = self._pending_goal
        assert cmd is not None
        if not fb.ok:
            self._pending_goal = None
            faults = "; ".join(fb.faults) or "drives not ready"
            self._nav_state, self._nav_reason = NavState.ABORTED, f"drive fault: {faults}"
            return True
        if self.warming_up or self._nav_state == NavState.PAUSED:
            return False
        self._pending_goal = None
        self._sync_navigator()  # the warm navigator takes up the footprint of now
        self.navigator.set_dock_exempt(self._pack_spaces(cmd.goal if cmd.docking else None))
        self._docked_last = cmd.docking
        self._face_dock = cmd.goal if cmd.docking and not self._loaded else None
        self._dock_goal = self._face_dock
        self._face_samples = []
        self.navigator.set_goal(cmd.goal, cmd.xy_tolerance, cmd.yaw_tolerance, docking=cmd.docking)
        self._nav_state, self._nav_reason = NavState.PLANNING, ""
        return True

    def _cancel_navigation(self) -> None:
        """Cancel the navigator's goal, or the one still waiting for the warm-up (the navigator
        belongs to the warm-up thread until it is done)."""
        if self._pending_goal is not None:
            self._pending_goal = None
        elif self.navigator is not None and not self.warming_up:
            self.navigator.cancel()

    def _teleop_command(self, now: float, fb: DriveFeedback) -> WheelCommand:
        """Operator twist -> robot limits -> collision monitor -> wheel, slowed while the wheel swings.

        The monitor judges the twist the robot can actually drive (after the limits), so an
        over-fast request is clamped, not refused.
        """
        assert self._teleop is not None
        v_in, w_in = self._teleop.v, self._teleop.w
        cap = self.params.loaded_max_speed_mps if self._loaded else None
        if cap is not None and abs(v_in) > cap:
            v_in, w_in = v_in * cap / abs(v_in), w_in * cap / abs(v_in)
        cmd = twist_to_limited_wheel(v_in, w_in, self.params, fb.steering_angle_rad)
        speed = cmd.speed_mps
        if self.collision_monitor is not None and speed != 0.0:
            v, w = wheel_to_twist(speed, cmd.steering_rad, self.params)
            v2, w2, _ = self.collision_monitor.limit(v, w, self._last_scan, now)
            speed *= _scale_factor(v, w, v2, w2)
        speed *= steering_alignment_factor(cmd.steering_rad - fb.steering_angle_rad)
        return WheelCommand(speed, cmd.steering_rad)

    def _command(self, cmd: WheelCommand | None, fb: DriveFeedback) -> None:
        if cmd is None:
            self._cmd_v = self._cmd_w = 0.0
            return
        cmd = limit_wheel_command(cmd, self.params)  # nothing beyond the limits reaches the drives
        self._cmd_v, self._cmd_w = wheel_to_twist(cmd.speed_mps, cmd.steering_rad, self.params)
        self.drivetrain.command(cmd.speed_mps, cmd.steering_rad)

    # --- commands ------------------------------------------------------------------------
    def handle(self, command: ri.Command) -> None:
        """Apply one command from the server; bad input raises ``ValueError`` naming the problem."""
        now = self.clock.now()
        if isinstance(command, ri.EStop):
            self._estop = True
            self._teleop = None
            self.drivetrain.quick_stop()
            if self.navigator is not None and self._nav_state not in TERMINAL:
                self._cancel_navigation()
                self._nav_state, self._nav_reason = NavState.CANCELED, "e-stop"
        elif isinstance(command, ri.Reset):
            self.drivetrain.reset()
            self._estop = False
        elif isinstance(command, ri.Teleop):
            if not (math.isfinite(command.v) and math.isfinite(command.w)):
                raise ValueError(f"teleop twist must be finite, got v={command.v}, w={command.w}")
            if not command.deadman_s > 0:
                raise ValueError(f"teleop deadman_s must be positive, got {command.deadman_s}")
            if self._estop:
                raise ValueError("teleop refused: e-stop is active")
            if self._navigating:
                raise ValueError("teleop refused: navigation is active")
            self._teleop = _Teleop(command.v, command.w, now + command.deadman_s)
        elif isinstance(command, ri.SetInitialPose | ri.GlobalLocalization) and self._mapping is not None:
            raise ValueError("mapping is active: the map being built localizes the robot (stop or cancel "
                             "mapping first)")
        elif isinstance(command, ri.SetInitialPose):
            self._set_initial_pose(command.pose, command.covariance)
        elif isinstance(command, ri.GlobalLocalization):
            if self.amcl is None:
                raise ValueError("no localization available")
            self._clear_refinement()
            self.amcl.global_localization()
            self._localization = GLOBAL_SEARCH
        elif isinstance(command, ri.NavigateTo):
            self._navigate(command)
        elif isinstance(command, ri.CancelNavigation):
            if self.navigator is not None:
                self._cancel_navigation()
                if self._navigating:
                    self._nav_state, self._nav_reason = NavState.CANCELED, "canceled by operator"
        elif isinstance(command, ri.PauseNavigation):
            if self.navigator is not None and self._navigating:
                if self._pending_goal is None:
                    self.navigator.pause()
                self._nav_state = NavState.PAUSED
        elif isinstance(command, ri.ResumeNavigation):
            if self.navigator is not None and self._nav_state == NavState.PAUSED:
                if self._pending_goal is None:
                    self.navigator.resume()
                self._nav_state = NavState.PLANNING
        elif isinstance(command, ri.SetLift):
            lo, hi = self.params.lift_stroke_m
            if not (math.isfinite(command.height_m) and lo <= command.height_m <= hi):
                raise ValueError(f"lift height must be within [{lo}, {hi}] m, got {command.height_m}")
            self._lift_target = command.height_m
            self.drivetrain.command_lift(command.height_m)
        elif isinstance(command, ri.SimSpawnPack | ri.SimRemovePack):
            self._sim_pack_command(command)
        elif isinstance(command, ri.StartMapping):
            self._start_mapping(command)
        elif isinstance(command, ri.StopMapping):
            if self._exploration is not None and self._exploration.active and self._mapping is not None:
                self._stop_exploration()  # saving or dropping the map ends the exploration that builds it
            self._stop_mapping(command)
        elif isinstance(command, ri.StartExploration):
            self._start_exploration(command)
        elif isinstance(command, ri.StopExploration):
            if self._exploration is None or not self._exploration.active:
                self._mapping_refused(command.command_id, "exploration is not active")
            self._stop_exploration()
            self._mapping_answer = (command.command_id, "")
        elif isinstance(command, ri.SetMap):
            if self._mapping is not None:
                self._map_answer = (command.command_id, "mapping is active: stop or cancel it first")
                raise ValueError("map refused: mapping is active: stop or cancel it first")
            try:
                self._set_map(command.grid_yaml_path)
            except Exception as exc:  # any failure keeps the old map; the server is told why
                reason = str(exc) or type(exc).__name__
                self._map_answer = (command.command_id, reason)
                raise ValueError(f"map refused: {reason}") from exc
            self._map_answer = (command.command_id, "")
        else:
            raise ValueError(f"unknown command {type(command).__name__}")

    def _sim_pack_command(self, command: ri.SimSpawnPack | ri.SimRemovePack) -> None:
        if self._sim is None:
            raise ri.CommandRefused("not_simulated", "packs can only be spawned or removed in simulation")
        from robot.sim.packs import PackRefused

        try:
            if isinstance(command, ri.SimSpawnPack):
                p = command.pose
                if not isinstance(p, Pose2D):
                    raise PackRefused(f"pack pose must be a Pose2D, got {type(p).__name__}")
                self._sim.simulator.spawn_pack(command.pack_id, p)
            else:
                self._sim.simulator.remove_pack(command.pack_id)
        except PackRefused as exc:
            raise ri.CommandRefused("pack_refused", str(exc)) from exc

    @property
    def _navigating(self) -> bool:
        return self._nav_state in ACTIVE

    def _set_initial_pose(self, pose: Pose2D, covariance: np.ndarray | None, refine: bool = True) -> None:
        if not all(math.isfinite(c) for c in pose.as_tuple()):
            raise ValueError(f"initial pose must be finite, got {pose}")
        cov = DEFAULT_INITIAL_COV.copy() if covariance is None else np.asarray(covariance, dtype=float)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError("initial pose covariance must be a finite 3x3 matrix")
        self._clear_refinement()
        if refine and self.amcl is not None:  # the next scan refines it (see _refine_initial_pose),
            # and only then seeds AMCL; meanwhile the state shows the pose as given, unchecked
            assert self._odom is not None
            self._map_to_odom = pose.compose(self._odom.pose.inverse())
            self._covariance = cov
            self._localization, self._score = POSE_UNCHECKED, 0.0
            self._refine = _PendingRefinement(pose, cov, self.clock.now())
            return
        self._seed_pose(pose, cov)

    def _seed_pose(self, pose: Pose2D, cov: np.ndarray) -> None:
        assert self._odom is not None
        self._map_to_odom = pose.compose(self._odom.pose.inverse())
        self._covariance = cov
        if self.amcl is not None:
            self.amcl.set_initial_pose(pose, cov)
        # The operator's word until a scan has checked it (without AMCL nothing ever will).
        self._localization = POSE_UNCHECKED
        self._score = 0.0

    def _navigate(self, command: ri.NavigateTo) -> None:
        self._nav_command_id = command.command_id
        try:
            self._accept_navigation(command)
        except ValueError as exc:  # refused: the outcome of *this* command (its id says so)
            if self._navigating:  # the goal it replaces does not drive on unreported
                self._cancel_navigation()
            why = str(exc)
            self._nav_state = NavState.ABORTED
            self._nav_reason = why if why.startswith("navigation refused") else f"navigation refused: {why}"
            raise

    def _accept_navigation(self, command: ri.NavigateTo) -> None:
        g = command.goal
        if not all(math.isfinite(c) for c in g.as_tuple()):
            raise ValueError(f"goal must be finite, got {g}")
        if not (command.xy_tolerance > 0 and command.yaw_tolerance > 0):
            raise ValueError("goal tolerances must be positive")
        if self.navigator is None:
            raise ValueError("navigation is not available")
        if self._estop:
            raise ValueError("navigation refused: e-stop is active")
        self._teleop = None
        if self._mapping is not None:
            self._navigator_on_mapped_grid()
        self._goal = g
        if self.warming_up:
            self._pending_goal = command
            self._nav_state, self._nav_reason = NavState.PLANNING, "waiting for the navigator's warm-up"
            return
        self._pending_goal = None
        self._sync_navigator()
        self.navigator.set_dock_exempt(self._pack_spaces(g if command.docking else None))
        self._docked_last = command.docking
        self._face_dock = g if command.docking and not self._loaded else None
        self._dock_goal = self._face_dock
        self._face_samples = []
        self.navigator.set_goal(g, command.xy_tolerance, command.yaw_tolerance, docking=command.docking)
        self._nav_state, self._nav_reason = NavState.PLANNING, ""

    def _set_map(self, yaml_path: str) -> None:
        """Switch to the map at ``yaml_path``, all or nothing: on any failure the old map, AMCL and
        navigator stay as they were."""
        bundle = load_map(yaml_path)  # raises MapFileError (a ValueError) when invalid
        keep = self.pose
        old = (self.bundle, self.amcl, self.navigator)
        try:
            self.bundle = bundle
            self.amcl = self._make_amcl()
            self.navigator = self._make_navigator()
        except Exception:
            self.bundle, self.amcl, self.navigator = old
            raise
        if self._nav_state in ACTIVE and old[2] is not None:
            if self._pending_goal is not None:
                self._pending_goal = None
            elif not self.warming_up:  # a warming navigator is dropped with its thread
                old[2].cancel()
            self._nav_state, self._nav_reason = NavState.CANCELED, "map changed"
        self.map_yaml = yaml_path
        self._set_initial_pose(keep, self._covariance, refine=False)  # the pose was the robot's own

    # --- mapping mode (robot.runtime.mapping_mode) ------------------------------------------
    @property
    def mapping(self) -> bool:
        """Is the robot mapping (localized by the map it builds)?"""
        return self._mapping is not None

    @property
    def mapping_grid(self) -> Any:
        """The growing map (refreshed at most every mapping_mode.GRID_PERIOD_S), or None."""
        return self._mapping.grid if self._mapping is not None else None

    @property
    def live_mapper(self) -> Any:
        """The ``robot.slam.live.LiveMapper`` of the mapping in progress, or None."""
        return self._mapping.mapper if self._mapping is not None else None

    def _mapping_refused(self, command_id: int, why: str) -> None:
        self._mapping_answer = (command_id, why)
        st = self._mapping_status or ri.MappingStatus()
        self._mapping_status = replace(st, command_id=command_id, refused=why)
        raise ValueError(f"mapping refused: {why}")

    def _start_mapping(self, command: ri.StartMapping) -> None:
        """Drop the map and localize by the one being built, in the frame the robot is in now
        (its map_to_odom stays: a localized robot keeps its coordinates)."""
        from robot.runtime.mapping_mode import MAPPING_COV, MappingSession

        if self._mapping is not None:
            self._mapping_refused(command.command_id, "mapping is already active")
        if self._estop:
            self._mapping_refused(command.command_id, "e-stop is active")
        if self._navigating:
            self._mapping_refused(command.command_id, "navigation is active")
        if self._warm_up is not None and not self._warm_up.slam_ready:  # its thread loads them first
            self._mapping_refused(command.command_id, ri.MAPPING_WARMING_UP)
        if not (isinstance(command.resolution, int | float) and 0.01 <= command.resolution <= 0.5):
            self._mapping_refused(command.command_id, f"resolution must be within 0.01..0.5 m, got "
                                  f"{command.resolution!r}")
        _warm_up_slam()  # loaded already after a background warm-up; a stepped stack loads it here
        self._clear_refinement()
        self._mapping = MappingSession(self._map_to_odom, float(command.resolution), self.clock.now())
        self._mapping_answer = (command.command_id, "")
        self._map_before_mapping = self.map_yaml
        self._covariance = MAPPING_COV.copy()
        self._particles = None
        self._localization = MAPPING_LOCALIZED
        self._score = 1.0
        self._mapping_status = self._mapping.status(self._mapping_answer)

    def _mapping_step(self, odom: Odometry, scan: LaserScan | None, now: float) -> None:
        m = self._mapping
        m.observe(scan, odom.pose, now)
        self._map_to_odom = m.pose_of(odom.pose).compose(odom.pose.inverse())
        self._mapping_status = m.status(self._mapping_answer)

    def _stop_mapping(self, command: ri.StopMapping) -> None:
        """Save (or discard) the map being built and run localized on the result."""
        from robot.slam.live import TooFewScans

        m = self._mapping
        if m is None:
            self._mapping_refused(command.command_id, "mapping is not active")
        if self._navigating:
            self._mapping_refused(command.command_id, "navigation is active: cancel it first")
        if command.discard:
            self._mapping = None
            self._mapping_answer = (command.command_id, "")
            self._mapping_status = m.status(self._mapping_answer, active=False)
            self._end_mapping_on(self._map_before_mapping, refine=True)
            return
        if not command.out_dir:
            self._mapping_refused(command.command_id, "no output directory given")
        try:
            yaml_path = m.save(command.out_dir, Path(command.out_dir).name or "map")
        except (TooFewScans, OSError, ValueError) as exc:
            self._mapping_answer = (command.command_id, str(exc))
            self._mapping_status = m.status(self._mapping_answer)
            raise ValueError(f"mapping refused: {exc}") from exc
        self._map_to_odom = m.pose_of(self.odometry_now.pose).compose(self.odometry_now.pose.inverse())
        self._mapping = None
        self._mapping_answer = (command.command_id, "")
        self._mapping_status = m.status(self._mapping_answer, active=False, saved_yaml=yaml_path)
        self._end_mapping_on(yaml_path, refine=False)

    def _end_mapping_on(self, yaml_path: str, refine: bool) -> None:
        """Run localized on ``yaml_path`` again (the saved map, or the old one after a discard,
        where the pose is checked against it by a scan match first)."""
        try:
            self._set_map(yaml_path)
        except Exception as exc:  # the map cannot be loaded: the robot stays lost, saying so
            self._localization = LocalizationJudgement("lost", f"cannot load the map {yaml_path}: {exc}")
            self.record_error("map_after_mapping", str(self._localization.reason), "fatal")
            return
        if refine:
            self._set_initial_pose(self.pose, DEFAULT_INITIAL_COV.copy())

    def _navigator_on_mapped_grid(self) -> None:
        """A navigation while mapping plans on the map built so far (unknown cells are never
        free to plan through): a navigator is made over the current grid."""
        from robot.slam.live import known_part

        grid = self._mapping.mapper.grid()
        if grid is None:
            raise ValueError("navigation refused: nothing mapped yet")
        from robot.runtime.exploration_mode import planning_grid

        grid = planning_grid(self._mapping.mapper, self.pose, self.params)  # (explore) see there
        grid = known_part(grid)  # the canvas' unknown margins are nothing to plan over
        if self.navigator is not None and not self.warming_up:
            self.navigator.close()
        elif self.warming_up:
            raise ValueError("navigation refused: the navigator still warms up")
        self.bundle = MapBundle(grid, name="mapping")
        self.navigator = self._make_navigator()
        self._sync_navigator()

    # --- exploration (robot.runtime.exploration_mode) ----------------------------------------
    @property
    def exploration(self) -> Any:
        """The ``ExplorationSession`` of the last StartExploration (its outcome stays), or None."""
        return self._exploration

    def _start_exploration(self, command: ri.StartExploration) -> None:
        """Explore (frontier by frontier) in mapping mode; starts mapping if it is not on."""
        from robot.runtime.exploration_mode import ExplorationSession

        t = command.time_limit_s
        if t is not None and not (isinstance(t, int | float) and math.isfinite(t) and t > 0):
            self._mapping_refused(command.command_id, f"time_limit_s must be a positive number, got {t!r}")
        if self._exploration is not None and self._exploration.active:
            self._mapping_refused(command.command_id, "exploration is already active")
        if self._estop:
            self._mapping_refused(command.command_id, "e-stop is active")
        if self._navigating:
            self._mapping_refused(command.command_id, "navigation is active")
        if self._mapping is None:
            self._start_mapping(ri.StartMapping(command.command_id))
        self._teleop = None
        self._exploration = ExplorationSession(command.command_id, self.clock.now(), t, self.params)
        self._mapping_answer = (command.command_id, "")

    def _stop_exploration(self) -> None:
        if self._exploration.stop() and self._navigating:
            self._cancel_navigation()
            self._nav_state, self._nav_reason = NavState.CANCELED, "exploration stopped"

    def _exploration_step(self, now: float) -> None:
        m = self._mapping
        from robot.runtime.exploration_mode import planning_grid

        action = self._exploration.step(now, m.grid_version, self.pose, self._nav_state, self._nav_reason,
                                        lambda: planning_grid(m.mapper, self.pose, self.params))
        if action is None:
            return
        if action.kind == "cancel":
            if self._navigating:
                self._cancel_navigation()
                self._nav_state, self._nav_reason = NavState.CANCELED, "exploration: next frontier"
            return
        from robot.runtime.exploration_mode import GOAL_XY_TOL_M, GOAL_YAW_TOL_RAD

        try:
            self._navigate(ri.NavigateTo(action.goal, GOAL_XY_TOL_M, GOAL_YAW_TOL_RAD,
                                         command_id=self._exploration.command_id))
        except ValueError as exc:
            self._exploration.goal_refused(str(exc))

    def _mapping_status_now(self) -> ri.MappingStatus | None:
        st, ex = self._mapping_status, self._exploration
        if st is None or ex is None:
            return st
        return replace(st, exploring=ex.active, explore_outcome=ex.outcome, explore_reason=ex.reason)

    def _take_mapping_grid(self) -> OccupancyGrid | None:
        m = self._mapping
        if m is None or m.grid is None or m.grid_version == self._grid_published:
            return None
        self._grid_published = m.grid_version
        return m.grid

    # --- cheap read-outs (runner, tests) ----------------------------------------------------
    @property
    def nav_state(self) -> str:
        return self._nav_state

    @property
    def nav_reason(self) -> str:
        return self._nav_reason

    @property
    def estop(self) -> bool:
        return self._estop

    @property
    def localized(self) -> bool:
        return self._localization.localized

    @property
    def localization(self) -> LocalizationJudgement:
        """The judgement the navigator drives by (see robot.nav.localization)."""
        return self._localization

    @property
    def pose_settled(self) -> bool:
        """Is the pose certain enough to put scans into the costmap (see MARKING_MAX_STD_M)?"""
        c = self._covariance
        return bool(self.localized and math.sqrt(max(c[0, 0] + c[1, 1], 0.0)) <= MARKING_MAX_STD_M
                    and math.sqrt(max(c[2, 2], 0.0)) <= MARKING_MAX_STD_YAW_RAD)

    @property
    def marking_wall_margin_m(self) -> float | None:
        """How far from mapped walls scans may mark the costmap: 0 when the pose is settled; while
        it is localized but a few cm uncertain (the depth camera's narrow view often keeps it at
        4-6 cm), three standard deviations of the position plus the heading's at the camera's
        range, so a box in the open is still marked but no wall gets a ghost; None: no marking."""
        if self.pose_settled:
            return 0.0
        c = self._covariance
        std_xy = math.sqrt(max(c[0, 0] + c[1, 1], 0.0))
        std_yaw = math.sqrt(max(c[2, 2], 0.0))
        if not (self.localized and std_xy <= MARKING_LOOSE_MAX_STD_M
                and std_yaw <= MARKING_LOOSE_MAX_STD_YAW_RAD):
            return None
        return 3.0 * (std_xy + std_yaw * MARKING_LOOSE_RANGE_M)

    @property
    def measured_twist(self) -> tuple[float, float]:
        """(v, w) of base_link from the latest drive feedback."""
        fb = self._last_feedback
        assert fb is not None
        return wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad, self.params)

    @property
    def commanded_twist(self) -> tuple[float, float]:
        """(v, w) actually sent to the drives in the last cycle (after monitor and limits)."""
        return self._cmd_v, self._cmd_w

    @property
    def last_plan(self) -> Any:
        """The navigator's current global plan (a ``robot.nav.path.Path``) or None."""
        nav = self.navigator
        return nav.global_path if nav is not None else None

    @property
    def last_scan(self) -> LaserScan | None:
        """The newest scan the stack has taken (None before the first); recordings read it."""
        return self._last_scan

    @property
    def odometry_now(self) -> Odometry:
        """The wheel odometry of the last cycle (base_link in ``odom``, with its stamp)."""
        assert self._odom is not None
        return self._odom

    def sim_truth_of_estimate(self) -> Pose2D | None:
        """Ground truth at the instant of the estimate (its odometry's stamp); simulation only."""
        return self._truth_of_estimate()

    def sim_truth(self) -> Pose2D | None:
        """Ground truth of base_link (simulation only; evaluation and ``RobotState.sim_truth``)."""
        return self._sim.truth() if self._sim is not None else None

    @property
    def simulation(self) -> Any:
        """The simulation's handles (``robot.runtime.simbuild.SimHandles``: truth probe, other
        forklifts of a shared world); None on hardware. Never used by the control path."""
        return self._sim

    def sim_collision(self) -> bool:
        """Has the true footprint touched the world at any simulator step so far (simulation only)?"""
        return bool(self._sim.ever_collided()) if self._sim is not None else False

    # --- state ----------------------------------------------------------------------------
    def record_error(self, code: str, message: str, level: str = "warning") -> None:
        self.errors.append(ri.RobotError(code, message, level))
        del self.errors[:-MAX_ERRORS]

    def state(self) -> ri.RobotState:
        fb = self._last_feedback
        assert fb is not None
        v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad, self.params)
        errors = list(self.errors)
        # A quick stop the operator asked for (e-stop) is a state, not a fault: "estop" says it.
        errors += [ri.RobotError("drive_fault", f, "warning" if "quick stop" in f else "fatal")
                   for f in fb.faults]
        warming = self.warming_up
        nav = None if warming else self.navigator  # its paths are the warm-up's while it runs
        scan_pts = None
        if self._last_scan is not None and self.config.publish_scan_points > 0:
            pts = self.pose.transform_points(self._last_scan.points_in_base())
            step = max(1, len(pts) // self.config.publish_scan_points)
            scan_pts = pts[::step]
        parts = None
        if self._particles is not None and self.config.publish_particles > 0:
            p = np.asarray(self._particles)
            parts = p[:: max(1, len(p) // self.config.publish_particles), :3]
        return ri.RobotState(
            stamp=self.clock.now(), pose=self.pose, covariance=self._covariance.copy(),
            localized=self._localization.localized, localization_score=self._score,
            localization_level=self._localization.level, localization_reason=self._localization.reason,
            v=v, w=w,
            steering_rad=fb.steering_angle_rad, lift_height_m=fb.lift_height_m,
            drives_ok=fb.ok, homed=fb.homed, estop=self._estop, nav_state=str(self._nav_state),
            nav_command_id=self._nav_command_id,
            nav_reason=self._nav_reason, goal=self._goal, errors=errors,
            global_path=None if nav is None or nav.global_path is None else np.asarray(nav.global_path.poses),
            local_path=None if nav is None or nav.local_path is None else np.asarray(nav.local_path),
            scan_points=scan_pts, particles=parts,
            # the truth of the instant the estimate is of (its feedback's stamp), not of now: under
            # load the simulated world runs ahead of the control loop, which is no estimate error
            sim_truth=self._truth_of_estimate(),
            collision=bool(self._sim.in_collision()) if self._sim is not None else False,
            robot_contacts=self._sim.robot_contacts() if self._sim is not None else [],
            sim_collision_steps=self._sim.collision_steps()[0] if self._sim is not None else 0,
            sim_robot_collision_steps=self._sim.collision_steps()[1] if self._sim is not None else 0,
            map_yaml=self.map_yaml, map_command_id=self._map_answer[0], map_refused=self._map_answer[1],
            warming_up=warming, odom_pose=self._odom.pose if self._odom is not None else None,
            lift_current_a=fb.lift_current_a, load_detected=self._load.detected, loaded=self._loaded,
            lift_homed=fb.lift_homed,
            sim_packs=self._sim.pack_states() if self._sim is not None else None,
            mapping=self._mapping_status_now(), mapping_grid=self._take_mapping_grid(),
        )

    def _truth_of_estimate(self) -> Pose2D | None:
        if self._sim is None or self._odom is None:
            return None
        return self._sim.truth_at(self._odom.stamp)

    def close(self) -> None:
        """Stop simulation threads and release the bus."""
        if self.navigator is not None:
            self.navigator.close()
        close = getattr(self.drivetrain, "close", None)
        if callable(close):
            close()
        if self._sim is not None:
            self._sim.close()
