"""API latency under a bounded load on loopback while the robot's control loop runs, and the control
loop's timing jitter with and without that load.

    python3 benchmarks/bench_api.py [--runs 3] [--seconds 10] [--rate 200] [--concurrency 8]
                                    [--backend direct|can|auto] [--sim-speed 1] [--hog N]

Starts ``forklift serve`` as its own process (real uvicorn, real robot process, SQLite in a temp
dir, the 3-D view on), drives the robot back and forth between two stations with a mission, then
per run: measures the state arrival timing idle, then fires a fixed-rate mix of requests (robot
state, full state with scan/paths, missions list, runs list, health) from ``--concurrency``
workers and measures every request's latency and the arrival timing under load. Prints each
run and the medians over the runs, overall and per path (``GET /api/robot/state`` is the one the
console polls). ``--hog N`` keeps N extra processes spinning on the CPU meanwhile (a loaded host).
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
TOKEN = "bench-admin-token-0123456789"
MIX = [
    ("/api/robot/state", 0.5),
    ("/api/robot/state?full=true", 0.2),
    ("/api/missions?limit=20", 0.1),
    ("/api/runs?limit=20", 0.1),
    ("/api/health", 0.1),
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(port: int, viser_port: int, data: str, backend: str, sim_speed: float) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FORKLIFT_")}
    env["FORKLIFT_ADMIN_TOKEN"] = TOKEN
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        str(port),
        "--data-dir",
        data,
        "--viser-port",
        str(viser_port),
        "--mqtt-port",
        "0",
        "--sim-speed",
        str(sim_speed),
        "--log-level",
        "warning",
    ]
    if backend:
        cmd += ["--backend", backend]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def wait_ready(client: httpx.Client, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            h = client.get("/api/health").json()
            if h["status"] == "ok":
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise SystemExit("server/robot did not come up (try --backend direct)")


def keep_moving(client: httpx.Client) -> None:
    """Queue a back-and-forth mission if none is queued or running (so the navigator works)."""
    active = [m for m in client.get("/api/missions?limit=5").json() if m["status"] in ("queued", "running")]
    if not active:
        client.post(
            "/api/missions",
            json={
                "name": "bench",
                "steps": [
                    {"type": "navigate", "station": "bay_1", "xy_tolerance": 0.1, "yaw_tolerance": 0.05},
                    {"type": "navigate", "station": "start", "xy_tolerance": 0.1, "yaw_tolerance": 0.05},
                ],
            },
        )


def hog(stop_at: float) -> None:
    """Spin on one core until ``stop_at`` (time.time()): a CPU hog that competes with the station."""
    x = 0
    while time.time() < stop_at:
        x += 1


async def load(
    base: str, seconds: float, rate: float, concurrency: int
) -> tuple[list[tuple[str, float]], int, int]:
    """Open-loop schedule at ``rate`` req/s shared by ``concurrency`` workers; returns (path,
    latency in s) per request."""
    paths = [p for p, _ in MIX]
    weights = [w for _, w in MIX]
    latencies: list[tuple[str, float]] = []
    errors = 0
    sent = 0
    start = time.perf_counter()
    interval = concurrency / rate

    async def worker(i: int) -> None:
        nonlocal errors, sent
        rng = random.Random(i)
        async with httpx.AsyncClient(
            base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0
        ) as c:
            k = 0
            while True:
                due = start + (k + i / concurrency) * interval
                if due - start > seconds:
                    return
                delay = due - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                path = rng.choices(paths, weights)[0]
                t0 = time.perf_counter()
                try:
                    r = await c.get(path)
                    if r.status_code != 200:
                        errors += 1
                except httpx.HTTPError:
                    errors += 1
                latencies.append((path, time.perf_counter() - t0))
                sent += 1
                k += 1

    await asyncio.gather(*(worker(i) for i in range(concurrency)))
    return latencies, sent, errors


def jitter(t: dict) -> dict:
    """Cycle-time spread in ms: ``loop_*`` from the states' stamps (the robot process's own clock:
    its control loop), ``arr_*`` from their arrival times at the server."""
    w = t.get("wall_interval_s") or {}
    r = t.get("robot_interval_s") or {}
    nan = float("nan")
    return {
        "loop_std": 1e3 * r.get("std", nan),
        "loop_p99": 1e3 * r.get("p99", nan),
        "loop_max": 1e3 * r.get("max", nan),
        "arr_std": 1e3 * w.get("std", nan),
        "arr_p99": 1e3 * w.get("p99", nan),
        "arr_max": 1e3 * w.get("max", nan),
        "expected_ms": 1e3 * (t.get("expected_wall_period_s") or nan),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=200.0, help="requests per second (bounded load)")
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--backend", default="auto", help="auto (CANopen) | direct | can")
    ap.add_argument("--sim-speed", type=float, default=1.0)
    ap.add_argument("--hog", type=int, default=0, help="extra busy processes during the whole run")
    args = ap.parse_args()

    port, vport = free_port(), free_port()
    with tempfile.TemporaryDirectory() as data:
        proc = start_server(port, vport, data, args.backend, args.sim_speed)
        base = f"http://127.0.0.1:{port}"
        client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0)
        hogs: list[mp.Process] = []
        try:
            wait_ready(client)
            until = time.time() + 3.0 + args.runs * (2 * args.seconds + 5.0)
            hogs = [mp.Process(target=hog, args=(until,), daemon=True) for _ in range(args.hog)]
            for h in hogs:
                h.start()
            keep_moving(client)
            time.sleep(3.0)
            rows = []
            all_lat = []
            for run in range(args.runs):
                keep_moving(client)
                time.sleep(args.seconds)
                idle = jitter(client.get(f"/api/robot/timing?window_s={args.seconds}").json())
                keep_moving(client)
                f0 = client.get("/api/robot/timing").json()["view3d_frames"]
                t0 = time.perf_counter()
                lat, sent, errors = asyncio.run(load(base, args.seconds, args.rate, args.concurrency))
                elapsed = time.perf_counter() - t0
                all_lat.append(lat)
                timing = client.get(f"/api/robot/timing?window_s={args.seconds}").json()
                busy = jitter(timing)
                f1 = timing["view3d_frames"]
                a = np.asarray([t for _, t in lat]) * 1e3
                st = np.asarray([t for p, t in lat if p == "/api/robot/state"]) * 1e3
                row = {
                    "rate": sent / elapsed,
                    "errors": errors,
                    "p50": float(np.percentile(a, 50)),
                    "p99": float(np.percentile(a, 99)),
                    "max": float(a.max()),
                    "state_p50": float(np.percentile(st, 50)),
                    "state_p99": float(np.percentile(st, 99)),
                    "state_max": float(st.max()),
                    "view_hz": (f1 - f0) / elapsed if f0 is not None else float("nan"),
                    "period": busy["expected_ms"],
                }
                row.update({f"idle_{k}": v for k, v in idle.items()})
                row.update({f"load_{k}": v for k, v in busy.items()})
                rows.append(row)
                print(
                    f"run {run + 1}: {row['rate']:.0f} req/s ({errors} errors), latency p50 {row['p50']:.1f} "
                    f"p99 {row['p99']:.1f} max {row['max']:.1f} ms (state p99 {row['state_p99']:.1f}) | "
                    f"loop cycle std idle "
                    f"{row['idle_loop_std']:.1f} / load {row['load_loop_std']:.1f} ms, max "
                    f"{row['idle_loop_max']:.1f} / {row['load_loop_max']:.1f} ms | 3-D view "
                    f"{row['view_hz']:.1f} Hz",
                    flush=True,
                )
            med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
            print(
                f"\nmedian of {args.runs} runs of {args.seconds:.0f} s ({args.concurrency} workers, target "
                f"{args.rate:.0f} req/s, backend {args.backend}, sim speed {args.sim_speed}, "
                f"{args.hog} CPU hogs, load average {os.getloadavg()[0]:.1f}):"
            )
            print(
                f"  API latency: p50 {med['p50']:.1f} ms, p99 {med['p99']:.1f} ms, max {med['max']:.1f} ms "
                f"at {med['rate']:.0f} req/s"
            )
            print(
                f"  GET /api/robot/state: p50 {med['state_p50']:.1f} ms, p99 {med['state_p99']:.1f} ms, "
                f"max {med['state_max']:.1f} ms"
            )
            for path, _ in MIX:
                a = np.asarray([t for r in all_lat for p, t in r if p == path]) * 1e3
                if len(a):
                    print(f"    {path:<28} n {len(a):5d}  p50 {np.percentile(a, 50):5.1f}  "
                          f"p99 {np.percentile(a, 99):6.1f}  max {a.max():6.1f} ms")
            for label, key in (
                ("control loop cycle (state stamps)", "loop"),
                ("state arrival at the server", "arr"),
            ):
                print(
                    f"  {label}, expected {med['period']:.0f} ms: idle std {med[f'idle_{key}_std']:.1f} "
                    f"p99 {med[f'idle_{key}_p99']:.1f} max {med[f'idle_{key}_max']:.1f} ms; under load std "
                    f"{med[f'load_{key}_std']:.1f} p99 {med[f'load_{key}_p99']:.1f} "
                    f"max {med[f'load_{key}_max']:.1f} ms"
                )
            print(f"  3-D view update rate under load: {med['view_hz']:.1f} Hz")
        finally:
            for h in hogs:
                h.terminate()
            client.close()
            proc.terminate()
            proc.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
