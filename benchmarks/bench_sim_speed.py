"""How much faster than real time the simulated forklift runs (direct drive-train backend).

Each run drives one 3 m UMBmark square closed loop on odometry (a 50 Hz control loop: feedback,
odometry, kinematics, set points) on a stepped clock (5 ms physics steps) with the drive models,
the body, collision checks and the LMS100 laser at 25 Hz running; optionally the depth sensor too.
Prints the median speed-up (simulated seconds per wall second) over several runs, and the cost of
the parts. The issue's aim: at least 20x.

``--served N``: the robot process' own loop (``run_robot_process``, as ``forklift serve`` runs it,
CANopen backend) at ``--sim-speed N`` drives the basic-movement scenario's goal, optionally with
``--hogs K`` busy processes loading the host. Reported: control cycles per simulated second (the
control rate as the simulated world saw it: 20 when the world never outran the stack), the
achieved speed-up, the backend fallback (if any) and the goal's result and true error. (A few
cycles more than 20 per simulated second are the cycles that ran while simulated time waited for
an asynchronous plan.)

    python3 benchmarks/bench_sim_speed.py [--runs 5] [--depth]
    python3 benchmarks/bench_sim_speed.py --served 10 [--hogs 2] [--timeout 120]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from robot.geometry import Pose2D
from robot.runtime.clock import SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World, make_hall_grid
from robot.testdrive import OdometryDriver


def one_run(world: World, seed: int, depth: bool) -> tuple[float, float]:
    sim = ForkliftSimulator(world, seed=seed, laser=True, depth=depth)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    driver = OdometryDriver(sim.make_direct_drivetrain(clock=clock), clock)
    t0 = time.perf_counter()
    driver.square(3.0, 1)
    wall = time.perf_counter() - t0
    return clock.now(), wall


def part_costs(world: World) -> dict[str, float]:
    sim = ForkliftSimulator(world, seed=0, laser=False, depth=False)
    sim.make_direct_drivetrain().command(0.5, 0.2)
    n = 4000
    t0 = time.perf_counter()
    for i in range(n):
        sim.step(i * 0.005, 0.005)
    step_us = (time.perf_counter() - t0) / n * 1e6
    laser = ForkliftSimulator(world, seed=0).sensors["laser"]
    rng = np.random.default_rng(0)
    poses = [Pose2D(rng.uniform(0, 8), rng.uniform(-2, 5), rng.uniform(-3, 3)) for _ in range(500)]
    t0 = time.perf_counter()
    for p in poses:
        laser.scan(p, 0.0)
    scan_us = (time.perf_counter() - t0) / len(poses) * 1e6
    return {"physics_step_us": step_us, "laser_scan_us": scan_us}


def _hog() -> None:
    while True:
        pass


def served_run(speed: float, hogs: int, timeout_s: float) -> None:
    """The robot process loop in this process (main thread), one navigation goal, host loaded."""
    import multiprocessing as mp
    import queue
    import threading
    from pathlib import Path

    from robot.mapfile import load_map
    from robot.runtime import interface as ri
    from robot.runtime.process import Shutdown, run_robot_process
    from robot.runtime.stack import RobotStack
    from robot.scenario.runner import make_config
    from robot.scenario.scenario import load_scenario

    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "maps/scenarios/thesis_6_2_1_1_basic_movement.yaml")
    stations = load_map(sc.map_path).stations
    cfg = make_config(sc, planner="lattice", controller="rpp", sensor=sc.sensor, seed=0, stations=stations)
    cfg = cfg.with_(backend="auto", sim_speed=speed)
    goal = sc.goals[0]
    target = goal.target.resolve(stations)
    cycles = [0]
    step = RobotStack.step

    def counting_step(self):  # the bench's own probe: how many control cycles ran
        cycles[0] += 1
        return step(self)

    RobotStack.step = counting_step
    commands, states = queue.Queue(), queue.Queue(maxsize=4)
    procs = [mp.get_context("fork").Process(target=_hog, daemon=True) for _ in range(hogs)]
    for pr in procs:
        pr.start()
    result: dict = {}

    def supervise() -> None:
        s = states.get(timeout=300)  # the first state: the stack is up
        result["errors"] = [e.message for e in s.errors]
        commands.put(ri.NavigateTo(target, goal.xy_tolerance, goal.yaw_tolerance))
        result["c0"], result["w0"], result["t0"] = cycles[0], time.perf_counter(), s.stamp
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                s = states.get(timeout=1.0)
            except queue.Empty:
                continue
            result["last"] = s
            if s.nav_state in ("succeeded", "aborted", "canceled"):
                break
        result["c1"], result["w1"] = cycles[0], time.perf_counter()
        commands.put(Shutdown())

    th = threading.Thread(target=supervise, daemon=True)
    th.start()
    try:
        run_robot_process(cfg, commands, states)
    finally:
        for pr in procs:
            pr.terminate()
        RobotStack.step = step
    th.join(5.0)
    s = result["last"]
    sim_s = s.stamp - result["t0"]
    wall_s = result["w1"] - result["w0"]
    n = result["c1"] - result["c0"]
    print(f"served at --sim-speed {speed:g} with {hogs} hog(s): "
          f"start-up warnings {result['errors'] or 'none'}")
    print(f"  navigation: {s.nav_state} {s.nav_reason!r}; true distance to the goal "
          f"{s.sim_truth.distance_to(target) * 100:.1f} cm")
    print(f"  {sim_s:.1f} s simulated in {wall_s:.1f} s wall -> {sim_s / wall_s:.2f}x achieved; "
          f"{n} control cycles = {n / sim_s:.2f} per simulated second "
          f"(control rate {cfg.control_rate_hz:g} Hz)")
    actual = getattr(s, "sim_speedup_actual", None)
    if actual is not None:
        print(f"  RobotState.sim_speedup_actual {actual:.2f}x (max {s.sim_speedup_max})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--depth", action="store_true", help="also run the depth sensor at 30 Hz")
    ap.add_argument("--served", type=float, help="run the robot process loop at this sim speed instead")
    ap.add_argument("--hogs", type=int, default=0, help="busy processes loading the host (--served)")
    ap.add_argument("--timeout", type=float, default=120.0, help="wall seconds for the goal (--served)")
    args = ap.parse_args()
    if args.served:
        served_run(args.served, args.hogs, args.timeout)
        return
    world = World(make_hall_grid())
    one_run(world, 0, args.depth)  # warm-up (numba compilation, caches)
    speedups = []
    for seed in range(args.runs):
        sim_s, wall_s = one_run(world, seed, args.depth)
        speedups.append(sim_s / wall_s)
        print(f"run {seed}: {sim_s:.1f} s simulated in {wall_s:.2f} s wall -> {sim_s / wall_s:.1f}x")
    costs = part_costs(world)
    print(f"physics step (drives, body, collision check): mean {costs['physics_step_us']:.0f} us")
    print(f"one 541-beam laser scan: {costs['laser_scan_us']:.0f} us")
    sensors = "laser + depth" if args.depth else "laser"
    print(f"median speed-up over real time ({sensors}, direct backend, {args.runs} runs): "
          f"{statistics.median(speedups):.1f}x (aim >= 20x)")


if __name__ == "__main__":
    main()
