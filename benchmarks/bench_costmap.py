"""Benchmark: one costmap update (ray-traced clearing, marking, re-inflation) from a 541-beam scan.

Run: ``python3 benchmarks/bench_costmap.py``. The scans are cast on the service station map
(the default map) from the ``start`` station, alternating between a scene with a box 2.5 m
ahead that is not on the map and the empty scene, so every update both marks and clears. Prints
the median (and 90th percentile) over the runs; also the one-off build of the costmap.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.messages import LaserScan
from robot.nav.costmap import Costmap
from robot.params import DEFAULT_PARAMS

MAP = Path(__file__).resolve().parents[1] / "maps" / "service_station.yaml"


def cast_scan(occupied: np.ndarray, grid, sensor: Pose2D, beams: int = 541, noise_m: float = 0.0,
              seed: int = 0) -> LaserScan:
    """A 270 deg, 0.5 deg scan by marching each ray in 1 cm steps (setup only, not timed)."""
    p = DEFAULT_PARAMS
    angle_min = -p.laser_fov_rad / 2
    inc = p.laser_fov_rad / (beams - 1)
    ang = sensor.yaw + angle_min + inc * np.arange(beams)
    t = np.arange(0.2, p.laser_range_m[1], 0.01)
    xs = sensor.x + np.cos(ang)[:, None] * t[None, :]
    ys = sensor.y + np.sin(ang)[:, None] * t[None, :]
    col, row = grid.world_to_cell(xs, ys)
    inb = grid.in_bounds(col, row)
    hit = np.zeros(xs.shape, dtype=bool)
    hit[inb] = occupied[row[inb], col[inb]]
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    ranges = np.where(first >= 0, t[np.maximum(first, 0)], np.inf)
    ranges = ranges + np.random.default_rng(seed).normal(0.0, noise_m, beams) if noise_m else ranges
    return LaserScan(0.0, angle_min, inc, ranges, p.laser_range_m[0], p.laser_range_m[1])


def main(runs: int = 60) -> None:
    bundle = load_map(MAP)
    t0 = time.perf_counter()
    cm = Costmap.from_bundle(bundle)
    build_ms = (time.perf_counter() - t0) * 1e3
    start = bundle.stations["start"]
    sensor = start.compose(Pose2D(DEFAULT_PARAMS.laser_x_m, 0.0, 0.0))
    walls = bundle.grid.data >= 65
    with_box = walls.copy()
    box = bundle.grid.copy()
    corners = np.array([[2.5, -0.4], [3.1, -0.4], [3.1, 0.4], [2.5, 0.4]])
    box.fill_polygon(sensor.transform_points(corners), 100)
    with_box |= box.data >= 65
    g = bundle.grid
    print(f"service_station {g.width}x{g.height} cells @ {g.resolution} m; costmap build {build_ms:.1f} ms")
    # Noisy scans (3 cm range noise, 10 scans each scene) put returns in free cells next to the walls
    # all around the hall, as a real laser and a slightly wrong pose do; clean ones hit walls exactly.
    # The third case marks returns next to walls too (static_tolerance_m=0, as Nav2): more marks
    # all round the hall, so clearing and re-inflation cover most of it.
    nav2 = Costmap.from_bundle(bundle, static_tolerance_m=0.0)
    cases = (("noisy scans (3 cm)", 0.03, cm), ("exact scans", 0.0, cm),
             ("noisy scans, wall returns marked", 0.03, nav2))
    for label, noise, cm in cases:
        scans = [cast_scan(scene, g, sensor, noise_m=noise, seed=k) for k in range(10)
                 for scene in (with_box, walls)]
        assert len(scans[0].ranges) == 541 and np.isfinite(scans[0].ranges).sum() > 100
        cm.clear_obstacles()
        times = []
        for i in range(runs + 5):
            t = time.perf_counter()
            cm.update_from_scan(scans[i % len(scans)], sensor, now=i * 0.04)
            if i >= 5:  # warm-up
                times.append((time.perf_counter() - t) * 1e3)
        times.sort()
        p90 = times[math.floor(0.9 * (len(times) - 1))]
        print(f"costmap update from a 541-beam scan, {label}: median {statistics.median(times):.2f} ms, "
              f"p90 {p90:.2f} ms over {len(times)} runs ({int(cm.obstacles.sum())} marked cells)")


if __name__ == "__main__":
    main()
