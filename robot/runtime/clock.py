"""The robot's clocks: real time (hardware; optionally scaled) or stepped as fast as possible (simulation).

Code that waits (control loops, homing, test drives) calls ``clock.sleep(dt)`` and reads
``clock.now()``; it never calls ``time`` directly. With a ``SteppedClock``, ``sleep`` advances
simulated time at once and steps every registered listener (the simulator) through it, so a run
is deterministic and runs as fast as the machine allows. With a ``RealTimeClock`` the simulator
steps itself in its own thread and ``sleep`` really sleeps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

TickListener = Callable[[float, float], None]  # (time before the step, dt)


class Clock(Protocol):
    """What code that waits needs of a clock (the CAN master, test drives, the control loop)."""

    def now(self) -> float: ...

    def sleep(self, dt: float) -> None: ...


class RealTimeClock:
    """Wall time since creation, multiplied by ``speed`` (``speed=10`` runs 10x real time)."""

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError("clock speed must be positive")
        self.speed = speed
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt / self.speed)


class SteppedClock:
    """Simulated time that moves only when someone sleeps, in sub-steps of at most ``max_step``."""

    def __init__(self, max_step: float = 0.005) -> None:
        if not max_step > 0:
            raise ValueError("max_step must be positive")
        self.max_step = max_step
        self._t = 0.0
        self._listeners: list[TickListener] = []
        self._lock = threading.RLock()

    def add_listener(self, listener: TickListener, first: bool = False) -> None:
        """Step ``listener`` on every sub-step, after those already registered (before, if ``first``)."""
        with self._lock:
            if first:
                self._listeners.insert(0, listener)
            else:
                self._listeners.append(listener)

    def remove_listener(self, listener: TickListener) -> None:
        """Stop stepping ``listener`` (no error if it was not registered)."""
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)

    def now(self) -> float:
        return self._t

    def sleep(self, dt: float) -> None:
        with self._lock:
            remaining = dt
            while remaining > 1e-12:
                step = min(self.max_step, remaining)
                for listener in self._listeners:
                    listener(self._t, step)
                self._t += step
                remaining -= step
