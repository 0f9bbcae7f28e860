"""Benchmark: the lattice planner against OMPL's RRTConnect and BIT*, cold and warm, on any map.

Same problems, same world (the costmap's lethal cells: walls and keep-out zones) and the same
footprint check for every planner: OMPL plans in a ReedsSheppStateSpace at turning radius 0.6
and 0.3 m (--radii) with ``pose_collides`` (the numba kernel the lattice uses) as its state
validity checker, motions checked at steps of path length that move no footprint point more than
half a cell. OMPL stops at its first exact solution or when its CPU budget (--ompl-cpu, process
time, not wall time, checked every 20 ms of wall time) is spent; its path is then simplified (not
timed) for length and cusps.
Cusps are counted from the driving direction along the (interpolated) path.

Lattice: "cold" is the first plan of a problem (the per-goal heuristic cache cleared before each
of --runs cold plans), "warm" the median of --warm repeats of the same query (cache hits, as when
a navigator re-plans to the same goal). The per-map preparation (distance field, masks) is done
once per map and reported separately. OMPL keeps nothing between queries: every run is cold, one
run per seed (--ompl-runs). All times are process CPU time (what a plan costs an idle core); the
load average is printed since wall time on a shared machine says little.

    python3 benchmarks/bench_planners.py [--maps a,b] [--runs 3] [--warm 5] [--ompl-runs 3]
        [--ompl-cpu 2.0] [--radii 0.6,0.3] [--planners RRTConnect,BITstar] [--no-ompl]
    python3 benchmarks/bench_planners.py --map site.yaml --start 1.0,2.0,0 --goal 8.5,3.2,1.57 [--docking]

``--start``/``--goal`` take ``x,y,yaw`` in map coordinates (metres, radians) or a station name
from the map's side file.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

# run from anywhere: this checkout's packages, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.nav.collision import FootprintChecker, pose_collides
from robot.nav.costmap import Costmap
from robot.nav.planners import make_planner

MAPS = Path(__file__).resolve().parents[1] / "maps"
TURNING = (Pose2D(-0.1, -1.35, math.pi), Pose2D(2.9, 1.2, math.pi / 2))  # scenario 6.2.1.5

Problem = tuple[str | Pose2D, str | Pose2D, bool]  # start, goal, docking

PROBLEMS: dict[str, list[Problem]] = {
    "institute_floor": [
        ("corridor_east", "corridor_west", False),
        ("corridor_west", "lab_goal", False),  # through the 90 cm door (6.2.1.2)
        ("lab_start", "corridor_east", False),  # the door from the other side (6.2.1.3)
        ("start", "room_a", False),
        ("start", "room_b", False),
        ("corridor_north", "lab_center", False),
    ],
    "test_room": [
        ("start", "room_turn", False),
        ("start", "room_goal", False),
        (TURNING[0], TURNING[1], False),
        ("room_west", "room_turn", False),
    ],
    "service_station": [
        ("start", "bay_1_dock", True),
        ("start", "bay_3_dock", True),
        ("start", "rack_1", True),
        ("start", "rack_4", True),
        ("start", "shelf_2", True),
        ("bay_2", "charger", True),
    ],
    "warehouse": [  # Nav2's warehouse, 1.7 M cells at 3 cm
        ("start", "goal_far", False),
        ("aisle_0_south", "aisle_4_north", False),
        ("start", "cross_middle", False),
        ("dock_out", "aisle_2_north", False),
        ("narrow_south", "narrow_north", False),
    ],
}


def _pose(bundle, p: str | Pose2D) -> Pose2D:
    return p if isinstance(p, Pose2D) else bundle.station(p)


def _label(p: str | Pose2D) -> str:
    return p if isinstance(p, str) else f"({p.x:g},{p.y:g},{p.yaw:.2f})"


def parse_pose_arg(text: str) -> str | Pose2D:
    """``x,y,yaw`` (map frame, metres and radians) as a Pose2D; anything else is a station name."""
    parts = text.split(",")
    if len(parts) == 3:
        try:
            x, y, yaw = (float(v) for v in parts)
        except ValueError:
            raise SystemExit(f"pose {text!r}: expected x,y,yaw as numbers") from None
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise SystemExit(f"pose {text!r}: not finite")
        return Pose2D(x, y, yaw)
    return text


def _cusps(poses: np.ndarray) -> int:
    d = np.diff(poses[:, :2], axis=0)
    fwd = d[:, 0] * np.cos(poses[:-1, 2]) + d[:, 1] * np.sin(poses[:-1, 2])
    s = np.sign(fwd[np.abs(fwd) > 1e-6])
    return int(np.count_nonzero(np.diff(s) != 0))


def ompl_plan(checker: FootprintChecker, start: Pose2D, goal: Pose2D, planner: str, radius: float,
              cpu_budget: float, seed: int) -> dict:
    """One OMPL query on a fresh SimpleSetup: first exact solution or the CPU budget spent."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(getattr(ou.LogLevel, os.environ.get("OMPL_LOG", "LOG_NONE")))
    if hasattr(ou, "RNG") and hasattr(ou.RNG, "setSeed"):
        ou.RNG.setSeed(seed)
    space = ob.ReedsSheppStateSpace(radius)
    h, w = checker.lethal.shape
    o = checker.origin
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float) * checker.resolution
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    wx = o.x + c * corners[:, 0] - s * corners[:, 1]
    wy = o.y + s * corners[:, 0] + c * corners[:, 1]
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, float(wx.min()))
    bounds.setHigh(0, float(wx.max()))
    bounds.setLow(1, float(wy.min()))
    bounds.setHigh(1, float(wy.max()))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ka = checker.kernel_args
    to_grid = checker.to_grid_frame

    def valid(state) -> bool:
        gx, gy, gyaw = to_grid(state.getX(), state.getY(), state.getYaw())
        return not pose_collides(ka[0], ka[1], gx, gy, gyaw, *ka[2:])

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    # along a Reeds-Shepp motion a footprint point moves at most (1 + r_c / R) times the path length
    step = 0.5 * checker.resolution / (1.0 + checker.circumscribed_m / radius)
    si.setStateValidityCheckingResolution(step / space.getMaximumExtent())
    st = space.allocState()
    st.setX(start.x), st.setY(start.y), st.setYaw(start.yaw)
    gl = space.allocState()
    gl.setX(goal.x), gl.setY(goal.y), gl.setYaw(goal.yaw)
    space.enforceBounds(st)  # yaw into SO(2)'s range: BIT* discards a goal at yaw 3.1415927 > pi
    space.enforceBounds(gl)
    ss.setStartAndGoalStates(st, gl)
    if planner == "BITstar":
        p = og.BITstar(si)
        p.setStopOnSolnImprovement(True)
    else:
        p = getattr(og, planner)(si)
    ss.setPlanner(p)
    ss.setup()
    # The CPU budget in short wall-time slices (each solve() call continues the planner's search):
    # a Python callable as termination condition can deadlock the bindings while a planner waits.
    c0 = time.process_time()
    exact = ob.exactSolnPlannerTerminationCondition(ss.getProblemDefinition())
    ok = False
    while not ok and time.process_time() - c0 < cpu_budget:
        ss.solve(ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(0.02), exact))
        ok = bool(ss.haveExactSolutionPath())
    cpu = time.process_time() - c0
    out = {"ok": ok, "cpu": cpu}
    if ok:
        ss.simplifySolution(0.5)
        path = ss.getSolutionPath()
        out["length"] = float(path.length())
        path.interpolate(max(2, int(path.length() / 0.02)))
        poses = np.array([[q.getX(), q.getY(), q.getYaw()] for q in path.getStates()])
        out["cusps"] = _cusps(poses)
        out["collides"] = bool(checker.collides_many(poses).any())
    return out


