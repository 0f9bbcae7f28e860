"""Benchmark: one footprint collision check (FootprintChecker), single and batched.

Four kinds of poses on the institute floor map (5 cm cells) and the warehouse (3 cm cells):
"open" (far from walls: the distance-field early out), "near" (within a metre of walls: the
covering discs or the full row-run test; free only), "edge" (base_link 0.5-1 m from walls, free or
not: where the exact decision runs most), "hit" (overlapping walls). Prints the median over
--runs repetitions of: the batched call per pose (``collides_many`` on N poses; wall and process
CPU time, the latter is what counts on a shared machine) and the single call (``collides``, i.e.
Python overhead included); and, on the same poses, the batched call of the conservative masks
alone (``exact=False``, the checker before the exact decision) with its share of hits.

    python3 benchmarks/bench_footprint.py [--runs 7] [--n 20000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

# run from anywhere: this checkout's packages, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from robot.mapfile import load_map
from robot.nav.collision import FootprintChecker
from robot.nav.costmap import Costmap

MAPS = Path(__file__).resolve().parents[1] / "maps"


def sample_poses(checker: FootprintChecker, kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    h, w = checker.lethal.shape
    res = checker.resolution
    out = []
    while sum(len(o) for o in out) < n:
        m = 4 * n
        gx = rng.uniform(0, w * res, m)
        gy = rng.uniform(0, h * res, m)
        col = np.minimum((gx / res).astype(int), w - 1)
        row = np.minimum((gy / res).astype(int), h - 1)
        clr = checker.clearance[row, col]
        yaw = rng.uniform(-np.pi, np.pi, m)
        world = np.column_stack([gx + checker.origin.x, gy + checker.origin.y, yaw + checker.origin.yaw])
        if kind == "open":
            sel = clr > checker.circumscribed_m + 0.3
        elif kind == "near":
            sel = (clr > 0.35) & (clr < 1.0)
        elif kind == "edge":
            sel = (clr > 0.5) & (clr < 1.0)
        else:
            sel = clr < 0.3
        cand = world[sel]
        if kind == "near":
            cand = cand[~checker.collides_many(cand)]
        out.append(cand)
    return np.vstack(out)[:n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for name in ("institute_floor", "warehouse"):
        cm = Costmap.from_bundle(load_map(MAPS / f"{name}.yaml"))
        t0 = time.perf_counter()
        checker = FootprintChecker(cm.lethal_mask(), cm.resolution, cm.origin)
        t_build = time.perf_counter() - t0
        m = checker.masks
        runs_per_mask = len(m.runs) / len(m.cells_per_mask)
        print(f"\n== {name} ({cm.width}x{cm.height} at {cm.resolution} m): checker built in "
              f"{t_build * 1e3:.0f} ms (masks cached per resolution); {m.heading_bins} heading bins x "
              f"{m.subcell ** 2} sub-cells, {m.cells_per_mask.mean():.0f} cells / {runs_per_mask:.0f} "
              f"row runs per mask, over-approximation <= {m.dilation_m * 100:.1f} cm")
        conservative = FootprintChecker(cm.lethal_mask(), cm.resolution, cm.origin, exact=False)
        checker.collides_many(sample_poses(checker, "open", 10, rng))
        for kind in ("open", "near", "edge", "hit"):
            poses = sample_poses(checker, kind, args.n, rng)
            batch, batch_cpu = [], []
            for _ in range(args.runs):
                t = time.perf_counter()
                c = time.process_time()
                hits = checker.collides_many(poses)
                batch.append((time.perf_counter() - t) / len(poses))
                batch_cpu.append((time.process_time() - c) / len(poses))
            cons_cpu = []
            for _ in range(args.runs):
                c = time.process_time()
                cons_hits = conservative.collides_many(poses)
                cons_cpu.append((time.process_time() - c) / len(poses))
            single = []
            few = poses[:2000]
            for _ in range(args.runs):
                t = time.perf_counter()
                for p in few:
                    checker.collides(p[0], p[1], p[2])
                single.append((time.perf_counter() - t) / len(few))
            print(f"{kind:5s}: batched {statistics.median(batch) * 1e9:7.0f} ns/pose "
                  f"({statistics.median(batch_cpu) * 1e9:5.0f} CPU), single call "
                  f"{statistics.median(single) * 1e6:6.2f} us (incl. Python), {hits.mean() * 100:5.1f}% hit"
                  f" | masks alone {statistics.median(cons_cpu) * 1e9:5.0f} ns CPU, "
                  f"{cons_hits.mean() * 100:5.1f}% hit")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
