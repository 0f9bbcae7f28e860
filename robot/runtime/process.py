"""The robot's own OS process: the stack's control loop, fed by a command queue, read by a state queue.

The server (``server.supervisor``) spawns ``run_robot_process`` with two ``multiprocessing``
queues. Each cycle the loop drains every pending command, runs one control cycle and publishes
the newest ``RobotState``; a full state queue loses its oldest snapshot, never the newest, so a
slow reader sees the present and not a backlog. A ``Shutdown`` (or ``None``) on the command queue,
or a closed queue, ends the loop cleanly; an exception in the stack is reported as a fatal error
in one last state and then re-raised so the process dies and the supervisor restarts it.

Time. In simulation this loop owns simulated time: the world is a ``SteppedClock`` listener and
moves only when the loop advances it, by one control period after each cycle, so the world can
never run ahead of the stack, whatever the host's load. ``sim_speed`` is then a maximum: the
``Pacer`` sleeps so that simulated time runs at most that many times wall time, and a late cycle
just makes simulated time wait (the achieved factor, measured by ``SpeedMeter`` over the last
seconds, is published as ``RobotState.sim_speedup_actual`` next to the requested
``sim_speedup_max``). With ``sim_speed=None`` the loop does not sleep at all. On hardware the
clock is the wall clock and the loop paces itself to one control period per cycle.

Planning stays asynchronous in a served simulation (the navigator's worker thread, as on the
robot: the loop keeps handling commands, the e-stop included, and keeps publishing), but while a
plan is in flight the loop does not advance simulated time: the robot stands while it plans, in
the world as on the robot, and a plan that takes long in wall time (a loaded host) costs no
simulated time, so it can neither make the world outrun the controller nor exhaust the
navigator's planning budget, which is counted in robot time (the planner's own search budget is
CPU time, in wall seconds, as on the robot). ``PLAN_HOLD_MAX_S`` bounds that wait in wall time for
a planner that never returns; the robot-time budget then abandons the plan.

Start-up. The first state goes out once the drives are up; the navigator's warm-up (numba
kernels, the map's preparation) runs in a thread after that (``RobotStack``'s
``warm_up_in_background``), so a restarted robot reports, and takes an e-stop, within seconds. A
goal sent meanwhile waits for it, and simulated time waits with it, as for a plan in flight.

The process never drives without its server: each cycle checks that the parent (the server that
spawned it) still lives; when it is gone the drives are quick-stopped and released and the process
exits, within a control period, so well inside the drives' heartbeat timeout. (On Linux the
kernel also kills the process with its parent, see ``server.supervisor.die_with_parent``; this is
the guard elsewhere.)
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import sys
import time
from dataclasses import dataclass
from typing import Any

from robot.runtime.config import RuntimeConfig
from robot.runtime.interface import RobotState
from robot.runtime.pacing import Pacer, SpeedMeter

PUBLISH_MAX_HZ = 50.0  # wall-clock cap on published snapshots (a fast sim need not flood the server)
PLAN_HOLD_MAX_S = 5.0  # wall time simulated time waits for one asynchronous plan (planner budget: 2 s)
PARENT_LOST_EXIT = 3  # exit code when the server died (nobody reaps it but init; for the record)
MAX_PENDING_SCANS = 100  # scans kept for the next published state (publish_scans); older ones dropped


@dataclass
class Shutdown:
    """Sentinel: stop the robot process' loop and exit cleanly."""


class _ScanBuffer:
    """The scans the stack took since the last published state (``RuntimeConfig.publish_scans``):
    states are published at most PUBLISH_MAX_HZ, scans come at the laser's rate, and a recording
    wants every one. Bounded: beyond MAX_PENDING_SCANS the oldest are dropped."""

    def __init__(self) -> None:
        self._scans: list[Any] = []
        self._last: Any = None

    def add(self, scan: Any) -> None:
        if scan is None or scan is self._last:
            return
        self._last = scan
        self._scans.append(scan)
        del self._scans[:-MAX_PENDING_SCANS]

    def take(self) -> list[Any]:
        out, self._scans = self._scans, []
        return out


