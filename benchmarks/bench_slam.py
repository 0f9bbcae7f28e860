"""Benchmark: graph SLAM (``forklift map build``) wall time, ms per scan and peak memory.

    python3 benchmarks/bench_slam.py LOG [--format carmen|mcap] [--runs 3] [--ref REF.tsv]
    python3 benchmarks/bench_slam.py --synthetic 5000 [--runs 1]

With a log: maps it ``--runs`` times, each run in a fresh ``forklift map build`` process (so the
peak resident memory is the whole command's), and prints the median wall time, the median of
the runs' median and max ms per scan, the peak RSS, and with ``--ref`` (a reference trajectory,
``timestamp x y theta`` per scan) the ATE after rigid alignment, as the CARMEN benchmarks score it.
With ``--synthetic N``: a CARMEN log of N scans is first simulated (the test suite's ring-corridor
world driven round and round, with drifting odometry), for the memory goal (5,000 scans in 1 GiB).
Goals: the ACES building log (440 scans) in under 20 s; 5,000 scans within 1 GiB.

Recorded (``carmen_drift.py`` seed 3 of the two Radish logs, defaults; docs/mapping.md):
ACES ATE 0.064 m, 7.4 CPU s, peak 230 MiB; MIT CSAIL ATE 0.057 m, 7.3 CPU s; the wall time
on a 2-core machine at load 15-28 was the queue (ACES 93 s), on an idle one it is the CPU time.
Synthetic 5,000 scans: 12,440 closures, peak 333 MiB, 249 CPU s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def run_once(log: str, fmt: str, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    before = ru0.ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "server.cli", "map", "build", log, "--format", fmt,
                           "--out", str(out), "--json"], capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"map build failed: {proc.stderr.strip()}")
    summary = json.loads(proc.stdout)
    summary["process_wall_s"] = wall
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU time of the command: what the wall time is on an idle core (it is single-threaded)
    summary["cpu_s"] = (ru.ru_utime - ru0.ru_utime) + (ru.ru_stime - ru0.ru_stime)
    # ru_maxrss of children is the largest child so far (KiB on Linux)
    summary["peak_rss_mib"] = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024.0
    return summary


def ate_rmse(ref_path: str, traj_path: str) -> float:
    def read(p):
        return np.array([[float(v) for v in ln.split()[:4]] for ln in open(p)
                         if ln.strip() and not ln.startswith("#")])
    r, e = read(ref_path), read(traj_path)
    if len(r) != len(e):
        raise SystemExit(f"reference has {len(r)} rows, trajectory {len(e)}")
    mr, me = r[:, 1:3].mean(0), e[:, 1:3].mean(0)
    u, _, vt = np.linalg.svd((e[:, 1:3] - me).T @ (r[:, 1:3] - mr))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1, d]) @ u.T
    err = (rot @ (e[:, 1:3] - me).T).T + mr - r[:, 1:3]
    return float(np.sqrt((err**2).sum(axis=1).mean()))


def synthetic_log(n: int, path: Path) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from slam_support import carmen_lines, simulate

    laps = 1.25
    recs, _ = simulate(seed=3, laps=laps)
    per_lap = len(recs) / laps
    recs, _ = simulate(seed=3, laps=n / per_lap + 0.01)
    path.write_text("\n".join(carmen_lines(recs[:n])) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?")
    ap.add_argument("--format", default="carmen", choices=["carmen", "mcap"])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ref", help="reference trajectory to score the result against (ATE)")
    ap.add_argument("--synthetic", type=int, default=0, help="simulate a log of this many scans")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        log = a.log
        if a.synthetic:
            log = str(Path(tmp) / "synthetic.log")
            synthetic_log(a.synthetic, Path(log))
        if not log:
            ap.error("give a LOG or --synthetic N")
        runs = [run_once(log, a.format, Path(tmp) / f"out{k}") for k in range(a.runs)]
        result = {
            "log": log if not a.synthetic else f"synthetic ({a.synthetic} scans)",
            "runs": a.runs,
            "scans": runs[0]["scans"],
            "loop_closures": runs[0]["loop_closures"],
            "wall_s_median": round(statistics.median(r["wall_s"] for r in runs), 2),
            "cpu_s_median": round(statistics.median(r["cpu_s"] for r in runs), 2),
            "load_average_1min": round(os.getloadavg()[0], 1),
            "ms_per_scan_median": round(statistics.median(r["ms_per_scan"]["median"] for r in runs), 1),
            "ms_per_scan_max_median": round(statistics.median(r["ms_per_scan"]["max"] for r in runs), 1),
            "peak_rss_mib": round(max(r["peak_rss_mib"] for r in runs), 1),
        }
        if a.ref:
            result["ate_rmse_m"] = round(ate_rmse(a.ref, runs[0]["trajectory"]), 4)
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
