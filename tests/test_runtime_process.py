"""The robot process in a real spawned OS process: commands in, states out, clean shutdown."""

from __future__ import annotations

import math
import multiprocessing as mp
import queue
import threading
import time

import pytest

from robot.geometry import Pose2D
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.process import Shutdown, run_robot_process
from tests.test_stack import START, make_room

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return make_room(tmp_path_factory.mktemp("proc_room"))


def latest(states, timeout: float = 20.0) -> ri.RobotState:
    """Block for one state, then drain to the newest."""
    s = states.get(timeout=timeout)
    while True:
        try:
            s = states.get_nowait()
        except queue.Empty:
            return s


def wait_for(states, pred, timeout: float, keepalive=None) -> ri.RobotState:
    deadline = time.monotonic() + timeout
    s = None
    while time.monotonic() < deadline:
        if keepalive is not None:
            keepalive()
        s = latest(states)
        if pred(s):
            return s
        time.sleep(0.02)
    raise AssertionError(f"condition not met within {timeout} s; last state {s}")


@pytest.mark.parametrize("sim_speed", [10.0, None])
def test_process_exchanges_commands_and_states(room, sim_speed):
    ctx = mp.get_context("spawn")
    commands, states = ctx.Queue(), ctx.Queue(maxsize=8)
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=sim_speed, seed=3)
    proc = ctx.Process(target=run_robot_process, args=(cfg, commands, states), daemon=True)
    proc.start()
    try:
        s = latest(states, timeout=60.0)
        assert s.sim_truth == START and s.localized and not s.estop
        # teleop, refreshed faster than its deadman, moves the true robot forward; the speed is
        # judged over the drive, not at the one instant the robot passes the mark (a first-use
        # JIT compile on a cold cache may stall the real-time loop for a moment: stale scan, stop)
        speeds: list[float] = []

        def passed_the_mark(s: ri.RobotState) -> bool:
            speeds.append(s.v)
            return s.sim_truth.x > START.x + 0.5

        wait_for(states, passed_the_mark, timeout=30.0,
                 keepalive=lambda: commands.put(ri.Teleop(0.5, 0.0, deadman_s=1.0)))
        assert max(speeds) > 0.2
        commands.put(ri.EStop())
        s = wait_for(states, lambda s: s.estop and abs(s.v) < 0.01, timeout=10.0)
        x = s.sim_truth.x
        # a refused command is reported as an error, the process keeps running
        commands.put(ri.SetLift(5.0))
        s = wait_for(states, lambda s: any(e.code == "command_refused" for e in s.errors), timeout=10.0)
        assert abs(s.sim_truth.x - x) < 0.01
        # an initial pose reaches the stack, which refines it by scan matching: the room is symmetric
        # under a half turn about its centre, so a pose 0.2 m off the mirrored truth is refined onto
        # the mirror (a place as good as the truth, and the one nearest the pose given)
        t = s.sim_truth
        mirror = Pose2D(10.0 - t.x, 6.0 - t.y, math.remainder(t.yaw + math.pi, math.tau))
        commands.put(ri.SetInitialPose(Pose2D(mirror.x + 0.15, mirror.y - 0.12, mirror.yaw)))
        wait_for(states, lambda s: s.pose.distance_to(mirror) < 0.05, timeout=10.0)
        commands.put(Shutdown())
        proc.join(timeout=20.0)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)


def test_full_state_queue_keeps_the_newest(room):
    """A reader that does not read does not stall the robot; it then sees a recent state."""
    ctx = mp.get_context("spawn")
    commands, states = ctx.Queue(), ctx.Queue(maxsize=2)
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=20.0, seed=4)
    proc = ctx.Process(target=run_robot_process, args=(cfg, commands, states), daemon=True)
    proc.start()
    try:
        first = states.get(timeout=60.0)
        time.sleep(1.5)  # the queue (2 states = 0.1 s of robot time) fills up meanwhile
        s = latest(states, timeout=5.0)
        # a robot held by the full queue would stand two cycles on; at 20x it makes up to 30 s, and
        # even a host loaded to a fraction of a core makes more than 1 s (the bound is not a speed)
        assert s.stamp - first.stamp > 1.0, f"stale state from t={s.stamp} (first t={first.stamp})"
        commands.put(None)
        proc.join(timeout=20.0)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)


