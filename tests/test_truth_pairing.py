"""The estimate is judged against the ground truth of its own instant, not of a later one.

Under load the simulated world runs ahead of the control loop; the robot's pose is then the
belief at its last drive feedback while the world has moved on. Pairing it with the truth of
"now" showed 35-51 cm of "max error" in the history where the estimate matched the truth within
centimetres. Here the real stack runs on a stepped clock and a late control loop is made on
purpose (simulated time passes without a control cycle), so the check does not depend on load.
"""

from __future__ import annotations

import math
from pathlib import Path

from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.stack import RobotStack
from server.db import Store
from server.runs import RunRecorder

MAP = str(Path(__file__).resolve().parents[1] / "maps" / "service_station.yaml")
LATE_S = 0.4  # the control loop misses this much simulated time


def dist(a, b) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def driving_stack_then_late() -> tuple[RobotStack, ri.RobotState]:
    """A stack driving straight at about 0.8 m/s, then LATE_S of world time without a cycle."""
    stack = RobotStack(RuntimeConfig(map_yaml=MAP, sim=True, sim_speed=None, backend="direct", seed=3))
    t0 = stack.now
    while stack.now < t0 + 3.0:
        stack.handle(ri.Teleop(0.8, 0.0, deadman_s=1.0))
        stack.tick()
    stack.advance(LATE_S)  # the world moves on; the stack's estimate stays at its last feedback
    return stack, stack.state()


def test_state_pairs_the_estimate_with_the_truth_of_its_own_instant():
    stack, s = driving_stack_then_late()
    try:
        now_truth = stack.sim_truth()
        assert s.v > 0.5  # it was driving
        assert dist(now_truth, s.pose) > 0.6 * s.v * LATE_S  # the world really moved on meanwhile
        assert dist(s.sim_truth, s.pose) < 0.05, (s.sim_truth, s.pose)  # same instant: centimetres
    finally:
        stack.close()


def test_history_max_error_is_the_estimate_error_not_the_lag(tmp_path):
    stack, s = driving_stack_then_late()
    try:
        store = Store(tmp_path / "runs.sqlite")
        rec = RunRecorder(store, period_s=0.2)
        run_id = rec.open(None, None, s)
        rec.close("succeeded", "", s)
        run = store.get("runs", run_id)
        assert run["max_error_m"] is not None and run["max_error_m"] < 0.05, run
        store.close()
    finally:
        stack.close()
