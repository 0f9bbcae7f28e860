"""Benchmark: cost of one control cycle on the CANopen path (set points out, feedback in).

One cycle is ``CanDriveTrain.command`` (traction and steering RPDOs) plus ``feedback`` (all RPDOs,
SYNC, and the wait for the four TPDOs the SYNC triggers, decoded to SI), over the real canopen
stack and python-can's virtual bus against the simulated Ott controllers. For comparison, the
thesis' way: the same set points and feedback by confirmed SDO transfers (3 writes, 8 reads).
The simulation step between cycles (clock.sleep) is not timed. Prints medians over runs.

    python3 benchmarks/bench_control_cycle.py [--cycles 500] [--runs 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import uuid

from robot.can import od as odx
from robot.runtime.clock import SteppedClock
from robot.sim.canopen_drives import start_simulated_can_drivetrain


def run_once(cycles: int, seed: int) -> tuple[float, float]:
    clock = SteppedClock(0.005)
    dt, sim = start_simulated_can_drivetrain(f"bench-{uuid.uuid4().hex[:8]}", clock, seed=seed, home=True)
    try:
        pdo_times, sdo_times = [], []
        m = dt.master
        for i in range(cycles + 20):
            speed = 0.4 * math.sin(i * 0.01)
            angle = math.radians(30.0) * math.sin(i * 0.007)
            t0 = time.perf_counter()
            dt.command(speed, angle)
            fb = dt.feedback()
            t1 = time.perf_counter()
            if i >= 20:
                pdo_times.append(t1 - t0)
            assert fb.ok, fb.faults
            m.sleep(0.02)
        for i in range(cycles // 5 + 5):
            t0 = time.perf_counter()
            # The same content as one PDO cycle: 3 set points out; statuswords, velocity, positions,
            # switches and current in (the thesis read what it needed one SDO at a time).
            m.traction.node.sdo[odx.MANUFACTURER_VELOCITY_SET].raw = 100 + i
            m.steering.node.sdo[odx.TARGET_POSITION].raw = m.steering.target_increments
            m.lift.node.sdo[odx.TARGET_POSITION].raw = m.lift.target_increments
            for d in (m.traction, m.steering, m.lift):
                _ = d.node.sdo[odx.STATUSWORD].raw
            _ = m.traction.node.sdo[odx.MANUFACTURER_VELOCITY_MEASURED].raw
            _ = m.steering.node.sdo[odx.POSITION_ACTUAL].raw
            _ = m.steering.node.sdo[odx.DIGITAL_INPUTS].raw
            _ = m.steering.node.sdo[odx.CURRENT_ACTUAL].raw
            _ = m.lift.node.sdo[odx.POSITION_ACTUAL].raw
            t1 = time.perf_counter()
            if i >= 5:
                sdo_times.append(t1 - t0)
            m.sleep(0.02)
        return statistics.median(pdo_times), statistics.median(sdo_times)
    finally:
        dt.close()
        sim.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    pdo, sdo = [], []
    for r in range(args.runs):
        p, s = run_once(args.cycles, seed=r)
        pdo.append(p)
        sdo.append(s)
        print(f"run {r}: PDO cycle median {p * 1e3:.3f} ms, SDO cycle median {s * 1e3:.3f} ms")
    print(f"control cycle on the CANopen path (command + feedback, PDO/SYNC): median "
          f"{statistics.median(pdo) * 1e3:.3f} ms over {args.runs} runs x {args.cycles} cycles")
    print(f"same set points and feedback by SDO (thesis style, 3 writes + 8 reads): median "
          f"{statistics.median(sdo) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
