"""``forklift can ...``: the CANopen drives from the command line.

``forklift can home [--start-deg D] [--lift-start-m H] [--seed S] [--json]`` homes the drives as
the stack does at start, against simulated drives on the virtual bus with a fast (stepped) clock:
the steering on its two end switches (the wheel's unknown true start angle being D), then the lift
on its lower end switch (the forks' unknown true start height being H; its encoder is relative),
and reports both zeros against the simulator's truth. ``forklift can status`` starts the
drives and prints their DSP-402 and NMT states. With ``--real`` both use the bus configured by
FORKLIFT_CAN_INTERFACE/CHANNEL/BITRATE and no simulator (then there is no truth to compare with).
"""

from __future__ import annotations

import argparse
import json
import math
import uuid

from robot.can.bus import CanBusConfig
from robot.can.homing import home_lift, home_steering
from robot.can.master import DriveMaster, MasterConfig
from robot.params import DEFAULT_PARAMS


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forklift can", description="CANopen drives")
    sub = p.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("home", help="home the steering with its end switches (thesis fig. 5.10), "
                       "then the lift on its lower end switch")
    h.add_argument("--start-deg", type=float, default=0.0,
                   help="true steering angle at power-up (simulation), within +-105 deg")
    h.add_argument("--lift-start-m", type=float, default=0.0,
                   help="true lift height at power-up (simulation), within the stroke")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--json", action="store_true", help="print one JSON object")
    h.add_argument("--real", action="store_true", help="use the configured bus, no simulator")
    s = sub.add_parser("status", help="start the drives and show their states")
    s.add_argument("--json", action="store_true")
    s.add_argument("--real", action="store_true")
    return p


def _setup(args: argparse.Namespace, start_deg: float = 0.0, seed: int = 0, lift_start_m: float = 0.0):
    """Master (and simulated drives unless --real) on a fresh bus; returns (master, sim or None)."""
    if args.real:
        from robot.runtime.clock import RealTimeClock

        clock = RealTimeClock()
        config = MasterConfig(bus=CanBusConfig.from_env())
        master = DriveMaster(config, clock, DEFAULT_PARAMS, background=True)
        master.start()
        return master, None
    # The command line is the edge where the simulator may be chosen explicitly.
    from robot.runtime.clock import SteppedClock
    from robot.sim.canopen_drives import start_simulated_drives

    limit = math.degrees(DEFAULT_PARAMS.steering_mechanical_limit_rad)
    if not abs(start_deg) < limit:
        raise ValueError(f"--start-deg must be within +-{limit:.0f} deg (the mechanical stops), "
                         f"got {start_deg}")
    lo, hi = DEFAULT_PARAMS.lift_stroke_m
    if not lo <= lift_start_m <= hi:
        raise ValueError(f"--lift-start-m must be within the lift's stroke [{lo}, {hi}] m, "
                         f"got {lift_start_m}")
    clock = SteppedClock(0.005)
    channel = f"forklift-cli-{uuid.uuid4().hex[:8]}"
    sim = start_simulated_drives(channel, clock, math.radians(start_deg), DEFAULT_PARAMS, seed,
                                 start_height_m=lift_start_m)
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel=channel)), clock, DEFAULT_PARAMS)
    try:
        master.start()
    except Exception:
        sim.stop()
        raise
    return master, sim


def _home(args: argparse.Namespace) -> int:
    master, sim = _setup(args, args.start_deg, args.seed, args.lift_start_m)
    try:
        r = home_steering(master)
        out = r.to_dict()
        # the lift after the steering, as CanDriveTrain.home does at the stack's start
        lift = home_lift(master) if r.ok else None
        out["lift"] = None if lift is None else {
            "ok": lift.ok, "offset_increments": lift.offset_increments,
            "started_on_switch": lift.started_on_switch, "duration_s": lift.duration_s, "error": lift.error,
        }
        out["ok"] = bool(r.ok and lift is not None and lift.ok)
        if lift is not None and not lift.ok:
            out["error"] = f"lift homing failed: {lift.error}"
        if sim is not None and out["lift"] is not None:
            k = DEFAULT_PARAMS.lift_increments_per_m
            out["lift"].update({
                "start_m": args.lift_start_m,
                "true_offset_increments": sim.lift.offset_increments_true,
                # the bottom of the stroke the homing found, against the truth (the switch's height
                # above the bottom is the homing's assumed figure)
                "zero_error_m": (lift.offset_increments - sim.lift.offset_increments_true) / k,
                "final_height_m": sim.lift.height_m_true,
            })
        if sim is not None:
            inc_per_deg_true = DEFAULT_PARAMS.steering_increments_per_180deg / 180.0
            true_offset = sim.steering.offset_increments_true
            out["true_offset_increments"] = true_offset
            out["zero_error_deg"] = (r.offset_increments - true_offset) / inc_per_deg_true if r.ok else None
            out["final_wheel_angle_deg"] = math.degrees(sim.steering.angle_rad_true)
            out["start_deg"] = args.start_deg
    finally:
        master.close()
        if sim is not None:
            sim.stop()
    if args.json:
        print(json.dumps(out))
    else:
        status = "ok" if out["ok"] else f"FAILED: {out['error']}"
        print(f"homing {status} in {out['duration_s']:.1f} s (simulated)" if sim else f"homing {status}")
        print(f"  zero at {out['offset_increments']} increments, "
              f"{out['increments_per_degree']:.3f} increments/deg")
        if out.get("zero_error_deg") is not None:
            print(f"  zero error against the simulator: {out['zero_error_deg']:+.4f} deg")
        if out["out_of_bounds"]:
            print(f"  started out of bounds ({out['out_of_bounds_reason']}), turned back")
        lift = out["lift"]
        if lift is not None:
            state = "ok" if lift["ok"] else f"FAILED: {lift['error']}"
            print(f"lift homing {state} in {lift['duration_s']:.1f} s, zero at {lift['offset_increments']} "
                  f"increments" + (" (started on the switch)" if lift["started_on_switch"] else ""))
            if lift.get("zero_error_m") is not None:
                print(f"  zero error against the simulator: {lift['zero_error_m'] * 1000:+.2f} mm, "
                      f"forks now at {lift['final_height_m'] * 1000:.1f} mm")
    return 0 if out["ok"] else 1


def _status(args: argparse.Namespace) -> int:
    master, sim = _setup(args)
    try:
        master.exchange()
        out = {kind: {"node_id": d.node_id, "state": d.state.value, "statusword": d.statusword,
                      "nmt": d.node.nmt.state} for kind, d in master.drives.items()}
    finally:
        master.close()
        if sim is not None:
            sim.stop()
    if args.json:
        print(json.dumps(out))
    else:
        for kind, s in out.items():
            print(f"{kind:<9} node {s['node_id']}  {s['nmt']:<16} {s['state']} (0x{s['statusword']:04X})")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.cmd == "home":
            return _home(args)
        return _status(args)
    except ValueError as exc:
        print(f"forklift can: {exc}")
        return 2
