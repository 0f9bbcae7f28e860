"""Pick and place accuracy of the robot stack on the service station, judged by ground truth.

Per route and seed: the simulated forklift starts at the pick's approach pose with a pack at the
pick station's pack pose, docks forks first under it (``NavigateTo(docking=True)``, 1 cm and
0.5 deg), lifts to ``CARRY_HEIGHT_M`` (the load is sensed from the lift current: loaded mode),
backs out, carries the pack to the place station, docks, lowers and backs out. Reported: the true
distance and yaw of the placed pack from ``pack_pose_for_dock(place station)``, the true top speed
while loaded (over 0.5 s windows), collisions, robot time; median and max over the runs.

Run: ``python3 benchmarks/bench_pick_place.py [--seeds 1 2 3] [--backend direct|can]
[--dock-xy M] [--dock-yaw DEG] [--routes ...] [--json]``.
Routes: rack_1 -> rack_2 and bay_2_dock (a van) -> shelf_2.

Measured on the shared 2-core development machine (``--seeds 1 2 3``, direct backend; results
are deterministic per seed): all six runs succeed without collision; place error median 2.8 mm,
max 6.4 mm; yaw median 0.08 deg, max 0.34 deg; top loaded speed 0.303 to 0.305 m/s over 0.5 s
windows (cap 0.3 m/s; the rest is wheel slip noise in the truth); 93 to 103 s of robot time per
pick-carry-place. ``--dock-xy 0.005 --dock-yaw 0.3`` gives the very same figures (the docking
ends within that anyway). ``--backend can`` (CANopen on the virtual bus): median 3.1 mm, max
6.9 mm, yaw max 0.10 deg, no collision (before the pack-face correction below: 3.5 mm, 8.0 mm,
0.24 deg); 108 to 120 s of robot time. What is left is
mostly the localization inside the 1 m slots (a few mm along and across them); the pack's back
face corrects the position along the slot at a pick (``RobotStack._pack_face_correction``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot.geometry import Pose2D  # noqa: E402
from robot.mapfile import load_map  # noqa: E402
from robot.payload import CARRY_HEIGHT_M, pack_pose_for_dock  # noqa: E402
from robot.runtime import interface as ri  # noqa: E402
from robot.runtime.config import RuntimeConfig  # noqa: E402
from robot.runtime.stack import RobotStack  # noqa: E402
from robot.scenario.metrics import WindowTopSpeed  # noqa: E402

MAP = str(ROOT / "maps" / "service_station.yaml")
ROUTES = {"rack_1->rack_2": ("rack_1_entry", "rack_1", "rack_2_entry", "rack_2"),
          "bay_2->shelf_2": ("bay_2", "bay_2_dock", "shelf_2_entry", "shelf_2")}


def run(route: str, seed: int, backend: str, dock_xy_m: float = 0.01, dock_yaw_deg: float = 0.5) -> dict:
    b = load_map(MAP)
    e1, d1, e2, d2 = (b.station(n) for n in ROUTES[route])
    cfg = RuntimeConfig(MAP, sim=True, sim_speed=None, seed=seed, backend=backend, start_pose=e1)
    stack = RobotStack(cfg)
    loaded_speed, ok = WindowTopSpeed(0.5), True
    t0 = time.perf_counter()
    try:
        stack.handle(ri.SimSpawnPack("P", pack_pose_for_dock(d1)))

        def go(goal: Pose2D, docking: bool) -> bool:
            xy, yaw = (dock_xy_m, math.radians(dock_yaw_deg)) if docking else (0.05, 0.035)
            stack.handle(ri.NavigateTo(goal, xy, yaw, docking=docking))
            for _ in range(180 * 20):
                stack.tick()
                s = stack.state()
                loaded_speed.add(s.stamp, s.sim_truth, s.loaded)
                if s.nav_state in ("succeeded", "aborted", "canceled"):
                    return s.nav_state == "succeeded"
            return False

        def lift(h: float) -> None:
            stack.handle(ri.SetLift(h))
            for _ in range(3 * 20):
                stack.tick()

        for step in ((d1, True), "up", (e1, False), (e2, False), (d2, True), "down", (e2, False)):
            if step == "up":
                lift(CARRY_HEIGHT_M)
            elif step == "down":
                lift(0.0)
            else:
                ok = ok and go(*step)
        s = stack.state()
        pack = s.sim_packs[0]
        want = pack_pose_for_dock(d2)
        return {"route": route, "seed": seed, "ok": ok and not pack.on_forks,
                "place_error_m": pack.pose.distance_to(want),
                "place_error_deg": math.degrees(abs(math.remainder(pack.pose.yaw - want.yaw, 2 * math.pi))),
                "top_loaded_speed_mps": loaded_speed.top, "collision": stack.sim_collision(),
                "robot_time_s": s.stamp,
                "wall_s": time.perf_counter() - t0}
    finally:
        stack.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--backend", choices=("direct", "can"), default="direct")
    ap.add_argument("--dock-xy", type=float, default=0.01, help="docking xy tolerance, m (default 0.01)")
    ap.add_argument("--dock-yaw", type=float, default=0.5, help="docking yaw tolerance, deg (default 0.5)")
    ap.add_argument("--routes", nargs="+", choices=sorted(ROUTES), default=sorted(ROUTES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [run(r, s, args.backend, args.dock_xy, args.dock_yaw) for r in args.routes for s in args.seeds]
    errs = [r["place_error_m"] for r in rows]
    yaws = [r["place_error_deg"] for r in rows]
    summary = {"runs": rows, "backend": args.backend,
               "place_error_m": {"median": statistics.median(errs), "max": max(errs)},
               "place_error_deg": {"median": statistics.median(yaws), "max": max(yaws)},
               "all_ok": all(r["ok"] for r in rows), "collisions": sum(r["collision"] for r in rows)}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        for r in rows:
            print(f"{r['route']:16s} seed {r['seed']}: {'ok' if r['ok'] else 'FAILED'}, place error "
                  f"{r['place_error_m'] * 1000:.1f} mm {r['place_error_deg']:.2f} deg, top loaded speed "
                  f"{r['top_loaded_speed_mps']:.3f} m/s, collision {r['collision']}, "
                  f"{r['robot_time_s']:.0f} s robot time, {r['wall_s']:.0f} s wall")
        pe, py = summary["place_error_m"], summary["place_error_deg"]
        print(f"place error median {pe['median'] * 1000:.1f} mm, max {pe['max'] * 1000:.1f} mm; yaw median "
              f"{py['median']:.2f} deg, max {py['max']:.2f} deg; collisions {summary['collisions']}")
    return 0 if summary["all_ok"] and summary["collisions"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
