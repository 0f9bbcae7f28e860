"""Benchmark: one AMCL filter update (prediction, likelihood-field correction, clustering, KLD
resampling) with 2000 particles and 60 beams, on the simulator's hall map with a simulated
LMS100 scan. Prints the median over runs (aim: under 10 ms).

    python3 benchmarks/bench_amcl.py [--particles 2000] [--beams 60] [--runs 200] [--model likelihood_field]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from robot.geometry import Pose2D
from robot.messages import Odometry
from robot.nav.amcl import Amcl, AmclConfig
from robot.sim.sensors import SimLaser
from robot.sim.world import World, make_hall_grid


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--beams", type=int, default=60)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--model", default="likelihood_field", choices=["likelihood_field", "beam"])
    args = ap.parse_args(argv)
    grid = make_hall_grid()
    world = World(grid)
    laser = SimLaser(world, rng=np.random.default_rng(1))
    n = args.particles
    # min = max: every update keeps exactly n particles, so the figure is for n particles.
    cfg = AmclConfig(min_particles=n, max_particles=n, max_beams=args.beams, laser_model=args.model)
    amcl = Amcl(grid, config=cfg, seed=1)
    # The robot drives back and forth along a 0.6 m line at the hall's (2, 1); odometry (in its own
    # frame) and the scans agree, every step is 0.15 m (past update_min_d: always a full filter step).
    origin = Pose2D(2.0, 1.0, 0.3)
    offsets = [0.0, 0.15, 0.3, 0.45, 0.6, 0.45, 0.3, 0.15]
    scans = [laser.scan(origin.compose(Pose2D(d, 0.0, 0.0)), 0.0) for d in offsets]
    amcl.set_initial_pose(origin, np.diag([0.04, 0.04, 0.01]))
    times: list[float] = []
    cpu: list[float] = []
    for i in range(args.runs + 10):
        k = i % len(offsets)
        odom = Odometry(float(i), Pose2D(offsets[k], 0.0, 0.0))
        scan = scans[k]
        scan.stamp = float(i)
        t0, c0 = time.perf_counter(), time.process_time()
        est = amcl.update(odom, scan, float(i))
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        assert est is not None and est.filter_updated
        if i >= 10:  # warm-up
            times.append(dt)
            cpu.append(dc)
    err = est.pose.distance_to(origin.compose(Pose2D(offsets[(args.runs + 9) % len(offsets)], 0.0, 0.0)))
    med = statistics.median(times) * 1e3
    q = np.percentile(np.array(times) * 1e3, [10, 90])
    load = os.getloadavg()[0]
    print(f"AMCL update ({args.model}): {n} particles, {args.beams} beams: median {med:.2f} ms wall "
          f"(p10 {q[0]:.2f}, p90 {q[1]:.2f}), median {statistics.median(cpu) * 1e3:.2f} ms CPU, over "
          f"{len(times)} runs; final error {err * 100:.1f} cm; "
          f"load average {load:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
