"""Start-up and respawn times of ``forklift serve`` (real uvicorn, real robot process, temp data dir).

    python3 benchmarks/bench_startup.py [--respawns 2] [--cold]

Measures, from the launch of ``python3 -m server.cli serve``: when ``/api/health`` first says
``ok`` with a current (not stale) robot state, when the navigator has finished its warm-up
(``navigation.warming_up`` false) and when a mission sent at that first ``ok`` succeeded; then
``--respawns`` times: ``kill -9`` of the robot process (after it lived longer than the
supervisor's crash-loop window, so the first restart delay applies) to the first current state
of its replacement. ``--cold`` deletes numba's on-disk cache of this checkout first (the first
start after an install).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from server.supervisor import QUICK_DEATH_S

REPO = Path(__file__).resolve().parents[1]
TOKEN = "bench-admin-token-0123456789"


def clear_numba_cache() -> int:
    """Delete numba's cache files of this code (``robot.numba_cache_dir``); returns how many."""
    import robot

    files = [p for ext in ("*.nbi", "*.nbc") for p in robot.numba_cache_dir().rglob(ext)]
    for p in files:
        p.unlink()
    return len(files)


def wait_current(client: httpx.Client, old_pid: int | None = None, timeout: float = 300.0) -> dict:
    """The first robot state that is current (health ok, not stale) from a process other than ``old_pid``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if client.get("/api/health").json()["status"] == "ok":
                s = client.get("/api/robot/state").json()
                if not s.get("stale") and s["process"]["pid"] not in (None, old_pid):
                    return s
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    raise SystemExit("no current robot state in time")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--respawns", type=int, default=2)
    ap.add_argument("--cold", action="store_true", help="delete numba's cache first")
    ap.add_argument("--mqtt-port", type=int, default=None,
                    help="embedded MQTT broker's port (default: a free one, the default start with its "
                         "broker and VDA 5050 vehicle; 0: without them)")
    args = ap.parse_args()
    if args.cold:
        print(f"numba cache cleared ({clear_numba_cache()} files)")
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FORKLIFT_")}
    env["FORKLIFT_ADMIN_TOKEN"] = TOKEN
    with tempfile.TemporaryDirectory() as data:
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--data-dir", data, "--port", str(port),
             "--viser-port", "0", "--mqtt-port",
             str(free_port() if args.mqtt_port is None else args.mqtt_port), "--log-level", "warning"],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}",
                              headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5.0)
        try:
            s = wait_current(client)
            print(f"healthy (current robot state) {time.monotonic() - t0:.1f} s after launch")
            step = {"type": "navigate", "station": "bay_1", "xy_tolerance": 0.1, "yaw_tolerance": 0.05}
            mid = client.post("/api/missions", json={"name": "bench", "steps": [step]}).json()["id"]
            ready = False
            while True:
                if not ready and not client.get("/api/robot/state").json()["navigation"].get("warming_up"):
                    ready = True
                    print(f"navigator warm {time.monotonic() - t0:.1f} s after launch")
                m = client.get(f"/api/missions/{mid}").json()
                if m["status"] in ("succeeded", "failed", "canceled"):
                    print(f"mission sent when healthy: {m['status']} "
                          f"{time.monotonic() - t0:.1f} s after launch")
                    break
                time.sleep(0.2)
            pid = s["process"]["pid"]
            for i in range(args.respawns):
                time.sleep(QUICK_DEATH_S + 1.0)
                t1 = time.monotonic()
                os.kill(pid, signal.SIGKILL)
                pid = wait_current(client, pid)["process"]["pid"]
                print(f"respawn {i + 1}: kill -9 to the new process's first current state "
                      f"{time.monotonic() - t1:.1f} s")
        finally:
            client.close()
            proc.terminate()
            proc.wait(30)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


if __name__ == "__main__":
    sys.exit(main())
