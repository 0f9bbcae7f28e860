"""Building the simulated forklift for the runtime: the only runtime code that knows the simulator.

``build_simulation`` turns a ``RuntimeConfig`` into the simulated world and hands the stack only
what real hardware would offer, a ``DriveTrain``, a scan source and a clock, plus a small
ground-truth probe (``truth``, ``truth_at``, ``in_collision``) that the stack copies into
``RobotState.sim_truth`` and ``RobotState.collision`` and that the scenario runner judges trials
by. The control path never touches the simulator object.

Clock: always a ``SteppedClock`` with the simulator (and the simulated drives) as listeners;
whoever runs the control loop advances it, so simulated time never moves unless the stack moved
it. ``sim_speed`` is only how fast the loop lets it move (``robot.runtime.process`` paces it, at
most ``sim_speed`` times wall time; ``None``: as fast as the machine allows). A world stepping
itself in its own thread against a scaled real-time clock ran ahead of the control loop on a
loaded host (fewer control cycles per simulated second, goals missed, start-up checks failed), and
no two runs were alike; now a served run is as deterministic as a headless one.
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
from robot.runtime.clock import Clock, SteppedClock
from robot.runtime.config import BoxObstacle, CircleObstacle, RuntimeConfig
from robot.runtime.interface import SimPackState
from robot.sim.physics import DEFAULT_SLIP, IDEAL
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, Circle, World

SIM_STEP_S = 0.01  # the stepped clock's sub-steps (drive lags are 30-50 ms; 5 mm of travel per step)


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
        """Touching a wall, an obstacle, a pack, or (a shared world) another forklift."""
        return self.simulator.in_collision or self.simulator.in_robot_collision

    def ever_collided(self) -> bool:
        return self.simulator.ever_collided or self.simulator.ever_robot_collided

    def robot_contacts(self) -> list[str]:
        """Serials of the other forklifts this one touches now (a shared world; truth)."""
        return list(self.simulator.robot_contacts)

    def collision_steps(self) -> tuple[int, int]:
        """Simulator steps that ended in contact so far: (walls/obstacles/packs, other forklifts)."""
        return self.simulator.collision_count, self.simulator.robot_collision_count

    def set_bodies(self, bodies: list) -> None:
        """The other forklifts of a shared world as they are now (``robot.sim.bodies.Body``)."""
        self.simulator.set_bodies(bodies)

    def own_body(self, serial: str, t: float):
        """This forklift's true body at world time ``t``, for the others' worlds."""
        return self.simulator.own_body(serial, t)

    def pack_states(self) -> list[SimPackState]:
        return [SimPackState(pid, Pose2D(float(p.x), float(p.y), float(p.yaw)), bool(on))
                for pid, p, on in self.simulator.pack_states()]

    def take_pack_faults(self) -> list[str]:
        """Faults of the packs (one that cannot be set down) not reported yet."""
        faults = self.simulator.packs.faults
        out, faults[:] = list(faults), []
        return out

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
    """The simulated forklift in the map's true world plus the config's unknown obstacles (the
    world is ``config.world_map_yaml`` when it names one, else ``bundle``, the robot's map)."""
    if config.world_map_yaml:
        from robot.mapfile import load_map

        bundle = load_map(config.world_map_yaml)
    start = config.start_pose or bundle.station("start")
    world = World(bundle.grid, world_obstacles(config))
    sim = ForkliftSimulator(
        world, config.sim_params or config.params, seed=config.seed, start_pose=start,
        slip=DEFAULT_SLIP if config.sim_noise else IDEAL,
        laser=config.sensor == "laser", depth=config.sensor == "depth",
        laser_noise_std=0.012 if config.sim_noise else 0.0,
        laser_dropout_prob=0.001 if config.sim_noise else 0.0,
    )
    clock = SteppedClock(max_step=SIM_STEP_S)
    sim.attach(clock)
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


SIM_WALL_TIMEOUT_S = 2.0  # see _can_drivetrain


def _can_drivetrain(config: RuntimeConfig, sim: ForkliftSimulator, clock: Clock) -> tuple[DriveTrain, Any]:
    """CANopen over python-can's virtual bus, with simulated controllers around the simulator's drives.

    The host side is the same ``CanDriveTrain`` that drives real controllers; start-up includes
    the steering homing on the end switches, as on the robot. Each stack gets its own virtual
    channel (``<channel>.<pid>.<n>``) so that several simulated robots in one process never
    hear each other.
    """
    from robot.can.bus import CanBusConfig
    from robot.can.master import MasterConfig
    from robot.sim.canopen_drives import attach_can_drivetrain

    if config.can.interface != "virtual":
        raise ValueError("the simulated drives live on python-can's virtual bus, not "
                         f"{config.can.interface!r}; set sim=False to use real drives")
    channel = f"{config.can.channel}.{os.getpid()}.{next(_channel_counter)}"
    # Timing on the simulated clock, with the real robot's figures: the host heartbeat is produced
    # every 40 ms of simulated time (``background=True`` on a stepped clock: a clock listener, the
    # simulated counterpart of the robot's heartbeat thread) and the drives fault after 100 ms of
    # simulated silence; homing polls and times out in simulated time. A stalled host stalls
    # the simulated clock with it, so a stall is no heartbeat loss here (nor the world moving on).
    # What stays in wall time are the master's waits for an answer (boot-up, SDO, the TPDOs of a
    # SYNC): the simulated drives answer in zero simulated time, so those waits cannot let the
    # world move; they only measure how soon this host schedules the drives' receive thread,
    # which a loaded host delays by more than the 0.25 s a real drive is allowed. They become
    # liveness bounds of SIM_WALL_TIMEOUT_S: a drive that never answers is still reported, within
    # that much wall time, while the world stands still (the loop, blocked, does not advance it).
    master_cfg = MasterConfig(bus=CanBusConfig("virtual", channel, config.can.bitrate),
                              boot_timeout_s=SIM_WALL_TIMEOUT_S, feedback_timeout_s=SIM_WALL_TIMEOUT_S,
                              sdo_timeout_s=SIM_WALL_TIMEOUT_S)
    drivetrain, drives = attach_can_drivetrain(sim, clock, channel=channel, home=True, config=master_cfg,
                                               host_params=config.params, background=True)
    return drivetrain, _Closer(drives.stop)
