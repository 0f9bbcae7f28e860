"""Benchmark: local controller time per 20 Hz cycle (median and p95) for each controller.

Each run drives a lattice-planned path in closed loop with the simulator (laser on, the layered
costmap updated from the scans, as in the robot), and times only ``controller.compute``. Runs:
the thesis turning manoeuvre (test room, 6.2.1.5), the bay 2 docking approach (service
station), and a 6 m drive through the hall. Prints per-run medians, the median of those, and
the p95 over all cycles (aim: under 10 ms per cycle), both as wall time and as the thread's CPU
time (``time.thread_time``): on a machine shared with other jobs the wall figure includes time
the scheduler gave to others, the CPU figure is what the controller itself costs.

    python3 benchmarks/bench_controllers.py [--controllers rpp,dwa,mppi] [--repeat 2]

With ``--navigate`` it runs the whole navigator (lattice planner, costmap from the laser,
controller, recoveries) on the scenario files in ``maps/scenarios`` instead, fed the TRUE pose
(no AMCL), and prints success, TRUE final errors (goal tolerance 5 cm / 2 deg), replans and
collisions per scenario and controller:

    python3 benchmarks/bench_controllers.py --navigate [--controllers rpp,dwa,mppi]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path as FsPath

import numpy as np

from robot.geometry import Pose2D
from robot.kinematics import wheel_to_twist
from robot.mapfile import load_map
from robot.nav.controllers import available_controllers, make_controller
from robot.nav.costmap import Costmap
from robot.nav.planners import make_planner
from robot.runtime.clock import SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, Circle, World, make_hall_grid

MAPS = FsPath(__file__).resolve().parents[1] / "maps"


def scenarios() -> list[tuple[str, object, Pose2D, Pose2D, bool]]:
    room = load_map(MAPS / "test_room.yaml")
    station = load_map(MAPS / "service_station.yaml")
    hall = make_hall_grid(0.05)
    return [
        ("turning_manoeuvre", room, Pose2D(-0.1, -1.35, math.pi), Pose2D(2.9, 1.2, math.pi / 2), False),
        ("bay_2_docking", station, station.station("bay_2"), station.station("bay_2_dock"), True),
        ("hall_6m", hall, Pose2D(0.0, 0.0, 0.0), Pose2D(6.0, 1.0, 0.0), False),
    ]


def one_run(name: str, world_map, start: Pose2D, goal: Pose2D, docking: bool, path, t_max: float = 60.0):
    grid = getattr(world_map, "grid", world_map)
    sim = ForkliftSimulator(World(grid), start_pose=start, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    drv = sim.make_direct_drivetrain(clock=clock)
    costmap = Costmap(grid, getattr(world_map, "zones", None))
    ctrl = make_controller(name)
    ctrl.set_path(path, docking=docking)
    times, cpu = [], []
    last_stamp = None
    done = False
    while clock.now() < t_max:
        scan = sim.latest_scan("laser")
        pose = sim.ground_truth()
        if scan is not None and scan.stamp != last_stamp:
            last_stamp = scan.stamp
            costmap.update_from_scan(scan, pose.compose(scan.sensor_pose), clock.now())
        fb = drv.feedback()
        v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad)
        t0, c0 = time.perf_counter(), time.thread_time()
        out = ctrl.compute(pose, v, w, fb.steering_angle_rad, costmap, clock.now())
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        if out.at_goal:
            done = True
            break
        drv.command(out.wheel_speed, out.steering_rad)
        clock.sleep(0.05)
    p = sim.ground_truth()
    return np.array(times), np.array(cpu), done, p.distance_to(goal), sim.ever_collided


NAV_SCENARIOS = (
    "thesis_6_2_1_2_door_challenge", "thesis_6_2_1_3_door_other_side", "thesis_6_2_1_4_door_obstacles",
    "thesis_6_2_1_5_turning_manoeuvre", "station_bay_docking", "thesis_6_2_2_2_tracked_room_obstacle",
)


def navigate(names: list[str]) -> int:
    import yaml

    from robot.geometry import wrap_angle
    from robot.nav.navigator import Navigator, NavigatorConfig

    print(f"{'scenario':<38} {'ctrl':<5} goals (state: TRUE xy error / yaw error)  replans  collided  sim s")
    for sc_name in NAV_SCENARIOS:
        sc_path = MAPS / "scenarios" / f"{sc_name}.yaml"
        sc = yaml.safe_load(sc_path.read_text())
        bundle = load_map((sc_path.parent / sc["map"]).resolve())

        def pose(d: dict, bundle=bundle) -> Pose2D:
            return bundle.station(d["station"]) if "station" in d else Pose2D(d["x"], d["y"], d["yaw"])

        obstacles = [Box(o["x"], o["y"], o.get("yaw", 0.0), o["length"], o["width"]) if o["type"] == "box"
                     else Circle(o["x"], o["y"], o["radius"]) for o in sc.get("obstacles", [])]
        for name in names:
            sim = ForkliftSimulator(World(bundle.grid, obstacles), start_pose=pose(sc["start"]), depth=False)
            clock = SteppedClock(0.005)
            sim.attach(clock)
            drv = sim.make_direct_drivetrain(clock=clock)
            nav = Navigator(sim.params, bundle, "lattice", name, NavigatorConfig(synchronous=True))
            results = []
            for g in sc["goals"]:
                goal = pose(g)
                nav.set_goal(goal, docking=bool(g.get("docking", False)))
                t_end = clock.now() + 150.0
                while clock.now() < t_end:
                    fb = drv.feedback()
                    v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad)
                    out = nav.update(clock.now(), sim.ground_truth(), v, w, fb.steering_angle_rad,
                                     sim.latest_scan("laser"))
                    if out.state in ("succeeded", "aborted", "canceled"):
                        break
                    drv.command(out.wheel_speed, out.steering_rad)
                    clock.sleep(0.05)
                p = sim.ground_truth()
                results.append(f"{nav.state}: {p.distance_to(goal) * 100:.1f} cm / "
                               f"{math.degrees(abs(wrap_angle(p.yaw - goal.yaw))):.2f} deg")
                if nav.state != "succeeded":
                    results[-1] += f" ({nav.reason})"
                    break
            print(f"{sc_name:<38} {name:<5} {'; '.join(results)}  {nav.replans:>3}  {sim.ever_collided!s:>8}"
                  f"  {clock.now():5.0f}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default=",".join(available_controllers()))
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--navigate", action="store_true", help="run the navigator on the scenario files")
    args = ap.parse_args(argv)
    names = [n for n in args.controllers.split(",") if n]
    if args.navigate:
        return navigate(names)
    planner = make_planner("lattice")
    cases = []
    for label, world_map, start, goal, docking in scenarios():
        grid = getattr(world_map, "grid", world_map)
        res = planner.plan(start, goal, grid, time_budget_s=10.0, docking=docking)
        if res.path is None:
            print(f"{label}: no plan ({res.reason}), skipped")
            continue
        cases.append((label, world_map, start, goal, docking, res.path))
    # warm-up (numba compilation) outside the figures
    for name in names:
        ctrl = make_controller(name)
        ctrl.set_path(cases[0][5])
        ctrl.compute(cases[0][2], 0.0, 0.0, 0.0, Costmap(getattr(cases[0][1], "grid", cases[0][1])), 0.0)
    print(f"{'ctrl':<6} {'scenario':<18} {'cycles':>6} {'median ms':>9} {'p95 ms':>7} {'cpu med':>7} "
          f"{'cpu p95':>7}  result")
    summary = {}
    for name in names:
        medians, all_t, cmed, all_c = [], [], [], []
        for label, world_map, start, goal, docking, path in cases:
            for _ in range(args.repeat):
                t, c, done, err, hit = one_run(name, world_map, start, goal, docking, path)
                medians.append(float(np.median(t)))
                cmed.append(float(np.median(c)))
                all_t.append(t)
                all_c.append(c)
                res = f"{'reached' if done else 'NOT reached'} err={err * 100:.1f} cm"
                res += " COLLISION" if hit else ""
                print(f"{name:<6} {label:<18} {len(t):>6} {np.median(t) * 1e3:>9.2f} "
                      f"{np.percentile(t, 95) * 1e3:>7.2f} {np.median(c) * 1e3:>7.2f} "
                      f"{np.percentile(c, 95) * 1e3:>7.2f}  {res}")
        summary[name] = (statistics.median(medians), float(np.percentile(np.concatenate(all_t), 95)),
                         statistics.median(cmed), float(np.percentile(np.concatenate(all_c), 95)))
    print("\nper-cycle time (median of run medians, p95 over all cycles; aim < 10 ms at 20 Hz):")
    for name, (med, p95, cm, cp95) in summary.items():
        print(f"  {name:<6} wall median {med * 1e3:6.2f} ms  p95 {p95 * 1e3:6.2f} ms   "
              f"cpu median {cm * 1e3:6.2f} ms  p95 {cp95 * 1e3:6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