@pytest.mark.slow
@pytest.mark.parametrize("sim_speed", [5.0, None])
def test_process_navigates_to_a_goal(room, sim_speed):
    """Real time (planning in the navigator's thread) and as fast as possible (planning inline)."""
    ctx = mp.get_context("spawn")
    commands, states = ctx.Queue(), ctx.Queue(maxsize=8)
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=sim_speed, seed=5)
    proc = ctx.Process(target=run_robot_process, args=(cfg, commands, states), daemon=True)
    proc.start()
    goal = Pose2D(4.0, 2.6, 0.3)
    try:
        latest(states, timeout=60.0)
        commands.put(ri.NavigateTo(goal, 0.05, 0.035))
        s = wait_for(states, lambda s: s.nav_state in ("succeeded", "aborted", "canceled"), timeout=120.0)
        assert s.nav_state == "succeeded", s.nav_reason
        assert s.sim_truth.distance_to(goal) < 0.06
        assert s.goal == goal and s.global_path is not None and s.global_path.shape[1] == 4
        commands.put(Shutdown())
        proc.join(timeout=20.0)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)


def _run_loop_in_process(cfg, monkeypatch, first_commands, stop_when, stack_delay_s=0.0, plan_delay_s=0.0):
    """``run_robot_process`` in this process (plain queues) until ``stop_when(stack, cycle)``.

    ``stack_delay_s``: wall time added to every control cycle (a stack too slow for the requested
    speed-up); ``plan_delay_s``: wall time added to every plan (a slow planner on a loaded host).
    Returns every published state; the last one is the state after the loop ended.
    """
    from robot.nav import navigator as nav_mod
    from robot.runtime.stack import RobotStack

    commands, states = queue.Queue(), queue.Queue()
    for c in first_commands:
        commands.put(c)
    cycles = [0]
    step = RobotStack.step

    def slow_step(self):
        step(self)
        cycles[0] += 1
        if stack_delay_s:
            time.sleep(stack_delay_s)
        if stop_when(self, cycles[0]):
            commands.put(Shutdown())

    monkeypatch.setattr(RobotStack, "step", slow_step)
    if plan_delay_s:
        run_plan = nav_mod._run_plan

        def slow_plan(*args):
            time.sleep(plan_delay_s)
            return run_plan(*args)

        monkeypatch.setattr(nav_mod, "_run_plan", slow_plan)
    run_robot_process(cfg, commands, states)
    out = []
    while not states.empty():
        out.append(states.get_nowait())
    return out


@pytest.mark.parametrize("backend", ["direct", "can"])
def test_simulated_time_waits_for_a_slow_stack(room, monkeypatch, backend):
    """At 10x with a stack that needs 25 ms of wall time per 50 ms cycle, the world does not run
    ahead: simulated time advanced exactly one control period per cycle, the true pose is the one
    an unloaded stepped run reaches with the same commands, and the measured speed-up says 2x.
    Over CANopen too (the served default), homing and heartbeats included."""
    n = 80
    cfg = RuntimeConfig(str(room), sim=True, backend=backend, sim_speed=10.0, seed=3)
    cmds = [ri.Teleop(0.4, 0.3, deadman_s=60.0)]
    loaded = _run_loop_in_process(cfg, monkeypatch, cmds, lambda _s, c: c == n, stack_delay_s=0.025)
    monkeypatch.undo()
    free = _run_loop_in_process(cfg.with_(sim_speed=None), monkeypatch, cmds, lambda _s, c: c == n)
    last, ref = loaded[-1], free[-1]
    started = loaded[0].stamp  # the state before the first cycle (after homing, over CANopen)
    assert last.stamp - started == pytest.approx(n * cfg.control_period_s, abs=1e-9)
    assert last.stamp == ref.stamp
    assert last.sim_truth.distance_to(START) > 0.5  # it did drive
    assert last.sim_truth == ref.sim_truth and last.pose == ref.pose
    # every cycle took >= 25 ms for 50 ms of robot time: at most 2x, whatever was asked for
    assert last.sim_speedup_max == 10.0
    assert last.sim_speedup_actual is not None and last.sim_speedup_actual <= 2.0
    assert ref.sim_speedup_max is None  # as fast as possible: no maximum


