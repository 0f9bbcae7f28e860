"""The server's side of the robot process: start it, talk to it, notice its death, restart it.

The robot runs in its own OS process (``multiprocessing``, spawn start method) so web load cannot
stall the control loop and a crash of either side leaves the other running. Commands go down one
queue, ``RobotState`` snapshots come up another; a monitor thread drains the state queue, keeps
the latest snapshot and hands every snapshot to the listeners (mission executor, run recorder).

When the process dies the supervisor tells the listeners why (exit code or signal, plus the last
fatal error the robot reported), starts a fresh process with the last map it accepted (a SetMap
counts once the robot's state says it runs on it; a refused map is never restarted with), and
reports the robot as not localized until someone sets a pose: the new process's localization
starts from a guess, and a guess must not be shown as knowledge. Until the new process has sent
its first state, the last snapshot is the dead process's: ``has_current_state`` says so (the API
marks it stale and health says "starting").

The robot process never outlives the server: on Linux the kernel kills it when its parent dies
(``PR_SET_PDEATHSIG``), and its control loop also watches the parent (``robot.runtime.process``)
where that is missing. It holds ``robot.lock`` in the data directory for its whole life, so a
second robot process on the same bus refuses to start while one lives.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import dataclasses
import importlib
import logging
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robot.runtime.interface import (
    Command,
    GlobalLocalization,
    RobotError,
    RobotState,
    SetInitialPose,
    SetMap,
    StateAck,
)
from server.pidlock import ROBOT_LOCK, LockHeld, PidLock

log = logging.getLogger("forklift.supervisor")

DEFAULT_TARGET = "robot.runtime.process:run_robot_process"
QUICK_DEATH_S = 10.0  # a process that dies sooner than this after its start counts as a crash loop
MAX_RESTART_DELAY_S = 30.0
STATE_STALE_S = 5.0  # a live process silent for longer than this is not reporting the present
ROBOT_LOCKED_EXIT = 75  # the child's exit code when another robot process holds robot.lock
PR_SET_PDEATHSIG = 1
StateListener = Callable[[RobotState], None]
EventListener = Callable[[str, str], None]  # (kind, message): "died", "restarted", "started"


def die_with_parent(parent_pid: int) -> bool:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux ``PR_SET_PDEATHSIG``).

    SIGKILL, not SIGTERM: the death must be certain even with a wedged main thread; the drives
    stop by their own heartbeat watch, as for any host death. The parent may have died before the
    call (the race ``prctl`` has): then exit at once. Returns False where ``prctl`` is missing
    (the control loop's parent watch is the only guard there).
    """
    armed = False
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    if os.getppid() != parent_pid:
        print(f"robot process {os.getpid()}: the server (pid {parent_pid}) is already gone; exiting",
              file=sys.stderr, flush=True)
        os._exit(1)
    return armed


def _robot_entry(
    target: Callable[..., Any],
    config: Any,
    commands: Any,
    states: Any,
    parent_pid: int | None = None,
    lock_path: str | None = None,
) -> None:
    """The child's entry: die with the server, take ``robot.lock``, ignore Ctrl+C (the terminal
    sends it to the whole process group; the server stops the robot itself, with a Shutdown
    command), then run the robot process."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    lock = None
    if lock_path is not None:
        try:
            lock = PidLock(lock_path, "a robot process is").acquire()
        except LockHeld as exc:
            print(f"robot process {os.getpid()}: refusing to start: {exc}", file=sys.stderr, flush=True)
            sys.exit(ROBOT_LOCKED_EXIT)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        target(config, commands, states)
    finally:
        if lock is not None:
            lock.release()


class RobotUnavailable(RuntimeError):
    """The robot process is not running (starting, restarting or stopped)."""


class MapRefused(ValueError):
    """The robot refused a SetMap; the message is the robot's reason."""


def resolve_target(target: str | Callable[..., Any]) -> Callable[..., Any]:
    """``"package.module:function"`` to the function (it must be importable in the child too)."""
    if callable(target):
        return target
    if ":" not in target:
        raise ValueError(f"robot process target must look like 'module:function', got {target!r}")
    module_name, func_name = target.split(":", 1)
    return getattr(importlib.import_module(module_name), func_name)


