"""Throughput of transport rounds through the master control, 1 vs N forklifts (real robot processes).

Not the swap benchmark of issue 15 (swap jobs do not run through the master control yet): each task
is two legs between the service station's approach poses (a bay's staging pose, then a rack or
shelf entry; no docking, no packs), drawn with ``--seed``, all queued at the start. The forklifts run
in one simulated world (``tests/fleet_support.fleet_world``: full stack, as fast as possible, in
lockstep), driven by ``server.fleet.master.MasterControl`` over a real MQTT broker on the map's
derived route graph. Reported per fleet size: tasks done, simulated time from the first assignment
to the last task's end, tasks per simulated hour, robot-robot and wall contact steps (simulator
truth), deadlocks found and unresolved, orders that failed the schema; then the throughput ratio.

    python3 benchmarks/bench_fleet_transport.py [--robots 1 2] [--tasks 8] [--seed 3]
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.mapfile import load_map
from server.fleet.graph import derive
from server.fleet.master import Leg, MasterConfig, MasterControl
from server.fleet_world import fleet_starts
from server.settings import REPO_ROOT
from tests.fleet_support import fleet_world
from tests.server_support import wait_until

MAP = REPO_ROOT / "maps" / "service_station.yaml"


def one_run(n: int, tasks: list[tuple[str, str]], timeout_s: float) -> dict:
    bundle = load_map(str(MAP))
    graph = derive(bundle)
    with fleet_world(MAP, fleet_starts(n, bundle.stations)) as fleet:
        master = MasterControl(graph, MasterConfig(mqtt_url=fleet.url, map_id=bundle.name))
        master.start()
        try:
            wait_until(lambda: len(master.vehicles) == n and all(v.placed for v in master.vehicles.values()),
                       60.0, what="forklifts placed")
            t0 = max(fleet.state(s).stamp for s in fleet.serials)
            wall0 = time.monotonic()
            todo = [master.submit([Leg(a), Leg(b)]) for a, b in tasks]
            wait_until(lambda: all(t.status in ("succeeded", "failed", "canceled") for t in todo),
                       timeout_s, period=0.5, what="every task over")
            t1 = max(fleet.state(s).stamp for s in fleet.serials)
            done = sum(t.status == "succeeded" for t in todo)
            return {
                "robots": n, "tasks": len(todo), "succeeded": done,
                "sim_s": round(t1 - t0, 1), "wall_s": round(time.monotonic() - wall0, 1),
                "throughput_per_hour": round(done / max(t1 - t0, 1e-9) * 3600, 2),
                "robot_collisions": sum(fleet.collisions(s)["robots"] for s in fleet.serials),
                "wall_collisions": sum(fleet.collisions(s)["walls"] for s in fleet.serials),
                "deadlocks": master.deadlocks, "deadlocks_unresolved": master.deadlocks_unresolved,
                "invalid_orders": len(master.sent_invalid),
                "failed": [t.reason for t in todo if t.status != "succeeded"],
            }
        finally:
            master.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--timeout-s", type=float, default=3600.0, help="wall seconds per run")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    bays = ["bay_1", "bay_2", "bay_3"]
    slots = [f"rack_{i}_entry" for i in range(1, 5)] + [f"shelf_{i}_entry" for i in range(1, 4)]
    tasks = [(rng.choice(bays), rng.choice(slots)) for _ in range(args.tasks)]
    results = []
    for n in args.robots:
        r = one_run(n, tasks, args.timeout_s)
        results.append(r)
        print(json.dumps(r), flush=True)
    if len(results) > 1 and results[0]["throughput_per_hour"]:
        for r in results[1:]:
            print(f"throughput {r['robots']} vs {results[0]['robots']} forklifts: "
                  f"{r['throughput_per_hour'] / results[0]['throughput_per_hour']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
