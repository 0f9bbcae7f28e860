"""Swap time by phase on the service-station map, in robot time (the figures do not depend on the host).

    PYTHONPATH=. python3 benchmarks/bench_station.py [--vans 4] [--seeds 3] [--backend auto|direct|can]

Runs ``forklift sim station`` (``server.sim_station.run``: the server's own swap-job code on the full
simulated stack, stepped clock) once per seed, with ``--vans`` vans spaced ``--spacing-s`` apart so
each swap has the forklift to itself, and prints per phase the median and max robot seconds over
every completed swap, the swap's total (job start to end), and the place errors. The issue's anchor:
a swap should take at most 4 min of robot time (commercial car battery-swap stations take 3-5 min).

``--server-stall-ms D`` emulates a loaded server (its state thread stalls D ms, then runs D ms) and
``--lockstep-s 0`` turns the lockstep off (simulated time then runs on while the server reacts):
together they show the robot time a swap loses without the lockstep, and that with it (default
0.25 s) the swap times do not depend on how fast the server reacts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from server.sim_station import DEFAULT_MAP, run  # noqa: E402
from server.swap_jobs import SWAP_PHASES  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vans", type=int, default=4, help="swaps per run")
    p.add_argument("--seeds", type=int, default=2, help="runs (seeds 0..N-1)")
    p.add_argument("--spacing-s", type=float, default=420.0, help="robot seconds between van arrivals")
    p.add_argument("--backend", default="", choices=("", "auto", "direct", "can"))
    p.add_argument("--sim-speed", default="max")
    p.add_argument("--map", default=str(DEFAULT_MAP))
    p.add_argument("--lockstep-s", type=float, default=0.25,
                   help="simulated time leads the last state the server handled by at most this (0: off)")
    p.add_argument("--server-stall-ms", type=float, default=0.0,
                   help="emulate a loaded server: its state thread stalls this long, then runs as long")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    phases: dict[str, list[float]] = {}
    totals: list[float] = []
    places: list[float] = []
    failed = 0
    wall0 = time.monotonic()
    for seed in range(a.seeds):
        args = argparse.Namespace(
            map=a.map,
            hours=a.vans * a.spacing_s / 3600.0,
            vans=a.vans,
            arrivals=None,
            seed=seed,
            sim_speed=a.sim_speed,
            backend=a.backend,
            stall_s=1800.0,
            wall_limit_s=0.0,
            json=True,
            plot=None,
            quiet=True,
            keep_phases=True,
            lockstep_s=a.lockstep_s,
            server_stall_ms=a.server_stall_ms,
        )
        r = run(args)
        failed += r["swaps_failed"]
        totals += r["swap_times"]
        places += r["place_errors"]
        for name, xs in r["phase_samples"].items():
            phases.setdefault(name, []).extend(xs)
        print(
            f"seed {seed}: {r['swaps_completed']}/{r['swaps_requested']} swaps, "
            f"swap median {r['swap_time_s']['median']} s, wall {r['wall_s']} s",
            file=sys.stderr,
        )
    out = {
        "swaps": len(totals),
        "failed": failed,
        "swap_s": {
            "median": round(statistics.median(totals), 1) if totals else None,
            "max": round(max(totals), 1) if totals else None,
        },
        "phases_s": {
            n: {"median": round(statistics.median(phases[n]), 2), "max": round(max(phases[n]), 2)}
            for n in SWAP_PHASES
            if phases.get(n)
        },
        "place_error_m_max": round(max(places), 4) if places else None,
        "wall_s": round(time.monotonic() - wall0, 1),
    }
    if a.json:
        print(json.dumps(out))
        return 0
    print(f"lockstep {a.lockstep_s} s, server stall {a.server_stall_ms} ms")
    print(f"{'phase':<18} {'median s':>9} {'max s':>8}")
    for n, v in out["phases_s"].items():
        print(f"{n:<18} {v['median']:>9.2f} {v['max']:>8.2f}")
    print(f"{'swap (total)':<18} {out['swap_s']['median']!s:>9} {out['swap_s']['max']!s:>8}")
    print(
        f"{out['swaps']} swaps ({failed} failed), max place error {out['place_error_m_max']} m, "
        f"wall {out['wall_s']} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