def describe_exit(exitcode: int | None) -> str:
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return f"killed by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    if exitcode == ROBOT_LOCKED_EXIT:
        return f"exited with code {exitcode} (another robot process holds {ROBOT_LOCK})"
    return f"exited with code {exitcode}"


class RobotSupervisor:
    """Owns one robot process at a time; thread-safe ``send`` / ``latest``."""

    def __init__(
        self,
        config: Any,
        target: str | Callable[..., Any] = DEFAULT_TARGET,
        restart_delay_s: float = 1.0,
        poll_s: float = 0.02,
        lock_dir: str | Path | None = None,
    ) -> None:
        self.config = config  # a robot.runtime.config.RuntimeConfig (anything with .map_yaml/.with_)
        # the child takes <lock_dir>/robot.lock (None: no lock, for tests without a data dir)
        self.lock_path = None if lock_dir is None else str(Path(lock_dir) / ROBOT_LOCK)
        self.target = resolve_target(target)
        self.restart_delay_s = restart_delay_s
        self._spawned_at = 0.0
        self._quick_deaths = 0  # consecutive deaths soon after start: back off (a crash loop)
        self.poll_s = poll_s
        self._ctx = mp.get_context("spawn")
        self._lock = threading.RLock()
        self._proc: mp.process.BaseProcess | None = None
        self._cmd_q: Any = None
        self._state_q: Any = None
        self._latest: RobotState | None = None
        self._latest_wall = 0.0
        self._needs_pose = False
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.state_listeners: list[StateListener] = []
        self.event_listeners: list[EventListener] = []
        self.restarts = 0
        self.deaths: list[dict[str, Any]] = []
        self.states_received = 0
        self._map_seq = 0  # SetMap command ids
        self._robot_map = ""  # the map the robot last said it runs on
        self._states_this_process = 0  # snapshots from the process running now (0: none yet)
        self._spawn_error: BaseException | None = None
        self._stop_timeout = 5.0
        self.arrivals: collections.deque[tuple[float, float]] = collections.deque(maxlen=4000)
        # a simulated robot in lockstep with this server acknowledges each state it handled
        self._lockstep = bool(getattr(config, "sim", False) and getattr(config, "lockstep_s", None))

    # --- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Start the monitor thread, which spawns the robot process (and every restart): the
        kernel's parent-death signal follows the thread that forked, so all forks come from the
        one thread that lives as long as the supervisor."""
        spawned = threading.Event()
        with self._lock:
            if self._thread is not None:
                raise RuntimeError("supervisor already started")
            self._thread = threading.Thread(
                target=self._monitor, args=(spawned,), name="robot-supervisor", daemon=True
            )
            self._thread.start()
        spawned.wait()
        if self._spawn_error is not None:
            raise self._spawn_error
        self._emit("started", f"robot process started (pid {self.pid})")

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the robot process to shut down cleanly; terminate it if it does not within ``timeout``.

        The monitor thread does it before it ends: the thread that forked the process must outlive
        it, or the parent-death signal kills it before it could stop cleanly."""
        self._stop_timeout = timeout
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(3 * timeout)
        self._shutdown_process(timeout)  # never started, or the monitor thread is stuck

    def _shutdown_process(self, timeout: float) -> None:
        with self._lock:
            if self.alive:
                with contextlib.suppress(Exception):
                    from robot.runtime.process import Shutdown

                    self._cmd_q.put(Shutdown())
                    self._proc.join(timeout)
            proc = self._proc
            self._terminate(timeout)
            self._proc = None
            if proc is not None:
                log.info("robot process stopped, %s", describe_exit(proc.exitcode))

    def _spawn(self) -> None:
        self._cmd_q = self._ctx.Queue()
        self._state_q = self._ctx.Queue()
        proc = self._ctx.Process(
            target=_robot_entry,
            args=(self.target, self.config, self._cmd_q, self._state_q, os.getpid(), self.lock_path),
            name="forklift-robot",
            daemon=True,
        )
        proc.start()
        self._proc = proc
        self._states_this_process = 0
        self._spawned_at = time.monotonic()
        log.info("robot process started, pid %s, map %s", proc.pid, getattr(self.config, "map_yaml", "?"))

    def _terminate(self, timeout: float) -> None:
        proc = self._proc
        if proc is None:
            return
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout)
        for q in (self._cmd_q, self._state_q):
            if q is not None:
                q.cancel_join_thread()
                q.close()

    @property
    def pid(self) -> int | None:
        proc = self._proc
        return proc.pid if proc is not None else None

    @property
    def alive(self) -> bool:
        proc = self._proc
        return proc is not None and proc.is_alive()

    # --- commands -----------------------------------------------------------------------
    def send(self, command: Command) -> None:
        """Queue ``command`` for the robot; raises ``RobotUnavailable`` while it is down."""
        with self._lock:
            if not self.alive:
                raise RobotUnavailable("the robot process is not running (it is being restarted)")
            if isinstance(command, SetInitialPose | GlobalLocalization):
                self._needs_pose = False  # from now on the robot's own localized flag counts
            self._cmd_q.put(command)

    def set_map(self, yaml_path: str, timeout: float = 10.0) -> RobotState:
        """Send SetMap and wait (at most ``timeout``) for the robot's answer: its first state
        answering this command. Raises ``MapRefused`` with the robot's reason, ``TimeoutError``
        when it does not answer (the map it runs on is then unknown until it does)."""
        with self._lock:
            self._map_seq += 1
            command_id = self._map_seq
            self.send(SetMap(yaml_path, command_id))
        state = self.wait_for_state(lambda s: s.map_command_id == command_id, timeout)
        if state.map_refused:
            raise MapRefused(state.map_refused)
        return state

    def _follow_map(self, state: RobotState) -> None:
        """Restart with the map the robot runs on (once it says so), the one before as fallback."""
        if state.map_yaml and state.map_yaml != self._robot_map:
            previous = self._robot_map or getattr(self.config, "fallback_map_yaml", "")
            self._robot_map = state.map_yaml
            if getattr(self.config, "map_yaml", None) != state.map_yaml:
                self.config = self.config.with_(map_yaml=state.map_yaml, fallback_map_yaml=previous)
            elif previous and previous != state.map_yaml:
                self.config = self.config.with_(fallback_map_yaml=previous)

    # --- state --------------------------------------------------------------------------
    def latest(self) -> RobotState | None:
        with self._lock:
            return self._latest

    @property
    def has_current_state(self) -> bool:
        """True once the process running now has sent a state (False while down or starting)."""
        return self.alive and self._states_this_process > 0

    def latest_is_stale(self) -> bool:
        """The last snapshot does not describe the present: it comes from a dead process (or none
        has come from the running one yet), or the running one has been silent too long."""
        return not self.has_current_state or self.state_age_s() > STATE_STALE_S

    def state_age_s(self) -> float:
        """Wall seconds since the last snapshot arrived (inf before the first)."""
        with self._lock:
            return time.monotonic() - self._latest_wall if self._latest is not None else float("inf")

    def timing(self, last_s: float = 10.0) -> dict[str, Any]:
        """Over the last ``last_s`` seconds: intervals between state arrivals at the server (wall
        clock: loop + queue + server scheduling) and between the states' own stamps (the robot
        clock; in real-time simulation and on hardware, the control loop's actual cycle times)."""
        with self._lock:
            now = time.monotonic()
            pts = [(w, t) for w, t in self.arrivals if now - w <= last_s]
        out: dict[str, Any] = {"n": len(pts), "window_s": last_s}
        if len(pts) < 3:
            return out
        w = np.diff([p[0] for p in pts])
        t = np.diff([p[1] for p in pts])
        out["wall_interval_s"] = {
            "mean": float(w.mean()),
            "std": float(w.std()),
            "p99": float(np.percentile(w, 99)),
            "max": float(w.max()),
        }
        out["robot_interval_s"] = {
            "mean": float(t.mean()),
            "std": float(t.std()),
            "p99": float(np.percentile(t, 99)),
            "max": float(t.max()),
        }
        return out

    @property
    def needs_pose(self) -> bool:
        return self._needs_pose

    def wait_for_state(
        self, predicate: Callable[[RobotState], bool] = lambda s: True, timeout: float = 30.0
    ) -> RobotState:
        """Block until a snapshot satisfies ``predicate`` (for start-up and tests)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.latest()
            if s is not None and predicate(s):
                return s
            time.sleep(0.01)
        raise TimeoutError(f"no robot state satisfying the condition within {timeout} s")

    def _adjust(self, state: RobotState) -> RobotState:
        if not self._needs_pose:
            return state
        errors = [
            *state.errors,
            RobotError("not_localized", "robot process restarted: set the initial pose", "warning"),
        ]
        return dataclasses.replace(state, localized=False, localization_score=0.0, localization_level="lost",
                                   localization_reason="robot process restarted: set the initial pose",
                                   errors=errors)

    # --- monitor thread -------------------------------------------------------------------
    def _monitor(self, spawned: threading.Event) -> None:
        try:
            with self._lock:
                self._spawn()
        except BaseException as exc:
            self._spawn_error = exc
            return
        finally:
            spawned.set()
        while not self._stopping.is_set():
            self._drain(block_s=self.poll_s)
            proc = self._proc
            if proc is not None and not proc.is_alive() and not self._stopping.is_set():
                self._drain()
                self._handle_death(proc)
        self._shutdown_process(self._stop_timeout)

    def _drain(self, block_s: float = 0.0) -> bool:
        """Hand every queued snapshot to the listeners; wait up to ``block_s`` for the first one
        (a blocking get wakes at once when a state arrives, so arrival times are not quantised)."""
        q = self._state_q
        got = False
        while True:
            try:
                state = q.get(timeout=block_s) if (block_s > 0 and not got) else q.get_nowait()
            except queue.Empty:
                return got
            except (OSError, ValueError, EOFError):
                return got
            got = True
            now = time.monotonic()
            adjusted = self._adjust(state)
            with self._lock:
                self._follow_map(state)
                self._latest = adjusted
                self._latest_wall = now
                self.states_received += 1
                self._states_this_process += 1
                self.arrivals.append((now, float(state.stamp)))
            for listener in list(self.state_listeners):
                try:
                    listener(adjusted)
                except Exception:  # a listener's bug must not stop supervision
                    log.exception("state listener failed")
            if self._lockstep:
                # every listener (the mission executor, the swap jobs) has handled it, and what they
                # sent is queued before this: simulated time may go on (robot.runtime.pacing.Lockstep)
                with contextlib.suppress(Exception):
                    q_cmd = self._cmd_q
                    if q_cmd is not None:
                        q_cmd.put(StateAck(float(state.stamp)))

    def next_restart_delay(self) -> float:
        """``restart_delay_s``, doubled for each further consecutive death within QUICK_DEATH_S of a start."""
        return min(self.restart_delay_s * 2 ** min(max(self._quick_deaths - 1, 0), 10), MAX_RESTART_DELAY_S)

    def _handle_death(self, proc: mp.process.BaseProcess) -> None:
        lived = time.monotonic() - self._spawned_at
        self._quick_deaths = self._quick_deaths + 1 if lived < QUICK_DEATH_S else 0
        delay = self.next_restart_delay()
        last = self.latest()
        reason = f"robot process {describe_exit(proc.exitcode)}"
        fatal = [e for e in (last.errors if last else []) if e.level == "fatal"]
        if fatal:
            reason += f" (last fatal error: {fatal[-1].code}: {fatal[-1].message})"
        self.deaths.append(
            {"at": time.time(), "exitcode": proc.exitcode, "reason": reason, "restart_in_s": delay}
        )
        log.error(
            "%s; restarting in %.1f s with map %s",
            reason,
            delay,
            getattr(self.config, "map_yaml", "?"),
        )
        with self._lock:
            self._needs_pose = True
            if self._latest is not None:
                self._latest = self._adjust(self._latest)
            for q in (self._cmd_q, self._state_q):
                with contextlib.suppress(Exception):
                    q.cancel_join_thread()
                    q.close()
            self._proc = None
        self._emit("died", reason)
        if self._stopping.wait(delay):
            return
        with self._lock:
            self._spawn()
            self.restarts += 1
        self._emit(
            "restarted", f"robot process restarted (pid {self.pid}); not localized until a pose is set"
        )

    def _emit(self, kind: str, message: str) -> None:
        for listener in list(self.event_listeners):
            try:
                listener(kind, message)
            except Exception:
                log.exception("event listener failed")
