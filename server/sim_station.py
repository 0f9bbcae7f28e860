"""``forklift sim station``: a headless battery-exchange run on the full simulated stack.

It builds the server's own composition root (``server.station.Station``) on a temporary data
directory, so the swaps run through the same inventory, swap-job and mission code as ``forklift
serve``, without HTTP. Vans arrive at free bays during the first ``--hours`` (``--vans N`` spread
evenly, or as ``--arrivals FILE`` says), each gets a swap job, and a van leaves once its swap is
over; the run goes on until every arrived van has been served, or nothing progressed for
``--stall-s`` of robot time. Times are the robot clock (the station clock), so the figures do not
depend on how fast the host is.

``--json`` prints one object: swaps_requested, swaps_completed, swaps_failed, collisions,
batteries_conserved, inventory_consistent (the SQLite inventory equals the simulator's packs),
swap_time_s {median, max}, van_wait_s {median, max} (arrival to the end of its swap),
place_error_m {median, max} and place_error_yaw_rad {max} (every pack set down, true pose against
its place), min_delivered_soc, throughput_per_hour, seed; the median time per phase, the run's
robot and wall time go to stderr. ``--plot DIR`` draws the station with every pack's true
trajectory (matplotlib).
"""

from __future__ import annotations

import argparse
import json
import math
import secrets
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot.payload import pack_pose_for_dock
from robot.runtime.interface import RobotState
from server.settings import REPO_ROOT, Settings

DEFAULT_MAP = REPO_ROOT / "maps" / "service_station.yaml"
JSON_KEYS = (
    "swaps_requested",
    "swaps_completed",
    "swaps_failed",
    "collisions",
    "batteries_conserved",
    "inventory_consistent",
    "swap_time_s",
    "van_wait_s",
    "place_error_m",
    "place_error_yaw_rad",
    "min_delivered_soc",
    "throughput_per_hour",
    "seed",
)
CONSISTENT_M = 0.03  # a pack counts as where the inventory says within this (the drop tolerance)


@dataclass
class Arrival:
    t: float  # robot seconds after the start
    plate: str
    bay: str | None = None  # None: the first free bay
    soc: float | None = None  # None: drawn from the station's range


@dataclass
class Van:
    arrival: Arrival
    arrived_t: float | None = None
    bay: str | None = None
    job: int | None = None
    done_t: float | None = None
    status: str = ""


@dataclass
class Watch:
    """What the state listener records: collisions (rising edges) and the packs' true tracks."""

    collisions: int = 0
    touching: bool = False
    tracks: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    robot: list[tuple[float, float]] = field(default_factory=list)
    last_t: float = -1e9
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, s: RobotState) -> None:
        with self.lock:
            if s.collision and not self.touching:
                self.collisions += 1
            self.touching = bool(s.collision)
            if s.stamp - self.last_t < 0.5 and s.stamp >= self.last_t:
                return
            self.last_t = s.stamp
            if s.sim_truth is not None:
                self.robot.append((s.sim_truth.x, s.sim_truth.y))
            for p in s.sim_packs or []:
                tr = self.tracks.setdefault(p.pack_id, [])
                if not tr or math.hypot(tr[-1][0] - p.pose.x, tr[-1][1] - p.pose.y) > 0.01:
                    tr.append((p.pose.x, p.pose.y))


class ServerStall:
    """A state listener that stalls the server's state thread for ``stall_s`` of wall time, then
    lets it run free for as long: a server on a loaded host (for the benchmark that shows the
    swap times do not depend on it)."""

    def __init__(self, stall_s: float) -> None:
        self.stall_s = stall_s
        self._free_until = 0.0

    def __call__(self, _state: RobotState) -> None:
        now = time.monotonic()
        if now >= self._free_until:
            time.sleep(self.stall_s)
            self._free_until = time.monotonic() + self.stall_s


