"""The robot's own OS process: the stack's control loop, fed by a command queue, read by a state queue.

The server (``server.supervisor``) spawns ``run_robot_process`` with two ``multiprocessing``
queues. Each cycle the loop drains every pending command, runs one control cycle and publishes
the newest ``RobotState``; a full state queue loses its oldest snapshot, never the newest, so a
slow reader sees the present and not a backlog. Pacing: one control period (1 / control rate)
of robot time per cycle, i.e. ``period / sim_speed`` of wall time; with ``sim_speed=None`` (as fast
as possible) the loop does not wait at all. A ``Shutdown`` (or ``None``) on the command queue, or
a closed queue, ends the loop cleanly; an exception in the stack is reported as a fatal error in
one last state and then re-raised so the process dies and the supervisor restarts it.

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

PUBLISH_MAX_HZ = 50.0  # wall-clock cap on published snapshots (a fast sim need not flood the server)
PARENT_LOST_EXIT = 3  # exit code when the server died (nobody reaps it but init; for the record)


@dataclass
class Shutdown:
    """Sentinel: stop the robot process' loop and exit cleanly."""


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
            stack.record_error("command_refused", f"{type(cmd).__name__}: {exc}")


def run_robot_process(config: RuntimeConfig, commands: Any, states: Any) -> None:
    """Run the robot until ``Shutdown``; meant as a ``multiprocessing`` target (spawn)."""
    from robot.runtime.stack import RobotStack

    stack = RobotStack(config)
    _install_fault_hooks(stack)
    period = config.control_period_s
    wall_period = 0.0 if config.sim_speed is None else period / config.sim_speed
    min_publish_gap = 1.0 / PUBLISH_MAX_HZ
    last_publish = -1e9
    next_wall = time.monotonic()
    try:
        _publish(states, stack.state())
        while True:
            if not _drain(stack, commands):
                break
            try:
                stack.step()
            except Exception as exc:
                stack.record_error("stack_crashed", f"{type(exc).__name__}: {exc}", "fatal")
                with contextlib.suppress(Exception):
                    _publish(states, stack.state())
                raise
            now_wall = time.monotonic()
            if now_wall - last_publish >= min_publish_gap:
                _publish(states, stack.state())
                last_publish = now_wall
            stack.advance(period)
            if wall_period > 0:
                next_wall += wall_period
                delay = next_wall - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -10 * wall_period:  # far behind (e.g. suspended): do not try to catch up
                    next_wall = time.monotonic()
        with contextlib.suppress(Exception):
            _publish(states, stack.state())
    finally:
        stack.close()


def _install_fault_hooks(stack: Any) -> None:
    """Simulation only: SIGUSR1 silences the host's side of the CAN bus (see ``robot.sim.faults``),
    for the fault-injection script. Never on hardware."""
    if getattr(stack.config, "sim", False):
        from robot.sim.faults import install_silence_signal

        install_silence_signal(stack.drivetrain)