def test_a_slow_plan_costs_no_simulated_time(room, monkeypatch):
    """Planning stays in the navigator's thread when served, but the world waits for it: a plan
    slowed by 1.5 s of wall time (30 s of robot time at 20x, beyond the 2 s planning budget if
    counted in robot time) leads to the same navigation, to the same true end pose, as planning
    inline on an unloaded stepped run."""
    goal = Pose2D(4.0, 2.6, 0.3)
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=20.0, seed=5,
                        publish_particles=0, publish_scan_points=0)

    def done(stack, cycle):
        return stack.nav_state in ("succeeded", "aborted", "canceled") or cycle > 3000

    cmds = [ri.NavigateTo(goal, 0.05, 0.035)]
    served = _run_loop_in_process(cfg, monkeypatch, cmds, done, plan_delay_s=1.5)
    monkeypatch.undo()
    free = _run_loop_in_process(cfg.with_(sim_speed=None), monkeypatch, cmds, done)
    last, ref = served[-1], free[-1]
    assert any(s.nav_state == "planning" for s in served)  # the plan really ran while the loop went on
    assert ref.nav_state == "succeeded", ref.nav_reason
    assert last.nav_state == "succeeded", last.nav_reason
    assert last.stamp == ref.stamp
    assert last.sim_truth == ref.sim_truth


def test_pacer_keeps_the_speed_up_a_maximum():
    """The pacer sleeps a fast loop down to the maximum, and a late cycle is not made up for by
    running faster afterwards (beyond one slot): the world never outpaces the requested factor."""
    from robot.runtime.pacing import Pacer, SpeedMeter

    wall = [0.0]

    def sleep(dt):
        assert dt > 0
        wall[0] += dt

    pacer = Pacer(10.0, wall=lambda: wall[0], sleep=sleep)
    meter = SpeedMeter(window_s=100.0, wall=lambda: wall[0])
    sim = 0.0
    meter.sample(sim)
    for i in range(200):
        wall[0] += 0.001 if i != 100 else 1.0  # the cycle's own work; one cycle stalls for 1 s
        sim += 0.05
        pacer.wait(0.05)
        meter.sample(sim)
        if i == 99:
            assert wall[0] == pytest.approx(0.5)  # 5 s simulated in 0.5 s: exactly 10x while on time
            assert meter.speedup == pytest.approx(10.0)
    # after the stall: 99 more cycles at 10x, none faster to catch up
    assert wall[0] == pytest.approx(0.5 + 1.0 + 99 * 0.005, abs=1e-9)
    assert meter.speedup == pytest.approx(10.0 / 2.0, rel=0.01)  # 10 s simulated in ~2 s
    assert Pacer(None).wait(0.05) is None  # as fast as possible: no sleeping at all


def test_the_robot_reports_before_its_navigator_is_warm_and_a_goal_waits_for_it(room, monkeypatch):
    """The served loop publishes states, takes commands and stands still while the navigator still
    warms up (held here until released); a goal sent meanwhile is ``planning`` and waits, with
    simulated time, then runs to the end once the warm-up is done."""
    from robot.nav.navigator import Navigator

    release = threading.Event()
    warm_up = Navigator.warm_up

    def held(self, pose):
        release.wait(60.0)
        warm_up(self, pose)

    monkeypatch.setattr(Navigator, "warm_up", held)
    goal = Pose2D(4.0, 2.6, 0.3)
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=20.0, seed=5,
                        publish_particles=0, publish_scan_points=0)
    commands, states = queue.Queue(), queue.Queue()
    seen: dict[str, ri.RobotState] = {}
    failures: list[BaseException] = []

    def drive() -> None:  # the server's side, while the loop runs in this test's main thread
        try:
            seen["first"] = states.get(timeout=30.0)  # bounded: the warm-up is held much longer
            commands.put(ri.NavigateTo(goal, 0.05, 0.035))
            seen["waiting"] = wait_for(states, lambda s: s.nav_state == "planning", timeout=10.0)
            n = 0
            end = time.monotonic() + 1.0
            while time.monotonic() < end:  # the loop goes on publishing while the goal waits
                seen["still"] = states.get(timeout=5.0)
                n += 1
            seen["published"] = n
            release.set()
            seen["end"] = wait_for(states, lambda s: s.nav_state in ("succeeded", "aborted", "canceled"),
                                   timeout=120.0)
        except BaseException as exc:
            failures.append(exc)
        finally:
            release.set()
            commands.put(Shutdown())

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    run_robot_process(cfg, commands, states)
    driver.join(10.0)
    if failures:
        raise failures[0]
    first, waiting, still, end = seen["first"], seen["waiting"], seen["still"], seen["end"]
    assert first.warming_up and first.nav_state == "idle"
    assert waiting.warming_up and "warm-up" in waiting.nav_reason and waiting.global_path is None
    assert still.nav_state == "planning" and still.warming_up and seen["published"] >= 5
    # it stood while it waited, and so did the simulated world (as for a plan in flight)
    assert still.stamp == waiting.stamp and still.sim_truth.distance_to(first.sim_truth) < 0.01
    assert end.nav_state == "succeeded", end.nav_reason
    assert not end.warming_up and end.sim_truth.distance_to(goal) < 0.06
