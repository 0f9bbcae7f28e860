"""``forklift sim square|straight``: the thesis' odometry experiments on the simulated forklift.

Runs on a stepped clock with the direct drive-train backend, so a square takes a second or two.
"""

from __future__ import annotations

import argparse
import json
import sys

from robot.geometry import Pose2D
from robot.sim.experiments import run_square, run_straight
from robot.sim.world import World


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forklift sim", description=__doc__)
    sub = p.add_subparsers(dest="experiment", required=True)
    sq = sub.add_parser("square", help="UMBmark square path driven by odometry (tables 6.1, 6.2)")
    sq.add_argument("--side", type=float, default=4.0, help="side length (m), default 4")
    sq.add_argument("--laps", type=int, default=1, help="laps of the square, default 1")
    sq.add_argument("--cw", action="store_true", help="drive clockwise (default counter-clockwise)")
    sq.add_argument("--repeat", type=int, default=1,
                    help="repeat with seeds seed, seed+1, ... and print a table like the thesis' 6.1/6.2")
    st = sub.add_parser("straight", help="drive straight by odometry, compare with the true distance")
    st.add_argument("--distance", type=float, default=5.0, help="distance (m), default 5")
    for sp in (sq, st):
        sp.add_argument("--wheel-radius", type=float, default=None,
                        help="wheel radius the robot side is configured with (m); the true one is 0.0625")
        sp.add_argument("--steer-offset-deg", type=float, default=0.0,
                        help="steering zero error left by homing (deg)")
        sp.add_argument("--seed", type=int, default=0, help="random seed of the simulated world")
        sp.add_argument("--ideal", action="store_true", help="no wheel slip or floor noise")
        sp.add_argument("--json", action="store_true", help="print one JSON object")
        sp.add_argument("--map", default=None, help="ROS map YAML to drive in instead of the built-in hall")
        sp.add_argument("--start", default="start", help="station of --map to start from (default: start)")
    return p


def _print_square(r: dict) -> None:
    print(f"square {r['side_m']} m x {r['laps']} lap(s) {r['direction']}, wheel radius configured "
          f"{r['configured_wheel_radius_m']} m (true {r['true_wheel_radius_m']} m), steering offset "
          f"{r['steer_offset_deg']} deg")
    print(f"{'':14}{'x [m]':>10}{'y [m]':>10}{'yaw [rad]':>12}")
    o, t = r["odometry_pose"], r["true_pose"]
    print(f"{'odometry':14}{o['x']:>10.3f}{o['y']:>10.3f}{o['yaw']:>12.3f}")
    print(f"{'ground truth':14}{t['x']:>10.3f}{t['y']:>10.3f}{t['yaw']:>12.3f}")
    print(f"{'deviation':14}{r['deviation_x_m']:>+10.3f}{r['deviation_y_m']:>+10.3f}"
          f"{r['deviation_yaw_rad']:>+12.3f}")
    print(f"simulated {r['sim_time_s']:.1f} s in {r['wall_time_s']:.2f} s; collided: {r['collided']}")


def _print_straight(r: dict) -> None:
    laser = r["laser_distance_m"]
    print(f"straight {r['distance_m']} m, wheel radius configured {r['configured_wheel_radius_m']} m "
          f"(true {r['true_wheel_radius_m']} m)")
    print(f"odometry distance {r['odometry_distance_m']:.4f} m, true distance {r['true_distance_m']:.4f} m, "
          f"laser {'n/a' if laser is None else f'{laser:.4f} m'}; odometry error "
          f"{100 * r['relative_error']:+.2f} %")
    print(f"simulated {r['sim_time_s']:.1f} s in {r['wall_time_s']:.2f} s; collided: {r['collided']}")


def _print_table(rows: list[dict]) -> None:
    print(f"{'Test':>4}  {'Deviation x [m]':>16}{'Deviation y [m]':>16}{'Deviation phi [rad]':>20}")
    for i, r in enumerate(rows, 1):
        dx, dy, dyaw = r["deviation_x_m"], r["deviation_y_m"], r["deviation_yaw_rad"]
        print(f"{i:>3}.  {dx:>+16.3f}{dy:>+16.3f}{dyaw:>+20.3f}")


def _world(args: argparse.Namespace) -> tuple[World | None, Pose2D | None]:
    """The true world and start pose from ``--map``/``--start``, or (None, None) for the built-in hall."""
    if args.map is None:
        return None, None
    from robot.mapfile import load_map

    try:
        bundle = load_map(args.map)
        return World(bundle.grid), bundle.station(args.start)
    except (OSError, KeyError) as exc:
        raise ValueError(str(exc).strip("'\"")) from exc


def _repeat_square(args: argparse.Namespace) -> dict:
    if not 1 <= args.repeat <= 20:
        raise ValueError(f"--repeat must be 1 to 20, got {args.repeat}")
    world, start = _world(args)
    rows = [run_square(args.side, args.laps, args.wheel_radius, args.steer_offset_deg, args.seed + k,
                       clockwise=args.cw, ideal=args.ideal, world=world, start=start)
            for k in range(args.repeat)]
    if len(rows) == 1:
        return rows[0]
    keys = ("deviation_x_m", "deviation_y_m", "deviation_yaw_rad")
    summary = {k: v for k, v in rows[0].items() if k not in (*keys, "odometry_pose", "true_pose", "seed")}
    summary.update({k: sum(r[k] for r in rows) / len(rows) for k in keys})  # means over the runs
    summary["runs"] = rows
    return summary


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.experiment == "square":
            result = _repeat_square(args)
        else:
            world, start = _world(args)
            result = run_straight(args.distance, args.wheel_radius, args.steer_offset_deg, args.seed,
                                  ideal=args.ideal, world=world, start=start)
    except ValueError as exc:
        print(f"forklift sim {args.experiment}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, allow_nan=False))
    elif args.experiment == "square" and "runs" in result:
        print(f"square {args.side} m x {args.laps} lap(s), wheel radius configured "
              f"{result['configured_wheel_radius_m']} m (true {result['true_wheel_radius_m']} m), "
              f"steering offset {args.steer_offset_deg} deg, "
              f"seeds {args.seed}..{args.seed + args.repeat - 1}")
        _print_table(result["runs"])
    elif args.experiment == "square":
        _print_square(result)
    else:
        _print_straight(result)
    return 0