def lattice_runs(lattice, cm, s: Pose2D, g: Pose2D, dock: bool, cold_runs: int, warm_runs: int,
                 checker: FootprintChecker) -> dict:
    """Cold plans (heuristic cache cleared before each) and warm repeats of one query."""
    prep = lattice.prepare(cm)
    cold, cold_wall, res = [], [], None
    for _ in range(cold_runs):
        prep.heur_cache.clear()
        t, c = time.perf_counter(), time.process_time()
        res = lattice.plan(s, g, cm, time_budget_s=10.0, docking=dock)
        cold.append(time.process_time() - c)
        cold_wall.append(time.perf_counter() - t)
    warm = []
    for _ in range(warm_runs):
        c = time.process_time()
        lattice.plan(s, g, cm, time_budget_s=10.0, docking=dock)
        warm.append(time.process_time() - c)
    out = {"ok": bool(res.ok), "cold": cold, "cold_wall": cold_wall, "warm": warm,
           "reason": "" if res.ok else res.reason}
    if res.ok:
        out["length"] = res.path.length_m
        out["cusps"] = res.path.cusps
        out["collides"] = bool(checker.collides_many(res.path.poses).any())
    return out


def _row(problem: str, planner: str, radius: str, succ: str, cold: str, warm: str, cusps: str,
         length: str, note: str = "") -> str:
    return (f"{problem:40s} {planner:11s} {radius:>7s} {succ:>5s} {cold:>9s} {warm:>9s} {cusps:>5s} "
            f"{length:>7s} {note}").rstrip()


