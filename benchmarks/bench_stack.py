"""Benchmark the robot stack: one full control cycle (median), and a scenario run's speed-up.

1. Control cycle: ``RobotStack.step`` (drive feedback, odometry, AMCL on new scans, navigator or
   teleop, collision monitor, kinematics, drive command), timed alone (without the simulator's
   stepping between cycles), while navigating to a goal on the institute floor with the laser.
   Reported: median and 95th percentile, over several runs; the budget at 20 Hz is 50 ms.
2. Speed-up: a whole scenario (stack + simulator, headless, stepped clock) -- simulated seconds per
   wall second, and per CPU second of this process (what the code costs, whatever else the
   machine runs), median over several runs. The first trial of a process also pays one-off
   start-up (map, numba cache loads, the planner's tables); ``--warmup`` runs one trial first.

Run: ``python3 benchmarks/bench_stack.py [--runs N] [--scenario FILE] [--warmup]``.

Measured on the 2-core development machine, door challenge, lattice + rpp, laser, ``--warmup``,
each figure the median of 3 runs; the machine was shared with other jobs (load average from
``uptime`` in brackets), so the CPU-second figure is the steadier one. Before and after run
alternately:

- before (fe28b86): cycle median 1.72 ms; 12.6x wall; 20.0x per CPU second (load 5.3)
- after (fix-simspeed): cycle median 0.98 ms; 19.9x wall; 30.0x per CPU second (load 5.1)

(Two earlier passes, under load 7.4 to 8.9, gave 19.4x / 20.3x before and 29.1x / 28.3x after per
CPU second.) The scenario results (outcome, final errors, path length, duration) are the same.
Where the CPU goes now, per 50 ms control cycle (about 1.7 ms in all): the controller 0.36 ms,
AMCL 0.33 ms, the simulated laser 0.30 ms, the rest of the simulator 0.17 ms, the costmap update
0.15 ms, the collision monitor 0.13 ms.

Issue 16 pass (branch perf), profiled with cProfile on CPU time. Two things dominated that the
table above did not show: AMCL grew the costmap's unmapped marks over the whole grid whenever
they changed (about every second scan; some 13 % of an rpp trial: now only their bounding box),
and the controllers' footprint clearance read every outline point of every rollout pose, since
the field was capped at the reported 0.45 m and no group bound could ever skip a group (the field
is now kept to 0.8 m, values reported as before: 5.5x less kernel time; it was about 40 % of an
MPPI trial). The depth camera's obstacle memory sorted all its observed cells every scan (now
only the new ones). Every trial compared is identical to before bar the timings (door challenge
rpp seeds 0-2, mppi and dwa seed 0; door + obstacles depth rpp; ``forklift sim run --trials 2``
of tracked room + obstacle with mppi and bay docking with dwa + depth). The machine was shared and
heavily loaded throughout (load average 12-32 on 2 cores), so only the per-CPU-second figures
mean anything, and they too are lower than on an idle machine. Before (35b73e7) and after, run
back to back, ``--warmup``, each the median of 3 runs:

- rpp: before 11.3x, after 12.3x per CPU second (load 31); again, after first: 17.9x against
  14.7x (load 12-16)
- ``--controller mppi``: before 5.4x, after 9.6x per CPU second (load 29 / 16)

So the 50x of issue 16 is not reached for rpp (about 30x expected on an idle machine); what is
left is spread over many small numpy calls per cycle (laser, AMCL's per-scan score, costmap,
monitor, five physics steps), none above a tenth of the cycle.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot.runtime import interface as ri  # noqa: E402
from robot.runtime.stack import RobotStack  # noqa: E402
from robot.scenario.runner import make_config, run_trial  # noqa: E402
from robot.scenario.scenario import load_scenario  # noqa: E402


def cycle_times(scenario_path: Path, cycles: int, planner: str, controller: str, seed: int) -> np.ndarray:
    sc = load_scenario(scenario_path)
    from robot.mapfile import load_map

    stations = load_map(sc.map_path).stations
    cfg = make_config(sc, planner=planner, controller=controller, sensor=sc.sensor, seed=seed,
                      stations=stations)
    stack = RobotStack(cfg)
    goal = sc.goals[0]
    stack.handle(ri.NavigateTo(goal.target.resolve(stations), goal.xy_tolerance, goal.yaw_tolerance))
    times = []
    try:
        for _ in range(cycles):
            t0 = time.perf_counter()
            stack.step()
            times.append(time.perf_counter() - t0)
            stack.advance(cfg.control_period_s)
            if stack.nav_state in ("succeeded", "aborted", "canceled"):
                break
    finally:
        stack.close()
    return np.asarray(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cycles", type=int, default=600)
    ap.add_argument("--scenario", default=str(ROOT / "maps/scenarios/thesis_6_2_1_2_door_challenge.yaml"))
    ap.add_argument("--planner", default="lattice")
    ap.add_argument("--controller", default="rpp")
    ap.add_argument("--warmup", action="store_true", help="run one untimed trial first (start-up costs)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    path = Path(args.scenario)
    cycle_runs = [cycle_times(path, args.cycles, args.planner, args.controller, seed)
                  for seed in range(args.runs)]
    all_t = np.concatenate(cycle_runs) * 1000.0
    meds = [float(np.median(t) * 1000.0) for t in cycle_runs]
    print(f"control cycle ({path.stem}, {args.planner}+{args.controller}, laser): median "
          f"{statistics.median(meds):.2f} ms (runs: {', '.join(f'{m:.2f}' for m in meds)}), "
          f"p95 {np.percentile(all_t, 95):.2f} ms, max {all_t.max():.1f} ms over {len(all_t)} cycles; "
          f"budget at 20 Hz: 50 ms")
    sc = load_scenario(path)
    if args.warmup:
        run_trial(sc, planner=args.planner, controller=args.controller, seed=args.runs)
    speedups, cpu_speedups, outcomes = [], [], []
    for seed in range(args.runs):
        cpu0 = time.process_time()
        rec = run_trial(sc, planner=args.planner, controller=args.controller, seed=seed)
        cpu = time.process_time() - cpu0
        speedups.append(rec.result.duration_s / rec.result.wall_time_s)
        cpu_speedups.append(rec.result.duration_s / cpu)
        outcomes.append(rec.result.outcome)
    print(f"scenario speed-up ({path.stem}): median {statistics.median(speedups):.1f}x real time "
          f"(runs: {', '.join(f'{s:.1f}x' for s in speedups)}; outcomes {outcomes}); per CPU second: "
          f"median {statistics.median(cpu_speedups):.1f}x "
          f"(runs: {', '.join(f'{s:.1f}x' for s in cpu_speedups)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
