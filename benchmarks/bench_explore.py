"""Benchmark: autonomous exploration of the institute floor and the service station, then the
thesis scenarios of each floor run on the map the robot built (not the drawn one).

For every floor and seed: ``forklift sim explore`` (the full stack, CANopen drives by default)
from the floor's start knowing nothing, the map saved; then every scenario of that floor with
``--robot-map`` set to it (the world, start and goals stay the scenario's; judged by truth).
Prints one line per run and the medians per floor; ``--json`` one object at the end.

    python3 benchmarks/bench_explore.py [--seeds 0 1] [--floor institute_floor] [--backend can]
                                        [--time-limit 1200] [--out DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from robot.scenario.explore import run_exploration
from robot.scenario.runner import run_trial
from robot.scenario.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "maps" / "scenarios"
FLOORS = {
    # floor: (the scenario whose start and world the exploration uses, the scenarios run on the map built)
    "institute_floor": ("thesis_6_2_1_1_basic_movement", ["thesis_6_2_1_1_basic_movement",
                                                          "thesis_6_2_1_2_door_challenge",
                                                          "thesis_6_2_1_3_door_other_side",
                                                          "thesis_6_2_1_4_door_obstacles"]),
    "service_station": ("station_bay_docking", ["station_bay_docking"]),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--floor", choices=sorted(FLOORS), action="append", help="default: both")
    ap.add_argument("--backend", choices=("can", "direct"), default="can")
    ap.add_argument("--time-limit", type=float, default=1200.0, help="robot time per exploration, s")
    ap.add_argument("--out", help="keep the maps built here (default: a temporary directory)")
    ap.add_argument("--no-runs", action="store_true", help="explore only, no scenario runs on the maps")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-explore-"))
    rows = []
    for floor in args.floor or sorted(FLOORS):
        explore_name, run_names = FLOORS[floor]
        for seed in args.seeds:
            rec = run_exploration(load_scenario(SCENARIOS / f"{explore_name}.yaml"),
                                  time_limit_s=args.time_limit, seed=seed, backend=args.backend,
                                  out_dir=out / f"{floor}_s{seed}")
            r = rec.result
            runs = []
            if r.map_yaml and not args.no_runs:
                for name in run_names:
                    sc = load_scenario(SCENARIOS / f"{name}.yaml")
                    t = run_trial(sc, seed=seed, robot_map=r.map_yaml).result
                    runs.append({"scenario": name, "outcome": t.outcome,
                                 "error_cm": round(100 * t.final_error_xy_m, 1), "reason": t.reason})
            row = {"floor": floor, **r.to_json(), "runs_on_built_map": runs}
            rows.append(row)
            ok = sum(x["outcome"] == "succeeded" for x in runs)
            print(f"{floor} seed {seed}: {r.outcome}, coverage {r.coverage * 100:.1f} % "
                  f"({r.coverage_in_frame * 100:.1f} in frame), occupied F1 {r.occupied_f1:.3f} "
                  f"({r.occupied_f1_in_frame:.3f}), ATE "
                  f"{r.ate_rmse_m * 100:.1f} cm ({r.ate_in_frame_m * 100:.1f}), {r.collisions} collisions, "
                  f"{r.duration_s:.0f} s robot time, {r.wall_time_s:.0f} s wall; on the built map "
                  f"{ok}/{len(runs)} succeeded "
                  + " ".join(f"[{x['scenario']}: {x['outcome']} {x['error_cm']} cm]" for x in runs),
                  flush=True)
    for floor in args.floor or sorted(FLOORS):
        fr = [r for r in rows if r["floor"] == floor]
        if len(fr) > 1:
            print(f"{floor}: median coverage {statistics.median(r['coverage'] for r in fr) * 100:.1f} %, "
                  f"occupied F1 {statistics.median(r['occupied_f1'] for r in fr):.3f}, ATE "
                  f"{statistics.median(r['ate_rmse_m'] for r in fr) * 100:.1f} cm, collisions "
                  f"{sum(r['collisions'] for r in fr)}, duration "
                  f"{statistics.median(r['duration_s'] for r in fr):.0f} s")
    if args.json:
        print(json.dumps({"maps": str(out), "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