def run_map(name: str, bundle, problems: list[Problem], args, summary: list[str]) -> None:
    cm = Costmap.from_bundle(bundle)
    lattice = make_planner("lattice")
    c0 = time.process_time()
    lattice.prepare(cm)
    t_prep = time.process_time() - c0
    checker = FootprintChecker(cm.lethal_mask(), cm.resolution, cm.origin)
    checker.collides(cm.origin.x, cm.origin.y, 0.0)  # load the kernel for Python callers: not timed
    print(f"\n== {name}: {cm.width}x{cm.height} cells at {cm.resolution} m; per-map preparation "
          f"{t_prep * 1e3:.0f} ms CPU (once per costmap change)")
    print(_row("problem", "planner", "radius", "succ", "cold ms", "warm ms", "cusps", "len m"))
    ratios: dict[tuple[str, float], list[float]] = {}
    lat_cold, lat_warm, solved = [], [], 0
    for a, b, dock in problems:
        s, g = _pose(bundle, a), _pose(bundle, b)
        label = f"{_label(a)}->{_label(b)}"
        lat = lattice_runs(lattice, cm, s, g, dock, args.runs, args.warm, checker)
        cold_med = statistics.median(lat["cold"])
        if lat["ok"]:
            solved += 1
            lat_cold.append(cold_med)
            lat_warm.append(statistics.median(lat["warm"]) if lat["warm"] else float("nan"))
            print(_row(label, "lattice", "pivot", f"{args.runs}/{args.runs}", f"{cold_med * 1e3:.1f}",
                       f"{statistics.median(lat['warm']) * 1e3:.1f}" if lat["warm"] else "-",
                       str(lat["cusps"]), f"{lat['length']:.2f}",
                       "COLLIDES" if lat["collides"] else ""))
        else:
            print(_row(label, "lattice", "pivot", f"0/{args.runs}", f"{cold_med * 1e3:.1f}", "-", "-", "-",
                       lat["reason"]))
        if args.no_ompl:
            continue
        for planner in args.planners:
            for radius in args.radii:
                runs = [ompl_plan(checker, s, g, planner, radius, args.ompl_cpu, seed)
                        for seed in range(1, args.ompl_runs + 1)]
                good = [r for r in runs if r["ok"]]
                succ = f"{len(good)}/{len(runs)}"
                if not good:
                    print(_row("", planner, f"{radius:g}", succ, "-", "-", "-", "-",
                               f"(budget {args.ompl_cpu:g} s CPU)"))
                    continue
                cpu = statistics.median(r["cpu"] for r in good)
                if lat["ok"]:
                    ratios.setdefault((planner, radius), []).append(cpu / max(cold_med, 1e-6))
                print(_row("", planner, f"{radius:g}", succ, f"{cpu * 1e3:.1f}", "-",
                           f"{statistics.median(r['cusps'] for r in good):.0f}",
                           f"{statistics.median(r['length'] for r in good):.2f}",
                           "COLLIDES" if any(r["collides"] for r in good) else ""))
    line = f"{name}: lattice solved {solved}/{len(problems)}"
    if lat_cold:
        line += (f", cold median {statistics.median(lat_cold) * 1e3:.1f} ms CPU (max "
                 f"{max(lat_cold) * 1e3:.1f}), warm median {statistics.median(lat_warm) * 1e3:.1f} ms CPU")
    for (planner, radius), rs in ratios.items():
        line += (f"; {planner} R={radius:g} / lattice cold CPU: median {statistics.median(rs):.2f}x "
                 f"(min {min(rs):.2f}, max {max(rs):.2f}, {len(rs)} problems both solve)")
    summary.append(line)
    summary.append(f"load average after {name}: {os.getloadavg()[0]:.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", default=",".join(PROBLEMS), help="built-in problem sets, comma separated")
    ap.add_argument("--map", type=Path, help="any ROS map YAML (with --start and --goal)")
    ap.add_argument("--start", type=parse_pose_arg, help="x,y,yaw or a station name (with --map)")
    ap.add_argument("--goal", type=parse_pose_arg, help="x,y,yaw or a station name (with --map)")
    ap.add_argument("--docking", action="store_true", help="plan the goal as a docking (with --map)")
    ap.add_argument("--runs", type=int, default=3, help="lattice cold plans per problem (median)")
    ap.add_argument("--warm", type=int, default=5, help="lattice warm repeats per problem (median)")
    ap.add_argument("--ompl-runs", type=int, default=3, help="OMPL runs (seeds) per problem and planner")
    ap.add_argument("--ompl-cpu", type=float, default=2.0, help="OMPL CPU-time budget per run, s")
    ap.add_argument("--radii", default="0.6,0.3", help="OMPL Reeds-Shepp turning radii, m")
    ap.add_argument("--planners", default="RRTConnect,BITstar", help="OMPL planners")
    ap.add_argument("--no-ompl", action="store_true")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.warm < 0 or args.ompl_runs < 1 or args.ompl_cpu <= 0:
        ap.error("--runs and --ompl-runs must be >= 1, --warm >= 0, --ompl-cpu > 0")
    args.radii = [float(r) for r in args.radii.split(",")]
    if not all(r > 0 and math.isfinite(r) for r in args.radii):
        ap.error("--radii must be positive")
    args.planners = [p for p in args.planners.split(",") if p]
    if not args.no_ompl:
        try:
            from ompl import geometric as og
        except ImportError:
            ap.error("OMPL's Python bindings are not installed (pip install ompl), or pass --no-ompl")
        missing = [p for p in args.planners if not hasattr(og, p)]
        if missing:
            ap.error(f"planner(s) {missing} not in these OMPL bindings")
    if args.map is not None:
        if args.start is None or args.goal is None:
            ap.error("--map needs --start and --goal")
        jobs = [(args.map.stem, load_map(args.map), [(args.start, args.goal, args.docking)])]
    elif args.start is not None or args.goal is not None:
        ap.error("--start and --goal go with --map")
    else:
        names = args.maps.split(",")
        unknown = [n for n in names if n not in PROBLEMS]
        if unknown:
            ap.error(f"unknown map(s) {unknown}; built-in: {sorted(PROBLEMS)}")
        jobs = [(n, load_map(MAPS / f"{n}.yaml"), PROBLEMS[n]) for n in names]
    summary = [f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
               "times are process CPU ms; lattice radius 'pivot': arcs down to 0.86 m plus pivots"]
    t0 = time.perf_counter()
    for name, bundle, problems in jobs:
        run_map(name, bundle, problems, args, summary)
    summary.append(f"total wall time {time.perf_counter() - t0:.0f} s")
    print("\n" + "\n".join(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
