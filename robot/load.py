"""Is there a load on the forks? Judged from the lift motor's current, as a real forklift does.

The lift drive reports its current actual value (CiA 402 0x6078) every control cycle. Holding
600 kg takes about 5 A more than the empty axis (``robot.sim.drives``' *assumed* lift figures;
on the real robot: measure and set the thresholds). A load is detected when the current stays
above ``on_a`` for ``debounce_s``, and lost when it stays below ``off_a`` as long: the gap between
the two thresholds (hysteresis) and the time (debounce) keep noise and the surge of a moving
axis from toggling the robot's loaded mode. While the drive reports no valid feedback (fault,
disabled) the last judgement holds: a dead sensor is not an empty fork.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LoadDetectorConfig:
    on_a: float = 4.0  # *assumed*: empty 1 A standing, 3 A moving; with 600 kg 6 A and 8 A
    off_a: float = 2.5
    debounce_s: float = 0.2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.on_a) and math.isfinite(self.off_a) and self.off_a < self.on_a):
            raise ValueError(f"load thresholds need off_a < on_a, got off {self.off_a} A, on {self.on_a} A")
        if not self.debounce_s >= 0:
            raise ValueError(f"debounce_s must be >= 0, got {self.debounce_s}")


class LoadDetector:
    """``update(current_a, now, valid)`` once per cycle; ``detected`` is the judgement."""

    def __init__(self, config: LoadDetectorConfig | None = None, detected: bool = False) -> None:
        self.config = config or LoadDetectorConfig()
        self.detected = detected
        self._since: float | None = None  # when the current first crossed towards the other state

    def update(self, current_a: float, now: float, valid: bool = True) -> bool:
        if not valid or not math.isfinite(current_a):
            self._since = None
            return self.detected
        c = self.config
        crossing = current_a <= c.off_a if self.detected else current_a >= c.on_a
        if not crossing:
            self._since = None
        elif self._since is None:
            self._since = now
        if crossing and self._since is not None and now - self._since >= c.debounce_s:
            self.detected = not self.detected
            self._since = None
        return self.detected
