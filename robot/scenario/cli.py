"""``forklift sim run SCENARIO.yaml ...`` (one scenario, N trials), ``forklift sim explore SCENARIO.yaml``
(exploration from scratch) and ``forklift eval ...`` (the suite)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from robot.scenario.scenario import load_scenario


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def main_run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="forklift sim run",
                                 description="Run a scenario headless and fast against ground truth.")
    ap.add_argument("scenario", help="scenario YAML file")
    ap.add_argument("--planner", help="global planner (navfn | lattice); default: the scenario's or lattice")
    ap.add_argument("--controller", help="local controller (dwa | rpp | ...); default: the scenario's or rpp")
    ap.add_argument("--sensor", choices=("laser", "depth"), help="override the scenario's sensor")
    ap.add_argument("--trials", type=_positive_int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="seed of the first trial; trial k uses seed + k")
    ap.add_argument("--json", action="store_true", help="print one JSON object per trial")
    ap.add_argument("--plot", metavar="DIR", help="write a picture per trial into DIR")
    ap.add_argument("--record", metavar="FILE.mcap|DIR",
                    help="record each trial as MCAP (Foxglove): FILE.mcap for one trial (FILE_<name>.mcap "
                         "beside it for several), or a directory")
    ap.add_argument("--robot-map", metavar="MAP.yaml",
                    help="give the robot this map (e.g. one `forklift sim explore --save-map` built) "
                         "instead of the scenario's; the world, start and goals stay the scenario's")
    args = ap.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        if args.robot_map:
            from robot.mapfile import load_map

            load_map(args.robot_map)  # a bad map fails before any trial, naming the problem
        if args.record:
            from robot.recording.mcap_log import recording_path

            recording_path(args.record, "check", args.trials > 1)  # a bad target fails before any trial
        from robot.scenario.runner import run_trial

        ok = 0
        for k in range(args.trials):
            record = None
            if args.record:
                record = recording_path(args.record, f"{scenario.name}_s{args.seed + k}", args.trials > 1)
            rec = run_trial(scenario, planner=args.planner, controller=args.controller, sensor=args.sensor,
                            seed=args.seed + k, record=record, robot_map=args.robot_map)
            r = rec.result
            ok += r.outcome == "succeeded"
            if args.plot:
                from robot.scenario.plots import plot_trial

                name = f"{r.scenario}_{r.sensor}_{r.planner}_{r.controller}_s{r.seed}.png"
                plot_trial(rec, Path(args.plot) / name)
            if args.json:
                print(json.dumps(r.to_json()), flush=True)
            else:
                print(f"{r.scenario} seed {r.seed}: {r.outcome:<16} error {r.final_error_xy_m * 100:5.1f} cm "
                      f"{math.degrees(r.final_error_yaw_rad):5.2f} deg, localization RMSE "
                      f"{r.localization_rmse_m * 100:4.1f} cm, {r.duration_s:5.1f} s simulated "
                      f"({r.wall_time_s:4.1f} s wall), path {r.path_length_m:4.1f} m, {r.reversals} reversals"
                      + (f" [{r.reason}]" if r.reason else "")
                      + (f"; recorded to {record}" if record else ""), flush=True)
        if not args.json:
            print(f"{ok}/{args.trials} succeeded")
    except ValueError as exc:
        print(f"forklift sim run: {exc}", file=sys.stderr)
        return 2
    return 0


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def main_explore(argv: list[str]) -> int:
    from robot.scenario.explore import DEFAULT_TIME_LIMIT_S

    ap = argparse.ArgumentParser(prog="forklift sim explore",
                                 description="Explore a scenario's true world from its start, knowing "
                                             "nothing, and judge the map built against the truth.")
    ap.add_argument("scenario", help="scenario YAML file (its map and obstacles are the world, its start "
                                     "the start; its goals are not used)")
    ap.add_argument("--time-limit", type=_positive_float, default=DEFAULT_TIME_LIMIT_S, metavar="S",
                    help=f"robot time to explore at most, s (default {DEFAULT_TIME_LIMIT_S:g})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", choices=("can", "direct"), default="can",
                    help="drives: CANopen on the virtual bus (default) or the direct model")
    ap.add_argument("--planner", help="global planner (default: the scenario's or lattice)")
    ap.add_argument("--controller", help="local controller (default: the scenario's or rpp)")
    ap.add_argument("--save-map", metavar="DIR", help="keep the map built in DIR (map.yaml, map.pgm, "
                                                      "map.stations.yaml, trajectory.tsv)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--plot", metavar="DIR", help="write a picture (true world, built map, path) into DIR")
    args = ap.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        if args.save_map and Path(args.save_map).exists() and not Path(args.save_map).is_dir():
            raise ValueError(f"--save-map {args.save_map} exists and is not a directory")
        from robot.scenario.explore import plot_exploration, run_exploration

        rec = run_exploration(scenario, time_limit_s=args.time_limit, seed=args.seed, backend=args.backend,
                              planner=args.planner, controller=args.controller, out_dir=args.save_map)
    except ValueError as exc:
        print(f"forklift sim explore: {exc}", file=sys.stderr)
        return 2
    r = rec.result
    if args.plot:
        plot_exploration(rec, Path(args.plot) / f"explore_{r.scenario}_s{r.seed}.png")
    if args.json:
        print(json.dumps(r.to_json()), flush=True)
    else:
        print(f"{r.scenario} seed {r.seed}: {r.outcome} ({r.reason}); coverage {r.coverage * 100:.1f} %, "
              f"occupied F1 {r.occupied_f1:.3f}, ATE {r.ate_rmse_m * 100:.1f} cm, {r.collisions} collisions, "
              f"{r.duration_s:.0f} s robot time ({r.wall_time_s:.0f} s wall), {r.goals} goals "
              f"({r.goals_failed} given up), path {r.path_length_m:.1f} m"
              + (f"; map in {r.map_yaml}" if r.map_yaml else ""), flush=True)
    return 0 if r.outcome in ("complete", "time_limit") else 1


def main_eval(argv: list[str]) -> int:
    from robot.scenario import eval as ev

    ap = argparse.ArgumentParser(prog="forklift eval",
                                 description="Run the thesis' experiment suite for every planner x "
                                             "controller x sensor and write the tables (and "
                                             "docs/evaluation.md).")
    ap.add_argument("--trials", type=_positive_int, default=10, help="trials per configuration (default 10)")
    ap.add_argument("--out", default="eval-results", help="directory for results.json, results.md, images")
    ap.add_argument("--jobs", type=_positive_int, default=max(1, (os.cpu_count() or 1)),
                    help="worker processes (default: CPU count)")
    ap.add_argument("--dask", metavar="ADDRESS",
                    help="run the trials on the Dask cluster of the scheduler at ADDRESS (tcp://host:port); "
                         "every worker needs the same forklift-station installed (checked)")
    ap.add_argument("--suite", default=str(ev.DEFAULT_SUITE), help="scenario directory or file")
    ap.add_argument("--scenario", action="append", default=[], help="only this scenario (name or file stem)")
    ap.add_argument("--planners", default=",".join(ev.PLANNERS))
    ap.add_argument("--controllers", default=None, help="comma separated (default: every registered one)")
    ap.add_argument("--sensors", default=",".join(ev.SENSORS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--doc", default=str(ev.DEFAULT_DOC),
                    help="the generated report (default docs/evaluation.md); 'none' to skip")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--merge", nargs="+", metavar="DIR",
                    help="run nothing: combine the results.json of earlier runs (e.g. --seed 0 and --seed 5) "
                         "into --out and --doc")
    args = ap.parse_args(argv)
    split = [s.strip() for s in args.planners.split(",") if s.strip()]
    controllers = [s.strip() for s in args.controllers.split(",")] if args.controllers else None
    sensors = [s.strip() for s in args.sensors.split(",") if s.strip()]
    doc = None if args.doc.lower() == "none" else Path(args.doc)
    command = "forklift eval " + " ".join(argv) if argv else "forklift eval"
    try:
        if args.merge:
            data = ev.merge_runs(args.merge, out_dir=Path(args.out), doc_path=doc, suite=args.suite,
                                 command=command.strip())
        else:
            data = ev.run_eval(trials=args.trials, out_dir=Path(args.out), n_jobs=args.jobs,
                               suite=args.suite,
                               planners=split, controllers=controllers, sensors=sensors, seed0=args.seed,
                               doc_path=doc, command=command.strip(), progress=not args.no_progress,
                               scenario_filter=args.scenario, dask=args.dask)
    except ValueError as exc:
        print(f"forklift eval: {exc}", file=sys.stderr)
        return 2
    for r in data["rows"]:
        print(f"{r['scenario']:<22} {r['sensor']:<5} {r['planner']:<7} {r['controller']:<5} "
              f"{r['positive']}/{r['trials']} ok, {r['collision']} collision, "
              f"{r['goal_not_reached']} not reached, "
              f"{r['timeout']} timeout")
    print(f"wall time {data['meta']['wall_time_s'] / 60:.1f} min; results in {args.out}"
          + (f"; report {doc}" if doc else ""))
    return 0
