"""Traffic control on the service station's route graph, without robots: random trips, N forklifts.

Each run places N forklifts on random station nodes (none touching another) and gives each a random
goal; every tick traffic control steps (``Traffic.step``) and each forklift with a released node
ahead moves one node with probability 0.7. Reports how many runs ended with everyone at the goal,
deadlocks found and left unresolved, ticks to finish (median), and the time per step. Checks the
invariant (no two forklifts hold a common resource) after every change and stops if it breaks.

    python3 benchmarks/bench_traffic.py [--robots 2 3 4] [--runs 100] [--seed 1]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.mapfile import load_map
from server.fleet.graph import derive
from server.fleet.traffic import Traffic
from server.settings import REPO_ROOT


def disjoint(t: Traffic) -> bool:
    held = [t.held(v) for v in sorted(t.vehicles())]
    return all(not a & b for i, a in enumerate(held) for b in held[i + 1:])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, nargs="+", default=[2, 3, 4])
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--ticks", type=int, default=400)
    args = p.parse_args()
    t0 = time.perf_counter()
    g = derive(load_map(str(REPO_ROOT / "maps" / "service_station.yaml")))
    res = g.resources()
    print(f"graph: {len(g.nodes)} nodes, {len(g.edges)} edges, derived with resources in "
          f"{time.perf_counter() - t0:.2f} s")
    stops = sorted(n for n, x in g.nodes.items() if x.kind != "aisle")
    for n in args.robots:
        rng = random.Random(args.seed)
        runs = done = found = unresolved = 0
        ticks, steps = [], []
        while runs < args.runs:
            starts, goals = rng.sample(stops, n), rng.sample(stops, n)
            if any(res[a] & res[b] for i, a in enumerate(starts) for b in starts[:i]):
                continue
            t = Traffic(g)
            for i, a in enumerate(starts):
                t.place(f"FL-{i + 1}", a)
            for i, b in enumerate(goals):
                if b not in t.parked.values() or t.parked[f"FL-{i + 1}"] == b:
                    t.plan(f"FL-{i + 1}", b)
            runs += 1
            for k in range(args.ticks):
                s0 = time.perf_counter()
                t.step()
                steps.append(time.perf_counter() - s0)
                for v in sorted(t.plans):
                    q = t.plans[v]
                    if q.released > q.at and rng.random() < 0.7:
                        t.reached(v, q.at + 1)
                if not disjoint(t):
                    print(f"INVARIANT BROKEN with {n} forklifts, run {runs}, tick {k}")
                    return 1
                if not t.plans:
                    done += 1
                    ticks.append(k)
                    break
            found += t.deadlocks_found
            unresolved += t.deadlocks_unresolved
        print(f"{n} forklifts: {done}/{runs} runs everyone arrived; deadlocks found {found}, unresolved "
              f"{unresolved}; ticks median {statistics.median(ticks) if ticks else None}; step median "
              f"{1000 * statistics.median(steps):.2f} ms, max {1000 * max(steps):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
