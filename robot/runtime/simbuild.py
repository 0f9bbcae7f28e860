"""Building the simulated forklift for the runtime: the only runtime code that knows the simulator.

``build_simulation`` turns a ``RuntimeConfig`` into the simulated world and hands the stack only
what real hardware would offer, a ``DriveTrain``, a scan source and a clock, plus a small
ground-truth probe (``truth``, ``in_collision``) that the stack copies into ``RobotState.sim_truth``
and ``RobotState.collision`` and that the scenario runner judges trials by. The control path
never touches the simulator object.

Clocks: ``sim_speed=None`` -> a ``SteppedClock`` with the simulator as listener (deterministic, as
fast as the machine allows; whoever runs the loop advances it); otherwise a ``RealTimeClock``
scaled by ``sim_speed`` with the simulator stepping itself in its own thread.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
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

SIM_STEP_S = 0.005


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

    def truth(self) -> Pose2D:
        return self.simulator.ground_truth()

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
        world, config.params, seed=config.seed, start_pose=start,
        slip=DEFAULT_SLIP if config.sim_noise else IDEAL,
        laser=config.sensor == "laser", depth=config.sensor == "depth",
        laser_noise_std=0.012 if config.sim_noise else 0.0,
        laser_dropout_prob=0.001 if config.sim_noise else 0.0,
    )
    clock: Clock
    if config.fast:
        clock = SteppedClock(max_step=SIM_STEP_S)
        sim.attach(clock)
    else:
        clock = RealTimeClock(config.sim_speed or 1.0)
    extra = None
    if config.resolved_backend == "direct":
        drivetrain: DriveTrain = sim.make_direct_drivetrain()
    else:
        drivetrain, extra = _can_drivetrain(config, sim, clock)
    if not config.fast:
        sim.run_realtime(clock, SIM_STEP_S)
    return SimHandles(sim, drivetrain, NewScans(sim.scan_source(config.sensor)), clock, start, extra)


def _can_drivetrain(config: RuntimeConfig, sim: ForkliftSimulator, clock: Clock) -> tuple[DriveTrain, Any]:
    """CANopen over the configured python-can bus, with the simulated slaves on the same bus."""
    try:
        from robot.sim.canopen_drives import start_simulated_drives  # type: ignore[attr-defined]
    except ImportError as exc:
        raise ValueError(f"the CANopen backend is not available yet ({exc}); use backend 'direct'") from exc
    return start_simulated_drives(config, sim, clock)