def parse_arrivals(path: Path) -> list[Arrival]:
    """A YAML or JSON list of {t (robot s after the start), plate, bay?, soc?}; errors name the entry."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: {exc}") from exc
    if not isinstance(data, list) or not data:
        raise ValueError(f"{path}: expected a non-empty list of arrivals")
    out = []
    for i, d in enumerate(data, 1):
        if not isinstance(d, dict) or "t" not in d:
            raise ValueError(f"{path}: arrival {i}: needs at least 't' (robot seconds after the start)")
        unknown = set(d) - {"t", "plate", "bay", "soc"}
        if unknown:
            raise ValueError(f"{path}: arrival {i}: unknown field(s) {sorted(unknown)}")
        try:
            t = float(d["t"])
            soc = None if d.get("soc") is None else float(d["soc"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: arrival {i}: {exc}") from exc
        if not (t >= 0 and math.isfinite(t)):
            raise ValueError(f"{path}: arrival {i}: t must be a finite time >= 0, got {d['t']!r}")
        out.append(Arrival(t, str(d.get("plate") or f"SIM {i:03d}"), d.get("bay"), soc))
    return sorted(out, key=lambda a: a.t)


def spread_arrivals(n: int, hours: float) -> list[Arrival]:
    span = hours * 3600.0
    return [Arrival((i + 0.5) * span / n if n else 0.0, f"SIM {i + 1:03d}") for i in range(n)]


def _stats(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"median": None, "max": None}
    return {"median": round(statistics.median(xs), 4), "max": round(max(xs), 4)}


def place_error(
    station: Any, state: RobotState, battery_id: str, dock_station: str
) -> tuple[float, float] | None:
    """The true pose of a pack set down against where it belongs (the dock station's pack pose)."""
    pack = next((p for p in state.sim_packs or [] if p.pack_id == battery_id), None)
    dock = station.stations().get(dock_station)
    if pack is None or dock is None:
        return None
    want = pack_pose_for_dock(dock)
    return pack.pose.distance_to(want), abs(math.remainder(pack.pose.yaw - want.yaw, 2 * math.pi))


def inventory_consistent(station: Any, state: RobotState) -> tuple[bool, list[str]]:
    """The SQLite inventory against the simulator's packs: the same ids, each where it is said to be."""
    inv = station.inventory
    world = {p.pack_id: p for p in state.sim_packs or []}
    held = inv.in_station()
    problems = []
    if sorted(world) != sorted(b["id"] for b in held):
        problems.append(f"ids differ: world {sorted(world)} inventory {sorted(b['id'] for b in held)}")
    st = station.stations()
    for b in held:
        p = world.get(b["id"])
        if p is None:
            continue
        loc = inv.location(b)
        if loc["kind"] == "forks":  # riding, or (a restarted robot's fresh world) under its lowered forks
            under = pack_pose_for_dock(state.sim_truth or state.pose)
            if not p.on_forks and p.pose.distance_to(under) > CONSISTENT_M:
                problems.append(f"{b['id']}: inventory says forks, the world has it at {p.pose}")
            continue
        dock = (
            loc["name"] if loc["kind"] == "slot" else f"{station.store.get('vans', b['van_id'])['bay']}_dock"
        )
        d = p.pose.distance_to(pack_pose_for_dock(st[dock]))
        if p.on_forks or d > CONSISTENT_M:
            problems.append(f"{b['id']}: inventory says {loc['name']}, the world has it {d:.3f} m off")
    return not problems, problems


def run(args: argparse.Namespace) -> dict[str, Any]:
    from server.station import Station

    arrivals = (
        parse_arrivals(Path(args.arrivals)) if args.arrivals else spread_arrivals(args.vans, args.hours)
    )
    speed = None if args.sim_speed == "max" else float(args.sim_speed)
    tmp = tempfile.TemporaryDirectory(prefix="forklift-station-")
    settings = Settings(
        data_dir=Path(tmp.name) / "data",
        map=Path(args.map),
        viser_port=0,
        admin_token=secrets.token_hex(16),
        station_seed=args.seed,
        restart_delay_s=0.5,
        sim_lockstep_s=getattr(args, "lockstep_s", 0.25),
    )
    overrides: dict[str, Any] = {"sim_speed": speed, "seed": args.seed}
    if args.backend:
        overrides["backend"] = args.backend
    station = Station(settings, runtime_overrides=overrides)
    watch = Watch()
    station.supervisor.state_listeners.append(watch)
    stall_s = float(getattr(args, "server_stall_ms", 0.0) or 0.0) / 1000.0
    if stall_s > 0:  # a loaded server (benchmarks/bench_station.py): its state thread loses half its time
        station.supervisor.state_listeners.insert(0, ServerStall(stall_s))
    wall0 = time.monotonic()
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if not args.quiet else (lambda *a: None)
    vans = [Van(a) for a in arrivals]
    places: list[tuple[float, float]] = []
    delivered: list[float] = []
    try:
        station.start()
        sup = station.supervisor
        seeded = len(station.inventory.in_station())
        sup.wait_for_state(lambda s: len(s.sim_packs or []) >= seeded and not s.warming_up, timeout=600)
        t0 = station.inventory.clock
        last_progress = t0
        log(f"station up: {seeded} packs, {len(vans)} van(s) to come; robot clock {t0:.1f} s")
        while True:
            time.sleep(0.05)
            now = station.inventory.clock - t0
            state = sup.latest()
            for v in vans:
                if v.arrived_t is None and v.arrival.t <= now:
                    bay = v.arrival.bay or next(
                        (b for b in station.inventory.bays() if station.inventory.present_van(bay=b) is None),
                        None,
                    )
                    if bay is None or station.inventory.present_van(bay=bay) is not None:
                        continue  # every bay taken: the van waits outside (its wait counts from arrival)
                    station.swaps.van_arrived(v.arrival.plate, bay, v.arrival.soc, "sim", "operator")
                    v.bay, v.arrived_t = bay, now
                    v.job = station.swaps.create(bay, v.arrival.plate, "sim", "operator")["id"]
                    log(f"t={now:7.1f} s  van {v.arrival.plate} at {bay}: swap {v.job}")
                if v.job is not None and v.done_t is None:
                    j = station.swaps.get(v.job)
                    if j["status"] in ("succeeded", "failed", "canceled", "interrupted"):
                        last_progress = station.inventory.clock
                        if j["status"] == "interrupted":  # set the carried pack down, then give up
                            log(f"t={now:7.1f} s  swap {v.job} interrupted: {j['reason']}; aborting")
                            try:
                                station.swaps.abort(v.job, "sim", "operator")
                            except Exception as exc:
                                log(f"abort refused: {exc}")
                                v.done_t, v.status = now, "interrupted"
                            continue
                        v.done_t, v.status = now, j["status"]
                        if j["status"] == "succeeded" and state is not None:
                            s = sup.wait_for_state(timeout=10)
                            for bid, dock in (
                                (j["depleted_battery_id"], j["depleted_slot"]),
                                (j["charged_battery_id"], f"{j['bay']}_dock"),
                            ):
                                e = place_error(station, s, bid, dock)
                                if e is not None:
                                    places.append(e)
                            b = station.inventory.battery(j["charged_battery_id"])
                            delivered.append(b["soc"])
                        log(f"t={now:7.1f} s  swap {v.job} {j['status']} {j['reason']}".rstrip())
                        station.swaps.van_departs(v.arrival.plate, "sim", "operator")
                    elif j["status"] == "running" and j["phase"]:
                        pass
            if all(v.done_t is not None for v in vans):
                break
            if station.inventory.clock - last_progress > args.stall_s and any(
                v.job is not None for v in vans
            ):
                log(f"stall: nothing finished for {args.stall_s:.0f} s of robot time")
                break
            if args.wall_limit_s and time.monotonic() - wall0 > args.wall_limit_s:
                log("wall-clock limit reached")
                break
        ids = sorted(b["id"] for b in station.inventory.in_station())
        try:  # the last departure's pack leaves the world with the next states
            s = sup.wait_for_state(lambda x: sorted(p.pack_id for p in x.sim_packs or []) == ids, timeout=10)
        except TimeoutError:
            s = sup.wait_for_state(timeout=10)
        ok, problems = inventory_consistent(station, s)
        for p in problems:
            log(f"inconsistent: {p}")
        jobs = [station.swaps.get(v.job) for v in vans if v.job is not None]
        done = [j for j in jobs if j["status"] == "succeeded"]
        phase_times: dict[str, list[float]] = {}
        for j in done:
            for p in j["phases"]:
                if p["status"] == "succeeded" and p["robot_t1"] is not None:
                    phase_times.setdefault(p["name"], []).append(p["robot_t1"] - p["robot_t0"])
        span_h = max(station.inventory.clock - t0, 1e-9) / 3600.0
        held = len(station.inventory.in_station())
        result = {
            "swaps_requested": len(jobs),
            "swaps_completed": len(done),
            "swaps_failed": len(jobs) - len(done),
            "collisions": watch.collisions,
            "batteries_conserved": bool(station.inventory.conserved() and len(s.sim_packs or []) == held),
            "inventory_consistent": ok,
            "swap_time_s": _stats([j["robot_t1"] - j["robot_t0"] for j in done]),
            "van_wait_s": _stats([v.done_t - v.arrival.t for v in vans if v.status == "succeeded"]),
            "place_error_m": _stats([e[0] for e in places]),
            "place_error_yaw_rad": {"max": round(max(e[1] for e in places), 5) if places else None},
            "min_delivered_soc": round(min(delivered), 2) if delivered else None,
            "throughput_per_hour": round(len(done) / span_h, 3),
            "seed": args.seed,
            "phase_times_s": {k: round(statistics.median(v), 2) for k, v in phase_times.items()},
            "robot_time_s": round(station.inventory.clock - t0, 1),
            "wall_s": round(time.monotonic() - wall0, 1),
            "vans_not_served": [v.arrival.plate for v in vans if v.status != "succeeded"],
            "swap_times": [j["robot_t1"] - j["robot_t0"] for j in done],
            "place_errors": [e[0] for e in places],
            "phase_samples": phase_times,
        }
        if args.plot:
            plot(station, watch, Path(args.plot))
        return result
    finally:
        station.stop()
        tmp.cleanup()


def plot(station: Any, watch: Watch, folder: Path) -> Path:
    """The station map with its places and every pack's true trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    _, bundle = station.maps.active()
    grid = bundle.grid
    w, h = grid.size_m
    fig, ax = plt.subplots(figsize=(12, 12 * h / max(w, 1e-9)))
    ax.imshow(
        grid.data,
        cmap="Greys",
        origin="lower",
        vmin=0,
        vmax=100,
        extent=(grid.origin.x, grid.origin.x + w, grid.origin.y, grid.origin.y + h),
    )
    with watch.lock:
        if watch.robot:
            xs, ys = zip(*watch.robot, strict=True)
            ax.plot(xs, ys, color="0.6", lw=0.6, label="forklift (true)")
        for pid, tr in sorted(watch.tracks.items()):
            xs, ys = zip(*tr, strict=True)
            ax.plot(xs, ys, lw=1.4, label=pid)
            ax.plot(xs[-1], ys[-1], "s", ms=5)
    for name, p in bundle.stations.items():
        if name.startswith(("rack_", "shelf_", "bay_")) and not name.endswith("_entry"):
            q = pack_pose_for_dock(p) if name.endswith("_dock") or name.startswith(("rack_", "shelf_")) else p
            ax.plot(q.x, q.y, "k+", ms=6)
            ax.annotate(name, (q.x, q.y), fontsize=6)
    ax.set_aspect("equal")
    ax.set_title("forklift sim station: pack trajectories (simulator truth)")
    ax.legend(fontsize=6, loc="upper right")
    out = folder / "station.png"
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def _speed(text: str) -> str:
    if text == "max":
        return text
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--sim-speed must be 'max' or a positive number, got {text!r}"
        ) from exc
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"--sim-speed must be 'max' or a positive number, got {text!r}")
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="forklift sim station", description=__doc__.split("\n\n")[0])
    p.add_argument("--map", default=str(DEFAULT_MAP))
    p.add_argument(
        "--hours", type=float, default=1.0, help="vans arrive during the first H hours (robot time)"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--vans", type=int, default=6, help="N vans spread evenly over the hours")
    g.add_argument("--arrivals", help="YAML/JSON list of {t, plate?, bay?, soc?}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--sim-speed", type=_speed, default="max", help="'max' (stepped clock) or N times real time"
    )
    p.add_argument("--backend", choices=("auto", "direct", "can"), default="", help="drive-train backend")
    p.add_argument("--stall-s", type=float, default=1800.0, help="robot seconds without a swap ending: stop")
    p.add_argument("--lockstep-s", type=float, default=0.25,
                   help="simulated time leads the last state the server handled by at most this (0: off)")
    p.add_argument("--wall-limit-s", type=float, default=0.0, help="stop after this much wall time (0: none)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="DIR")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = p.parse_args(argv)
    if args.hours <= 0 or not math.isfinite(args.hours):
        p.error(f"--hours must be positive, got {args.hours}")
    if not (args.lockstep_s >= 0 and math.isfinite(args.lockstep_s)):
        p.error(f"--lockstep-s must be a number >= 0, got {args.lockstep_s}")
    if args.vans < 0:
        p.error(f"--vans must not be negative, got {args.vans}")
    if not Path(args.map).is_file():
        p.error(f"--map {args.map}: no such file")
    try:
        result = run(args)
    except ValueError as exc:
        print(f"forklift sim station: {exc}", file=sys.stderr)
        return 2
    extra = {k: result.pop(k) for k in list(result) if k not in JSON_KEYS}
    if args.json:
        print(json.dumps(result))
        print(
            json.dumps({k: extra[k] for k in ("phase_times_s", "robot_time_s", "wall_s", "vans_not_served")}),
            file=sys.stderr,
        )
    else:
        for k, v in {**result, **extra}.items():
            if k not in ("swap_times", "place_errors", "phase_samples"):
                print(f"{k:>22}: {v}")
    ok = result["swaps_failed"] == 0 and result["batteries_conserved"] and result["inventory_consistent"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "run"]
