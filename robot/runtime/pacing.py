"""Pacing a simulated world against the wall clock, and measuring the speed-up it achieved.

In simulation the control loop owns simulated time (a ``SteppedClock``): it advances the world by
one control period per cycle and only then asks ``Pacer.wait`` how long to sleep so that the
world does not run faster than the requested speed-up. A late cycle is never caught up by
running the world faster afterwards beyond one period of slack: the speed-up is a maximum, and
when the stack cannot follow, simulated time waits for it (Gazebo's real-time factor drops the
same way). ``SpeedMeter`` reports honestly what came out, simulated seconds per wall second
over the last few wall seconds.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable

WallClock = Callable[[], float]


class Pacer:
    """Sleeps so that simulated time runs at most ``max_speed`` times wall time (None: no limit)."""

    def __init__(self, max_speed: float | None, wall: WallClock = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if max_speed is not None and not (max_speed > 0 and math.isfinite(max_speed)):
            raise ValueError(f"max_speed must be a positive number or None, got {max_speed!r}")
        self.max_speed = max_speed
        self._wall = wall
        self._sleep = sleep
        self._next = wall()

    def wait(self, sim_dt: float) -> None:
        """Called after ``sim_dt`` of simulated time passed: sleep until the wall clock allows it.

        Behind by more than one slot (a slow cycle, a stalled host): start afresh from now rather
        than hurrying the world to catch up.
        """
        if self.max_speed is None:
            return
        slot = sim_dt / self.max_speed
        self._next += slot
        delay = self._next - self._wall()
        if delay > 0:
            self._sleep(delay)
        elif delay < -slot:
            self._next = self._wall()


class SpeedMeter:
    """Simulated seconds per wall second over the last ``window_s`` wall seconds.

    Nothing is reported before samples span ``min_span_s`` of wall time: one cycle's ratio says
    more about where the sample fell than about the speed-up.
    """

    def __init__(self, window_s: float = 3.0, min_span_s: float = 0.5,
                 wall: WallClock = time.monotonic) -> None:
        if not 0 < min_span_s <= window_s:
            raise ValueError("need 0 < min_span_s <= window_s")
        self.window_s = window_s
        self.min_span_s = min_span_s
        self._wall = wall
        self._samples: collections.deque[tuple[float, float]] = collections.deque()

    def sample(self, sim_now: float) -> None:
        w = self._wall()
        self._samples.append((w, sim_now))
        while len(self._samples) > 2 and w - self._samples[1][0] >= self.window_s:
            self._samples.popleft()

    @property
    def speedup(self) -> float | None:
        """The measured factor, or None before the samples span ``min_span_s``."""
        if len(self._samples) < 2:
            return None
        (w0, s0), (w1, s1) = self._samples[0], self._samples[-1]
        if w1 - w0 < self.min_span_s:
            return None
        return (s1 - s0) / (w1 - w0)


class StepBound:
    """The external bound on simulated time when several processes share one world.

    Each process steps its own forklift; the others' bodies come from their processes. Before it
    lets ``dt`` pass from ``now`` a process asks ``may_advance``: only while ``now + dt`` stays
    within ``bound_s`` of the slowest peer's time (the time of its latest body). A peer expected
    but not heard yet (``expected``) counts as behind everyone, so a world starts together; a peer
    known gone (``gone``) is no longer waited for. The default bound, one control period, is
    lockstep: a process at ``now`` steps only once every peer has reached ``now``, so the bodies it
    steps against are theirs at exactly ``now`` and a run does not depend on which process the host
    schedules first (nor on its load). Pure: the times are handed in.
    """

    EPS = 1e-6  # float sums of control periods differ in the last bits between processes

    def __init__(self, bound_s: float, expected: tuple[str, ...] = ()) -> None:
        if not (bound_s > 0 and math.isfinite(bound_s)):
            raise ValueError(f"bound_s must be a positive number, got {bound_s!r}")
        self.bound_s = bound_s
        self._times: dict[str, float | None] = dict.fromkeys(expected)

    def heard(self, serial: str, t: float) -> None:
        """A peer's body at world time ``t`` arrived (an older one than known is ignored)."""
        last = self._times.get(serial)
        if last is None or t > last:
            self._times[serial] = t

    def gone(self, serial: str) -> None:
        """Stop waiting for a peer (its process left or died); heard again, it counts again."""
        self._times.pop(serial, None)

    def may_advance(self, now: float, dt: float) -> bool:
        return not self.waiting_for(now, dt)

    def waiting_for(self, now: float, dt: float) -> list[str]:
        """The peers that keep this process from letting ``dt`` pass from ``now``."""
        limit = now + dt - self.bound_s - self.EPS
        return sorted(s for s, t in self._times.items() if t is None or t < limit)

    @property
    def peers(self) -> dict[str, float | None]:
        return dict(self._times)