def _publish(states: Any, state: RobotState) -> None:
    try:
        states.put_nowait(state)
        return
    except queue.Full:
        pass
    with contextlib.suppress(queue.Empty, OSError, ValueError):
        states.get_nowait()  # drop the oldest snapshot
    with contextlib.suppress(queue.Full):
        states.put_nowait(state)


def parent_lost() -> bool:
    """True once the process that spawned this one is gone: its sentinel pipe reached EOF (every
    platform) or this process was reparented. False when not started by ``multiprocessing``."""
    parent = mp.parent_process()
    return parent is not None and (not parent.is_alive() or os.getppid() != parent.pid)


def _stop_without_parent(stack: Any) -> None:
    """The server is gone: zero command (quick stop) on the drives, release them and the bus, and
    exit at once. Nobody is left to report to, and an ordinary interpreter exit (threads, queue
    feeders, module teardown) can take seconds on a loaded host."""
    parent = mp.parent_process()
    print(f"robot process {os.getpid()}: the server (pid {parent.pid if parent else '?'}) is gone: "
          "stopping the drives and exiting", file=sys.stderr, flush=True)
    try:
        with contextlib.suppress(Exception):
            stack.drivetrain.quick_stop()
        with contextlib.suppress(Exception):
            stack.close()
    finally:
        os._exit(PARENT_LOST_EXIT)


def _drain(stack: Any, commands: Any) -> bool:
    """Apply all pending commands; False when the loop must end. The server gone: the process ends."""
    if parent_lost():
        _stop_without_parent(stack)
    while True:
        try:
            cmd = commands.get_nowait()
        except queue.Empty:
            return True
        except (EOFError, OSError, ValueError):  # the queue was closed under us
            return False
        if cmd is None or isinstance(cmd, Shutdown):
            return False
        try:
            stack.handle(cmd)
        except ValueError as exc:
            stack.record_error(getattr(exc, "code", "command_refused"), f"{type(cmd).__name__}: {exc}")


