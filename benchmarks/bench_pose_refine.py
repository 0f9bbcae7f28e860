"""Benchmark: refining an initial pose 1 m and 30 deg off by scan matching (robot.nav.pose_refine),
at every station of the institute floor and the service station, with the simulated LMS100 (noise
on). Prints the median and the worst time per refinement and the error against the truth.

    python3 benchmarks/bench_pose_refine.py [--tries 3]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.mapfile import load_map
from robot.nav.pose_refine import PoseRefiner
from robot.sim.sensors import SimLaser
from robot.sim.world import World

MAPS = Path(__file__).resolve().parents[1] / "maps"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=3, help="random 1 m / 30 deg offsets per station")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    times, exy, eyaw, failed = [], [], [], 0
    for name in ("institute_floor", "service_station"):
        bundle = load_map(MAPS / f"{name}.yaml")
        laser = SimLaser(World(bundle.grid), rng=np.random.default_rng(1))
        refiner = PoseRefiner(bundle.grid)
        refiner.refine(laser.scan(bundle.stations["start"], 0.0), bundle.stations["start"])  # warm tables
        for truth in bundle.stations.values():
            for _ in range(args.tries):
                b = rng.uniform(0, 2 * math.pi)
                prior = Pose2D(truth.x + math.cos(b), truth.y + math.sin(b),
                               truth.yaw + rng.choice([-1.0, 1.0]) * math.radians(30.0))
                scan = laser.scan(truth, 0.0)
                t0 = time.perf_counter()
                r = refiner.refine(scan, prior)
                times.append(1000 * (time.perf_counter() - t0))
                failed += not r.ok
                exy.append(100 * math.hypot(r.pose.x - truth.x, r.pose.y - truth.y))
                eyaw.append(math.degrees(abs(wrap_angle(r.pose.yaw - truth.yaw))))
    print(f"{len(times)} refinements (1 m / 30 deg off): {statistics.median(times):.0f} ms median, "
          f"{max(times):.0f} ms max; error {statistics.median(exy):.1f} cm / "
          f"{statistics.median(eyaw):.2f} deg median, {max(exy):.1f} cm / {max(eyaw):.2f} deg max; "
          f"{failed} refused")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
