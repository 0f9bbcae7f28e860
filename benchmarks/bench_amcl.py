"""Benchmark: one AMCL filter update (prediction, likelihood-field correction, clustering, KLD
resampling) with 2000 particles and 60 beams, on the simulator's hall map with a simulated
LMS100 scan. Prints the median over runs (aim: under 10 ms).

    python3 benchmarks/bench_amcl.py [--particles 2000] [--beams 60] [--runs 200] [--model likelihood_field]
"""

from __future__ import annotations

import argparse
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
    true_pose = Pose2D(2.0, 1.0, 0.3)
    amcl.set_initial_pose(true_pose, np.diag([0.04, 0.04, 0.01]))
    scans = [laser.scan(true_pose, 0.0) for _ in range(8)]
    times = []
    for i in range(args.runs + 10):
        # Back and forth by 0.15 m (past update_min_d, so every call is a full filter step) while the
        # scan is taken at one pose: the cloud stays where the scan says the robot is.
        odom_x = 0.15 if i % 2 == 0 else 0.0
        odom = Odometry(float(i), Pose2D(odom_x, 0.0, 0.0))
        scan = scans[i % len(scans)]
        scan.stamp = float(i)
        t0 = time.perf_counter()
        est = amcl.update(odom, scan, float(i))
        dt = time.perf_counter() - t0
        assert est is not None and est.filter_updated
        if i >= 10:  # warm-up
            times.append(dt)
    med = statistics.median(times) * 1e3
    q = np.percentile(np.array(times) * 1e3, [10, 90])
    print(f"AMCL update ({args.model}): {n} particles, {args.beams} beams: median {med:.2f} ms "
          f"(p10 {q[0]:.2f}, p90 {q[1]:.2f}) over {len(times)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
