"""How fast several simulated forklifts in one world run (robot processes sharing the world over MQTT).

Starts an embedded broker and N robot processes (``tests/fleet_support.fleet_world``: the full stack,
direct backend, as fast as possible) on a 12 m x 6 m room, lets them stand for ``--seconds`` of wall
time, and reports simulated seconds per wall second of FL-1 (every process is within ``--lag``
control periods of the others, so one speaks for all). Runs each ``--robots`` value with each
``--lag`` value, ``--runs`` times, and prints the medians. Simulated time is a maximum-speed stepped
clock: what costs is each process' cycle plus the waits for the others' bodies.

    python3 benchmarks/bench_fleet_world.py [--robots 1 2 3] [--lag 0 1] [--runs 3] [--seconds 10]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.geometry import Pose2D
from tests.fleet_support import fleet_world
from tests.test_stack import make_room

STARTS = [Pose2D(2.0, 2.0, 0.0), Pose2D(6.0, 4.0, math.pi), Pose2D(9.0, 2.0, math.pi), Pose2D(6.0, 1.5, 0.0)]


def one_run(room: Path, n: int, lag: int, seconds: float) -> float:
    with fleet_world(room, STARTS[:n], vda=False, lag_periods=lag) as f:
        time.sleep(1.0)
        t0, s0 = time.monotonic(), f.state("FL-1").stamp
        time.sleep(seconds)
        return (f.state("FL-1").stamp - s0) / (time.monotonic() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--lag", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    if max(args.robots) > len(STARTS) or min(args.robots) < 1:
        ap.error(f"--robots must be 1 to {len(STARTS)}")
    room = make_room(Path(tempfile.mkdtemp(prefix="bench-fleet-")), 12.0, 6.0)
    print("robots  lag  speed-up (median of runs)  runs")
    for n in args.robots:
        for lag in args.lag if n > 1 else [0]:
            xs = [one_run(room, n, lag, args.seconds) for _ in range(args.runs)]
            runs = ", ".join(f"{x:.2f}" for x in xs)
            print(f"{n:6d}  {lag:3d}  {statistics.median(xs):10.2f}x  {runs}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
