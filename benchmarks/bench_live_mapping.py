"""Live mapping on the simulated forklift: the cost it adds to the control loop, and the map.

``PYTHONPATH=. python3 benchmarks/bench_live_mapping.py [--map maps/service_station.yaml]
[--seconds 60] [--runs 1]``: builds the stack on a stepped clock, starts mapping, drives a teleop
plan (forward, arcs, turning on the spot) and reports per control cycle the wall time of
``RobotStack.step`` with mapping (median, p99, max over the drive), the grid refreshes, the making
of a navigator over the grid built so far (a NavigateTo while mapping), the stop (solve + files),
and the saved map's walls against the true map (share of occupied cells within one cell of a
true wall) and the pose error against the simulator's truth.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from slam_support import wall_distances

from robot.mapfile import load_map
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.stack import RobotStack

PLAN = [((0.4, 0.0), 6.0), ((0.3, 0.3), 5.0), ((0.4, 0.0), 4.0), ((0.0, 0.4), 8.0), ((0.4, 0.0), 6.0),
        ((0.3, -0.3), 5.0), ((0.4, 0.0), 6.0)]


def run(map_yaml: str, seconds: float) -> dict:
    stack = RobotStack(RuntimeConfig(map_yaml, sim=True, sim_speed=None, seed=1, backend="direct"))
    stack.handle(ri.StartMapping(command_id=1))
    period = stack.config.control_period_s
    steps, grids, errors = [], [], []
    plan = PLAN * max(1, round(seconds / sum(s for _, s in PLAN)))
    for (v, w), secs in plan:
        for _ in range(round(secs / period)):
            stack.handle(ri.Teleop(v, w, deadman_s=0.3))
            version = stack.live_mapper and stack._mapping.grid_version
            t = time.perf_counter()
            stack.step()
            dt = time.perf_counter() - t
            (grids if stack._mapping.grid_version != version else steps).append(dt)
            stack.advance(period)
            s = stack.state()
            errors.append(s.pose.distance_to(s.sim_truth))
    t = time.perf_counter()
    stack._navigator_on_mapped_grid()
    nav_s = time.perf_counter() - t
    st = stack.state().mapping
    out = Path(tempfile.mkdtemp()) / "map"
    t = time.perf_counter()
    stack.handle(ri.StopMapping(command_id=2, out_dir=str(out)))
    stop_s = time.perf_counter() - t
    d = wall_distances(load_map(out / "map.yaml").grid, load_map(map_yaml).grid)
    stack.close()
    ms = np.array(steps) * 1e3
    return {"nodes": st.nodes, "scans": st.scans, "loop_closures": st.loop_closures,
            "free_area_m2": st.free_area_m2, "collided": stack.sim_collision(),
            "step_ms": {"median": round(float(np.median(ms)), 2),
                        "p99": round(float(np.percentile(ms, 99)), 2), "max": round(float(ms.max()), 2)},
            "grid_refresh_ms": {"median": round(float(np.median(grids)) * 1e3, 2),
                                "max": round(float(np.max(grids)) * 1e3, 2), "n": len(grids)},
            "navigator_on_grid_s": round(nav_s, 3), "stop_s": round(stop_s, 3),
            "walls_within_1_cell": round(float(np.mean(d <= 0.05)), 4),
            "pose_error_m": {"median": round(float(np.median(errors)), 4),
                             "max": round(float(np.max(errors)), 4)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="maps/service_station.yaml")
    ap.add_argument("--seconds", type=float, default=40.0,
                    help="robot seconds of driving (the plan repeated)")
    ap.add_argument("--runs", type=int, default=1)
    a = ap.parse_args()
    print(json.dumps([run(a.map, a.seconds) for _ in range(a.runs)], indent=1))


if __name__ == "__main__":
    main()
