"""Building the simulated forklift for the runtime: the only runtime code that knows the simulator.

``build_simulation`` turns a ``RuntimeConfig`` into the simulated world and hands the stack only
what real hardware would offer, a ``DriveTrain``, a scan source and a clock, plus a small
ground-truth probe (``truth``, ``truth_at``, ``in_collision``) that the stack copies into
``RobotState.sim_truth`` and ``RobotState.collision`` and that the scenario runner judges trials
by. The control path never touches the simulator object.

Clocks: ``sim_speed=None`` -> a ``SteppedClock`` with the simulator as listener (deterministic, as
fast as the machine allows; whoever runs the loop advances it); otherwise a ``RealTimeClock``
scaled by ``sim_speed`` with the simulator stepping itself in its own thread.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from robot.drivetrain import DriveTrain
from robot.geometry import Pose2D
from robot.mapfile import MapBundle
from robot.messages import LaserScan
from robot.runtime.config import BoxObstacle, CircleObstacle, RuntimeConfig
from robot.sim.clock import Clock, RealTimeClock, SteppedClock
from robot.sim.physics import DEFAULT_SLIP, IDEAL
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, Circle, World

SIM_STEP_S = 0.005  # real time: the simulator thread's step
FAST_STEP_S = 0.01  # stepped clock: 10 ms sub-steps (drive lags are 30-50 ms; 5 mm of travel per step)


class NewScans:
    """Wraps "newest scan" into "a scan not seen before, else None", so AMCL sees each scan once."""

    def __init__(self, newest: Callable[[], LaserScan | None]) -> None:
        self._newest = newest
        self._last_stamp: float | None = None

    def __call__(self) -> LaserScan | None:
        scan = self._newest()
        if scan is None or scan.stamp == self._last_stamp:
            return None
        self._last_stamp = scan.stamp
        return scan


@dataclass
class SimHandles:
    simulator: ForkliftSimulator
    drivetrain: DriveTrain
    scan_source: Callable[[], LaserScan | None]
    clock: Clock
    start_pose: Pose2D
    extra: Any = None  # backend resources to release (e.g. the CAN network)
    warnings: list[str] = field(default_factory=list)  # start-up problems, reported in RobotState.errors

    def truth(self) -> Pose2D:
        return self.simulator.ground_truth()

    def truth_at(self, t: float) -> Pose2D:
        return self.simulator.ground_truth_at(t)

    def in_collision(self) -> bool:
        return self.simulator.in_collision

    def ever_collided(self) -> bool:
        return self.simulator.ever_collided

    def close(self) -> None:
        self.simulator.stop()
        if self.extra is not None:
            close = getattr(self.extra, "close", None)
            if callable(close):
                close()


def world_obstacles(config: RuntimeConfig) -> list[Box | Circle]:
    out: list[Box | Circle] = []
    for ob in config.obstacles:
        if isinstance(ob, BoxObstacle):
            out.append(Box(ob.x, ob.y, ob.yaw, ob.length, ob.width))
        elif isinstance(ob, CircleObstacle):
            out.append(Circle(ob.x, ob.y, ob.radius))
    return out


def build_simulation(config: RuntimeConfig, bundle: MapBundle) -> SimHandles:
    """The simulated forklift in the map's true world plus the config's unknown obstacles."""
    start = config.start_pose or bundle.station("start")
    world = World(bundle.grid, world_obstacles(config))
    sim = ForkliftSimulator(
        world, config.sim_params or config.params, seed=config.seed, start_pose=start,
        slip=DEFAULT_SLIP if config.sim_noise else IDEAL,
        laser=config.sensor == "laser", depth=config.sensor == "depth",
        laser_noise_std=0.012 if config.sim_noise else 0.0,
        laser_dropout_prob=0.001 if config.sim_noise else 0.0,
    )
    clock: Clock
    if config.fast:
        clock = SteppedClock(max_step=FAST_STEP_S)
        sim.attach(clock)
    else:
        clock = RealTimeClock(config.sim_speed or 1.0)
    if not config.fast:
        sim.run_realtime(clock, SIM_STEP_S)
    extra = None
    warnings: list[str] = []
    if config.resolved_backend == "direct":
        drivetrain: DriveTrain = sim.make_direct_drivetrain(params=config.params)
    else:
        try:
            drivetrain, extra = _can_drivetrain(config, sim, clock)
        except Exception as exc:
            if config.backend != "auto":
                sim.stop()
                raise
            # "auto" prefers CANopen; if its start-up fails (e.g. the host heartbeat cannot be kept
            # on an overloaded machine) the robot still comes up, on the same drive models, and
            # says so in its state instead of leaving the station without a robot.
            warnings.append(f"CANopen backend failed to start ({exc}); running on the direct backend")
            drivetrain = sim.make_direct_drivetrain(params=config.params)
    scans = NewScans(sim.scan_source(config.sensor))
    return SimHandles(sim, drivetrain, scans, clock, start, extra, warnings)


_channel_counter = itertools.count()


class _Closer:
    def __init__(self, *fns: Callable[[], None]) -> None:
        self._fns = fns

    def close(self) -> None:
        for fn in self._fns:
            fn()


SIM_HEARTBEAT_TOLERANCE = 3.0  # see _can_drivetrain


def _can_drivetrain(config: RuntimeConfig, sim: ForkliftSimulator, clock: Clock) -> tuple[DriveTrain, Any]:
    """CANopen over python-can's virtual bus, with simulated controllers around the simulator's drives.

    The host side is the same ``CanDriveTrain`` that drives real controllers; start-up includes
    the steering homing on the end switches, as on the robot. Each stack gets its own virtual
    channel (``<channel>.<pid>.<n>``) so that several simulated robots in one process never
    hear each other.
    """
    from robot.can.bus import CanBusConfig as BusConfig
    from robot.can.master import MasterConfig
    from robot.sim.canopen_drives import attach_can_drivetrain

    if config.can.interface != "virtual":
        raise ValueError("the simulated drives live on python-can's virtual bus, not "
                         f"{config.can.interface!r}; set sim=False to use real drives")
    channel = f"{config.can.channel}.{os.getpid()}.{next(_channel_counter)}"
    # The drives count heartbeat time on the simulated clock; in real time sped up N times, the
    # host's wall-clock tolerance would shrink N-fold (20 ms at 5x: homing then fails on a busy
    # machine). Scale period and timeout so the wall-clock figures stay those of the real robot.
    # The simulated world also shares this host with the whole stack (no real-time scheduling),
    # so its drives tolerate SIM_HEARTBEAT_TOLERANCE times the real robot's timeout; the real
    # robot's figures (MasterConfig defaults) are what the CANopen tests check on a stepped clock.
    speed = max(1.0, config.sim_speed or 1.0)
    base = MasterConfig()
    master_cfg = MasterConfig(bus=BusConfig("virtual", channel, config.can.bitrate),
                              heartbeat_period_s=base.heartbeat_period_s * speed,
                              heartbeat_timeout_s=base.heartbeat_timeout_s * speed * SIM_HEARTBEAT_TOLERANCE)
    drivetrain, drives = attach_can_drivetrain(sim, clock, channel=channel, home=True, config=master_cfg,
                                               host_params=config.params)
    return drivetrain, _Closer(drives.stop)
