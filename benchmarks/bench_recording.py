"""Benchmark: the MCAP run recorder's cost (robot.recording.mcap_log.McapRunWriter): one control
cycle written as the server writes it (a 541-beam scan, odometry, estimate, frames, truth),
median over cycles, and the file size per minute of a run at 20 Hz.

    python3 benchmarks/bench_recording.py [--cycles 2000]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D
from robot.messages import LaserScan
from robot.recording.mcap_log import McapRunWriter


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        w = McapRunWriter(path)
        times = []
        for k in range(args.cycles):
            t = 0.05 * k
            ranges = np.where(rng.random(541) < 0.1, 8.0, rng.uniform(0.3, 7.9, 541))
            scan = LaserScan(t, -2.356, 0.00873, ranges, 0.2, 8.0, Pose2D(0.12, 0.0, 0.0))
            pose = Pose2D(0.01 * k, 0.002 * k, 0.001 * k)
            t0 = time.perf_counter()
            w.scan(scan)
            w.state(t, pose, pose, pose)
            times.append(1e3 * (time.perf_counter() - t0))
        w.close()
        size = path.stat().st_size
    minutes = args.cycles * 0.05 / 60
    print(f"{args.cycles} cycles: {statistics.median(times):.2f} ms median per cycle written "
          f"(max {max(times):.1f} ms: a chunk compressed), {size / minutes / 1e6:.1f} MB per minute at 20 Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
