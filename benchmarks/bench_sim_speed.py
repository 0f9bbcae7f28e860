"""How much faster than real time the simulated forklift runs (direct drive-train backend).

Each run drives one 3 m UMBmark square closed loop on odometry (a 50 Hz control loop: feedback,
odometry, kinematics, set points) on a stepped clock (5 ms physics steps) with the drive models,
the body, collision checks and the LMS100 laser at 25 Hz running; optionally the depth sensor too.
Prints the median speed-up (simulated seconds per wall second) over several runs, and the cost of
the parts. The issue's aim: at least 20x.

    python3 benchmarks/bench_sim_speed.py [--runs 5] [--depth]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from robot.geometry import Pose2D
from robot.sim.clock import SteppedClock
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--depth", action="store_true", help="also run the depth sensor at 30 Hz")
    args = ap.parse_args()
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
