"""Benchmark: lattice planning time on the maps in maps/, side by side with OMPL's RRTConnect.

Same problems (station pairs on each map), same world (the costmap's lethal cells: walls and
keep-out zones) and the same footprint check (FootprintChecker over the real footprint) for both:
OMPL plans in a ReedsSheppStateSpace (turning radius = the lattice's analytic radius, 1.0 m) with
the checker as its state validity checker, motions checked every half cell of path length.
RRTConnect stops at its first solution; its time includes OMPL's path simplification only in the
"+simplify" column. Cusps are counted from the driving direction along the (interpolated) path.
Lattice: time per plan (median of --runs) with the per-map preprocessing done once beforehand
(reported separately, as a navigator does when the costmap changes). Wall time and process CPU
time are both printed: on a shared machine the CPU time is what the plan costs an idle core.

    python3 benchmarks/bench_planners.py [--runs 5] [--ompl-runs 3] [--ompl-time 2.0] [--maps a,b]

Aims (issue 7): median under 20 ms on the thesis and station maps, under 150 ms across the warehouse.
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

PROBLEMS: dict[str, list[tuple[str | Pose2D, str | Pose2D, bool]]] = {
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
    "warehouse": [
        ("start", "goal_far", False),
        ("aisle_0_south", "aisle_4_north", False),
        ("start", "cross_middle", False),
        ("dock_out", "aisle_2_north", False),
        ("narrow_south", "narrow_north", False),
    ],
}


def _pose(bundle, p: str | Pose2D) -> Pose2D:
    return p if isinstance(p, Pose2D) else bundle.station(p)


def _cusps(poses: np.ndarray) -> int:
    d = np.diff(poses[:, :2], axis=0)
    fwd = d[:, 0] * np.cos(poses[:-1, 2]) + d[:, 1] * np.sin(poses[:-1, 2])
    s = np.sign(fwd[np.abs(fwd) > 1e-6])
    return int(np.count_nonzero(np.diff(s) != 0))


def ompl_plan(checker: FootprintChecker, start: Pose2D, goal: Pose2D, radius: float, time_limit: float,
              seed: int) -> dict:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(seed) if hasattr(ou, "RNG") and hasattr(ou.RNG, "setSeed") else None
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

    def valid(state) -> bool:
        gx, gy, gyaw = checker.to_grid_frame(state.getX(), state.getY(), state.getYaw())
        return not pose_collides(ka[0], ka[1], gx, gy, gyaw, *ka[2:])

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    extent = space.getMaximumExtent()
    si.setStateValidityCheckingResolution(0.5 * checker.resolution / extent)
    st = space.allocState()
    st.setX(start.x), st.setY(start.y), st.setYaw(start.yaw)
    gl = space.allocState()
    gl.setX(goal.x), gl.setY(goal.y), gl.setYaw(goal.yaw)
    ss.setStartAndGoalStates(st, gl)
    ss.setPlanner(og.RRTConnect(si))
    t0 = time.perf_counter()
    c0 = time.process_time()
    ss.solve(time_limit)
    t_plan = time.perf_counter() - t0
    ok = bool(ss.haveExactSolutionPath())
    out = {"ok": ok, "time": t_plan, "cpu": time.process_time() - c0}
    if ok:
        t1 = time.perf_counter()
        ss.simplifySolution(1.0)
        out["time_simplified"] = t_plan + time.perf_counter() - t1
        path = ss.getSolutionPath()
        out["length"] = float(path.length())
        path.interpolate(max(2, int(path.length() / 0.02)))
        states = path.getStates()
        poses = np.array([[q.getX(), q.getY(), q.getYaw()] for q in states])
        out["cusps"] = _cusps(poses)
        out["collides"] = bool(checker.collides_many(poses).any())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="lattice plans per problem (median)")
    ap.add_argument("--ompl-runs", type=int, default=3, help="RRTConnect runs per problem (seeds)")
    ap.add_argument("--ompl-time", type=float, default=2.0, help="RRTConnect time limit per run, s")
    ap.add_argument("--maps", default=",".join(PROBLEMS))
    ap.add_argument("--no-ompl", action="store_true")
    args = ap.parse_args(argv)
    lattice = make_planner("lattice")
    summary = [f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"]
    for name in args.maps.split(","):
        bundle = load_map(MAPS / f"{name}.yaml")
        cm = Costmap.from_bundle(bundle)
        t0 = time.perf_counter()
        prep = lattice.prepare(cm)
        t_prep = time.perf_counter() - t0
        checker = FootprintChecker(cm.lethal_mask(), cm.resolution, cm.origin)
        print(f"\n== {name}: {cm.width}x{cm.height} cells at {cm.resolution} m; per-map preparation "
              f"{t_prep * 1e3:.0f} ms (once per costmap change)")
        print(f"{'problem':34s} {'lattice ms':>11s} {'cpu':>6s} {'max':>6s} {'len m':>6s} {'cusps':>5s} | "
              f"{'RRTC ms':>8s} {'+simpl':>7s} {'len m':>6s} {'cusps':>5s} {'succ':>5s} {'ratio':>6s}")
        lat_times = []
        lat_cpu = []
        omp_times = []
        omp_cpu = []
        cpu_ratios = []
        ratios = []
        omp_solved = 0
        for a, b, dock in PROBLEMS[name]:
            s, g = _pose(bundle, a), _pose(bundle, b)
            label = f"{a if isinstance(a, str) else 'turn_start'}->{b if isinstance(b, str) else 'turn_goal'}"
            times, cpus, res = [], [], None
            for _ in range(args.runs):
                t = time.perf_counter()
                c = time.process_time()
                res = lattice.plan(s, g, cm, time_budget_s=5.0, docking=dock)
                times.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
            med = statistics.median(times)
            cpu = statistics.median(cpus)
            lat = f"{med * 1e3:11.1f} {cpu * 1e3:6.1f} {max(times) * 1e3:6.1f}"
            if res.ok:
                lat_times.append(med)
                lat_cpu.append(cpu)
                lat += f" {res.path.length_m:6.2f} {res.path.cusps:5d}"
                assert not checker.collides_many(res.path.poses).any(), "lattice path collides"
            else:
                lat += f" {res.reason:>12s}"
            omp = ""
            if not args.no_ompl:
                runs = [ompl_plan(checker, s, g, lattice.config.rs_radius_m, args.ompl_time, seed)
                        for seed in range(1, args.ompl_runs + 1)]
                good = [r for r in runs if r["ok"]]
                if good:
                    tm = statistics.median(r["time"] for r in good)
                    omp_times.append(tm)
                    omp_solved += 1
                    ocpu = statistics.median(r["cpu"] for r in good)
                    omp_cpu.append(ocpu)
                    if res.ok:
                        ratios.append(tm / med)
                        cpu_ratios.append(ocpu / max(cpu, 1e-6))
                    tsim = statistics.median(r["time_simplified"] for r in good)
                    omp = (f"{tm * 1e3:8.1f} {tsim * 1e3:7.1f} "
                           f"{statistics.median(r['length'] for r in good):6.2f} "
                           f"{statistics.median(r['cusps'] for r in good):5.0f} {len(good)}/{len(runs):<3d}"
                           f" {tm / med if res.ok else float('nan'):6.1f}x")
                else:
                    omp = f"{'-':>8s} {'-':>7s} {'-':>6s} {'-':>5s} 0/{len(runs):<3d}"
            print(f"{label:34s} {lat} | {omp}")
        summary.append(f"load average after {name}: {os.getloadavg()[0]:.1f}")
        if lat_times:
            line = (f"{name}: lattice median {statistics.median(lat_times) * 1e3:.1f} ms wall "
                    f"({statistics.median(lat_cpu) * 1e3:.1f} ms CPU), max {max(lat_times) * 1e3:.1f} ms "
                    f"wall ({max(lat_cpu) * 1e3:.1f} ms CPU) over {len(lat_times)}/{len(PROBLEMS[name])} "
                    "solved")
            if not args.no_ompl:
                line += f"; RRTConnect solved {omp_solved}/{len(PROBLEMS[name])}"
            if omp_times:
                line += f", median {statistics.median(omp_times) * 1e3:.1f} ms"
            if ratios:
                line += (f"; RRTConnect time / lattice time on problems both solve: median "
                         f"{statistics.median(ratios):.2f}x wall (min {min(ratios):.2f}, "
                         f"max {max(ratios):.2f}), {statistics.median(cpu_ratios):.2f}x CPU")
            summary.append(line)
        del prep
    print("\n" + "\n".join(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