def run_robot_process(config: RuntimeConfig, commands: Any, states: Any) -> None:
    """Run the robot until ``Shutdown``; meant as a ``multiprocessing`` target (spawn)."""
    from robot.runtime.stack import RobotStack

    world = None
    if config.world is not None and config.sim:  # a world shared with other robot processes
        world, config = _join_world(config)
    # the navigator warms up after the first state (a restarted robot reports within seconds)
    stack = RobotStack(config, warm_up_in_background=True)
    _install_fault_hooks(stack)
    period = config.control_period_s
    max_speed = config.sim_speed if config.sim else 1.0
    pacer = Pacer(max_speed)
    meter = SpeedMeter() if config.sim else None

    scans = _ScanBuffer() if config.publish_scans else None

    def snapshot() -> RobotState:
        s = stack.state()
        if meter is not None:
            s.sim_speedup_actual = meter.speedup
            s.sim_speedup_max = max_speed
        if scans is not None:
            s.scans = scans.take()
        return s

    min_publish_gap = 1.0 / PUBLISH_MAX_HZ
    last_publish = -1e9
    hold_since: float | None = None
    vehicle = None
    clean_exit = False
    if config.vda5050 is not None:  # the VDA 5050 vehicle side, beside the server's queue
        from robot.vda5050.runner import VehicleRunner

        vehicle = VehicleRunner(config.vda5050, config.params)
    def report() -> None:
        nonlocal last_publish
        now_wall = time.monotonic()
        if now_wall - last_publish >= min_publish_gap:
            s = snapshot()
            _publish(states, s)
            last_publish = now_wall
            if vehicle is not None:  # its commands take the stack's one path, as the server's
                try:
                    vehicle.cycle(s, stack.handle)
                except Exception as exc:  # a fault of the fleet interface never stops the loop
                    vehicle.fault(exc, stack.record_error)

    from robot.sim.bodies import PackMirror

    packs = PackMirror()  # packs the other forklifts move, mirrored into this world

    def world_gate() -> bool:
        """Wait until the other processes of the world let this one step (``StepBound``), handling
        commands and reporting meanwhile; then hand the simulator their bodies. False: stop."""
        assert world is not None
        sim = stack.simulation.simulator
        while True:
            for body in world.poll():
                sim.judge.peer(body)
                for problem in packs.follow(body, sim):
                    stack.record_error("pack_not_mirrored", problem)
            for w in world.warnings:
                stack.record_error("world", w)
            world.warnings.clear()
            if world.may_advance(stack.now, period):
                stack.simulation.set_bodies(world.bodies_at(stack.now))
                return True
            world.wait(0.02)
            if not _drain(stack, commands):
                return False
            report()

    def publish_body() -> None:
        """This forklift's truth now: to the others, and to its own robot-robot judge."""
        assert world is not None
        body = stack.simulation.own_body(world.cfg.serial, world.world_time(stack.now))
        world.publish(body)
        stack.simulation.simulator.judge.own(body.t, body.solids(), world.still_bodies())

    try:
        if meter is not None:
            meter.sample(stack.now)
        _publish(states, snapshot())
        if world is not None:
            publish_body()
        while True:
            if not _drain(stack, commands):
                break
            try:
                stack.step()
            except Exception as exc:
                stack.record_error("stack_crashed", f"{type(exc).__name__}: {exc}", "fatal")
                with contextlib.suppress(Exception):
                    _publish(states, snapshot())
                raise
            if scans is not None:
                scans.add(stack.last_scan)
            now_wall = time.monotonic()
            report()
            hold = config.sim and stack.planning_in_flight
            if hold:
                hold_since = now_wall if hold_since is None else hold_since
                hold = now_wall - hold_since < PLAN_HOLD_MAX_S
            else:
                hold_since = None
            # a goal waiting for the navigator's warm-up after a start: no robot-time budget runs
            # yet, so the world just waits for it, however long the warm-up takes
            hold = hold or (config.sim and stack.waiting_for_warm_up)
            if not hold:
                if world is not None and not world_gate():
                    break
                stack.advance(period)
                if world is not None:
                    publish_body()
            pacer.wait(period)  # a held cycle costs its wall slot too, so the loop does not spin
            if meter is not None:
                meter.sample(stack.now)
        with contextlib.suppress(Exception):
            _publish(states, snapshot())
        clean_exit = True
    except KeyboardInterrupt:  # `forklift robot` stopped by Ctrl+C or SIGTERM
        clean_exit = True
        raise
    finally:
        if vehicle is not None:  # OFFLINE after a clean stop; CONNECTION_BROKEN after a crash
            with contextlib.suppress(Exception):
                vehicle.close(clean=clean_exit)
        if world is not None:  # left (its body goes) after a clean stop; crashed (it stays) else
            world.close(clean=clean_exit)
        stack.close()


def _join_world(config: RuntimeConfig) -> tuple[Any, RuntimeConfig]:
    """Connect to the shared world; a forklift the world still holds (its process died and was
    started again) continues from where its body stands."""
    from robot.runtime.world_link import WorldLink

    assert config.world is not None
    world = WorldLink(config.world, config.control_period_s)
    world.start()
    last = world.join()
    if last is not None:
        config = config.with_(start_pose=last.pose, initial_estimate=None)
    return world, config


def _install_fault_hooks(stack: Any) -> None:
    """Simulation only: SIGUSR1 silences the host's side of the CAN bus (see ``robot.sim.faults``),
    for the fault-injection script. Never on hardware."""
    if getattr(stack.config, "sim", False):
        from robot.sim.faults import install_silence_signal

        install_silence_signal(stack.drivetrain)
