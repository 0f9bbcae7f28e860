"""The simulated forklift: the one place that wires drives, body, world and sensors together.

Each step: the drive models advance (they hold what the controllers would measure), the body
moves with the drives' TRUE wheel speed and angle (mean over the step), the footprint is checked
against the world, and the sensors fire at their own rates from the TRUE pose. The robot side
reaches all this only through a drive train (``make_direct_drivetrain`` here, or the simulated
CANopen slaves elsewhere, over the very same drive models) and the scan sources.

Two ways to run: as a ``SteppedClock`` listener (``attach(clock)``, deterministic, as fast as the
machine allows) or in its own thread following a real-time clock (``run_realtime(clock)``).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from robot.geometry import Pose2D
from robot.messages import LaserScan
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.payload import pack_polygon
from robot.runtime.clock import Clock, SteppedClock
from robot.sim.bodies import Body, ContactJudge, body_of
from robot.sim.direct import DirectDriveTrain
from robot.sim.drives import LiftDriveModel, SteeringDriveModel, TractionDriveModel
from robot.sim.packs import PackWorld
from robot.sim.physics import DEFAULT_SLIP, ForkliftBody, SlipModel
from robot.sim.sensors import SimDepthSensor, SimLaser
from robot.sim.world import World

ScanListener = Callable[[LaserScan], None]
SCAN_KINDS = ("laser", "depth")
TRUTH_HISTORY_S = 3.0  # ground truth kept this long, to pair it with an estimate made from older feedback


class ForkliftSimulator:
    """Drive models + tricycle body + world + sensors, stepped as one.

    ``params`` are the TRUE figures of the simulated robot (e.g. its real 0.0625 m wheel); the
    robot side may be configured with other ones (``make_direct_drivetrain(params=...)``).
    ``steering_start_angle_rad`` is the wheel's unknown angle at power-up (the encoder's zero).
    """

    def __init__(self, world: World, params: RobotParams = DEFAULT_PARAMS, seed: int = 0,
                 start_pose: Pose2D | None = None, slip: SlipModel = DEFAULT_SLIP,
                 steering_start_angle_rad: float = 0.0, laser: bool = True, depth: bool = True,
                 laser_noise_std: float = 0.012, laser_dropout_prob: float = 0.001,
                 check_collisions: bool = True) -> None:
        self.world = world
        self.params = params
        self.seed = seed
        seeds = np.random.SeedSequence(seed).spawn(6)
        rngs = [np.random.default_rng(s) for s in seeds]
        self.traction = TractionDriveModel(params, rngs[0])
        self.steering = SteeringDriveModel(params, rngs[1], start_angle_rad=steering_start_angle_rad)
        self.lift = LiftDriveModel(params, rngs[2])
        self.start_pose = start_pose or Pose2D()
        self.body = ForkliftBody(params, rngs[3], self.start_pose, slip)
        self.sensors: dict[str, SimLaser | SimDepthSensor] = {}
        if laser:
            self.sensors["laser"] = SimLaser(world, params, rngs[4], laser_noise_std, laser_dropout_prob)
        if depth:
            self.sensors["depth"] = SimDepthSensor(world, params, rngs[5])
        self.check_collisions = check_collisions
        self.packs = PackWorld(world, params, self.lift)  # battery packs (robot.sim.packs)
        self.lock = threading.RLock()
        self._time = 0.0
        self._scans: dict[str, LaserScan | None] = dict.fromkeys(SCAN_KINDS)
        self._next_scan = dict.fromkeys(self.sensors, 0.0)
        self._listeners: dict[str, list[ScanListener]] = {k: [] for k in SCAN_KINDS}
        self._in_collision = world.in_collision(self.start_pose, params) if check_collisions else False
        self.collision_count = int(self._in_collision)  # steps that ended in contact
        self.ever_collided = self._in_collision
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._packs_changed = False
        self._truth_t: deque[float] = deque([0.0])
        self._truth: deque[Pose2D] = deque([self.start_pose])
        # other forklifts of a shared world (robot.sim.bodies): what the sensors see of them, and
        # the robot-robot judge (fed by robot.runtime.process with equal instants of both sides)
        self.bodies: list[Body] = []
        self.judge = ContactJudge()

    # --- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Simulated time (s); also the stamp clock of the drive feedback and the scans."""
        return self._time

    def attach(self, clock: SteppedClock) -> None:
        """Step with a stepped clock: every ``clock.sleep`` advances the world with it."""
        clock.add_listener(self.step)

    def step(self, t: float, dt: float) -> None:
        """Advance from time ``t`` by ``dt`` seconds (the ``SteppedClock`` listener signature)."""
        if not (dt >= 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
        with self.lock:
            s0, a0 = self.traction.wheel_speed_mps_true, self.steering.angle_rad_true
            h0 = self.lift.height_m_true
            self.traction.step(dt)
            self.steering.step(dt)
            self.lift.step(dt)
            s1, a1 = self.traction.wheel_speed_mps_true, self.steering.angle_rad_true
            moved = s0 != 0.0 or s1 != 0.0 or self.lift.height_m_true != h0 or self._packs_changed
            self._packs_changed = False
            self.body.step(dt, 0.5 * (s0 + s1), 0.5 * (a0 + a1))
            if self.packs.packs:
                self.packs.step(self.body.pose)
            self._time = t + dt
            self._truth_t.append(self._time)
            self._truth.append(self.body.pose)
            while self._truth_t[0] < self._time - TRUTH_HISTORY_S and len(self._truth_t) > 2:
                self._truth_t.popleft()
                self._truth.popleft()
            if self.check_collisions and moved:
                self._in_collision = (self.world.in_collision(self.body.pose, self.params)
                                      or (bool(self.packs.packs) and self.packs.colliding(self.body.pose)))
            if self._in_collision:
                self.collision_count += 1
                self.ever_collided = True
            fired = []
            for kind, sensor in self.sensors.items():
                if self._time + 1e-9 >= self._next_scan[kind]:
                    scan = sensor.scan(self.body.pose, self._time)
                    self._scans[kind] = scan
                    # keep the sensor's own rate, without catching up a backlog after a long step
                    self._next_scan[kind] = max(self._next_scan[kind] + sensor.period_s, self._time)
                    fired.append((kind, scan))
        for kind, scan in fired:
            for fn in self._listeners[kind]:
                fn(scan)

    def run_realtime(self, clock: Clock, step_s: float = 0.005) -> threading.Thread:
        """Step in a daemon thread, following ``clock.now()`` (real or scaled time); ``stop()`` ends it."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the simulator is already running in real time")
        if not step_s > 0:
            raise ValueError("step_s must be positive")
        self._stop.clear()

        def loop() -> None:
            while not self._stop.is_set():
                target = clock.now()
                while self._time + step_s <= target and not self._stop.is_set():
                    self.step(self._time, step_s)
                clock.sleep(step_s)

        self._thread = threading.Thread(target=loop, name="forklift-sim", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    # --- other forklifts (a shared world, robot.sim.bodies) ---------------------------------
    def set_bodies(self, bodies: list[Body]) -> None:
        """The other forklifts as they are now: seen by the sensors, judged for contact."""
        with self.lock:
            self.bodies = list(bodies)
            self.world.set_visible_bodies([p for b in bodies for p in b.seen()])

    def _solids(self) -> list[np.ndarray]:
        """This forklift's true outlines (chassis, tines) and the pack on its forks, map frame."""
        pose = self.body.pose
        own = self.world.footprint_polygons(pose, self.params)
        riding = self.packs.on_forks()
        if riding is not None:
            own.append(pack_polygon(riding.pose))
        return own

    def own_body(self, serial: str, t: float) -> Body:
        """This forklift as another process' world sees it (its truth at world time ``t``)."""
        with self.lock:
            riding = self.packs.on_forks()
            return body_of(serial, t, self.body.pose, self.params, riding.pose if riding else None,
                           self.lift.height_m_true, riding.pack_id if riding else "")

    @property
    def robot_contacts(self) -> list[str]:
        """Serials of the forklifts this one touches (truth, at the latest instant judged)."""
        return self.judge.touching_now()

    @property
    def robot_collision_count(self) -> int:
        """Control periods that ended with this forklift touching another one."""
        return self.judge.steps

    @property
    def ever_robot_collided(self) -> bool:
        return self.judge.steps > 0

    @property
    def in_robot_collision(self) -> bool:
        """Does this forklift touch another one (truth, at the latest instant judged)?"""
        return bool(self.robot_contacts)

    # --- what tests and evaluation may see -------------------------------------------------
    def ground_truth(self) -> Pose2D:
        """TRUE pose of base_link in the map frame: for tests and evaluation only."""
        return self.body.pose

    def ground_truth_at(self, t: float) -> Pose2D:
        """TRUE pose at simulated time ``t`` (linear between steps; clamped to the last
        ``TRUTH_HISTORY_S`` and to now). The robot's estimate of an instant is judged against this:
        it is made from drive feedback stamped earlier than the newest simulated step."""
        with self.lock:
            ts, poses = self._truth_t, self._truth
            if t >= ts[-1]:
                return poses[-1]
            if t <= ts[0]:
                return poses[0]
            i = bisect.bisect_right(ts, t)  # ts[i - 1] <= t < ts[i]
            t0, t1, a, b = ts[i - 1], ts[i], poses[i - 1], poses[i]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        dyaw = math.remainder(b.yaw - a.yaw, 2 * math.pi)
        return Pose2D(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.yaw + f * dyaw)

    # --- battery packs (simulation commands; robot.sim.packs) ----------------------------------
    def spawn_pack(self, pack_id: str, pose: Pose2D) -> None:
        """Put a pack on its stand at ``pose``; ``PackRefused`` if the id exists or there is no room."""
        with self.lock:
            self.packs.spawn(pack_id, pose, self.body.pose)
            self._packs_changed = True

    def remove_pack(self, pack_id: str) -> None:
        with self.lock:
            self.packs.remove(pack_id)
            self._packs_changed = True

    def pack_states(self) -> list[tuple[str, Pose2D, bool]]:
        """(id, true pose, on the forks) of every pack: truth, for tests and evaluation."""
        with self.lock:
            return self.packs.states()

    @property
    def in_collision(self) -> bool:
        """Does the footprint touch a wall or an obstacle right now (truth)?"""
        return self._in_collision

    # --- what the robot may see ------------------------------------------------------------
    def latest_scan(self, kind: str = "laser") -> LaserScan | None:
        if kind not in SCAN_KINDS:
            raise ValueError(f"unknown scan kind {kind!r}; expected one of {SCAN_KINDS}")
        return self._scans[kind]

    def scan_source(self, kind: str = "laser") -> Callable[[], LaserScan | None]:
        """A zero-argument callable returning the newest scan of ``kind`` (None before the first)."""
        if kind not in self.sensors:
            raise ValueError(f"no {kind!r} sensor in this simulator (have {sorted(self.sensors)})")
        return lambda: self._scans[kind]

    def add_scan_listener(self, kind: str, fn: ScanListener) -> None:
        """Call ``fn(scan)`` for every new scan of ``kind`` (on the stepping thread)."""
        if kind not in self.sensors:
            raise ValueError(f"no {kind!r} sensor in this simulator (have {sorted(self.sensors)})")
        self._listeners[kind].append(fn)

    def make_direct_drivetrain(self, params: RobotParams | None = None,
                               steering_offset_increments: int | None = None,
                               steering_zero_error_rad: float = 0.0,
                               clock: Clock | None = None) -> DirectDriveTrain:
        """The direct backend over this simulator's drive models.

        ``params``: what the robot side is configured with (default: the true figures).
        ``steering_offset_increments``: the homed zero; default the true one (perfect homing)
        moved by ``steering_zero_error_rad`` (what imprecise homing leaves: commanding 0 then
        puts the wheel at +error while the feedback still reads 0).
        """
        configured = params or self.params
        if steering_offset_increments is None:
            steering_offset_increments = self.steering.offset_increments_true + round(
                steering_zero_error_rad * self.params.steering_increments_per_rad)
        return DirectDriveTrain(self.traction, self.steering, self.lift, configured,
                                steering_offset_increments=steering_offset_increments,
                                clock=clock or self)
