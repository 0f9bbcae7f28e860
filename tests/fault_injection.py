"""Fault injection against a real ``forklift serve``: kill the robot, kill the server, silence the CAN bus.

Starts a real server (``python -m server.cli serve``, a temporary data directory, the simulated
forklift on the CANopen backend, 3-D view off), sends the forklift on a long drive and, while it
drives, injects one fault after the other:

- ``robot``:  ``kill -9`` of the robot process (the server restarts it);
- ``server``: ``kill -9`` of the server (its robot process must die with it), then a new server on
  the same data directory;
- ``can``:    the host's side of the CAN bus goes silent (SIGUSR1 to the robot process, simulation
  only, see ``robot/sim/faults.py``): the drives' heartbeat watch must stop them.

For each it reports what the API said right after the fault (health, ``available``/``stale``,
errors, the mission), how long until the forklift stood still in ground truth, and whether the
history survived (every mission and run row seen before the fault still there, the interrupted
one ended with a reason and its trajectory kept).

Ground truth: with ``can`` the simulated world keeps running in the robot process, and standstill
is read from ``sim_truth`` in the state. With ``robot`` and ``server`` the simulated world lives
in the robot process and stops with it: standstill is when that process is gone (on hardware,
the drives' own heartbeat watch stops them 0.1 s after the host's last heartbeat).

    PYTHONPATH=. python3 tests/fault_injection.py [--only robot,server,can] [--sim-speed 1] [--json]

``tests/test_fault_injection.py`` runs the ``can`` part.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from server_support import free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "fault-injection-admin-token-0123"
GOAL_STATION = "shelf_2_entry"  # 17 m from the start: still driving when each fault strikes
MOVING_MPS = 0.15  # the truth moves at least this fast: "driving"
STILL_M = 0.002  # truth displacement below this over STILL_WINDOW_S: standing still
STILL_WINDOW_S = 1.0
LATER_S = 10.0  # the silent-bus case is looked at again this much later (what became of the mission)
FAULTS = ("robot", "server", "can")


def pid_gone(pid: int) -> bool:
    """No such process, or a zombie (exited, not yet reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


class ServeProcess:
    """``python -m server.cli serve`` as a subprocess, its output collected by a thread."""

    def __init__(self, data_dir: Path, *, sim_speed: float = 1.0, backend: str = "can",
                 port: int | None = None, env: dict[str, str] | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.port = port or free_port()
        self.sim_speed = sim_speed
        self.backend = backend
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []
        self.extra_env = dict(env or {})  # FORKLIFT_* settings for this server

    def start(self) -> ServeProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("FORKLIFT_")}
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
        env["FORKLIFT_ADMIN_TOKEN"] = TOKEN
        env.update(self.extra_env)
        cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port),
               "--data-dir", str(self.data_dir), "--viser-port", "0", "--sim-speed", str(self.sim_speed),
               "--backend", self.backend, "--log-level", "info"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for ln in self.proc.stdout:
            self.lines.append(ln.rstrip("\n"))

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)

    def health(self) -> tuple[int, dict] | None:
        try:
            r = httpx.get(self.url + "/api/health", timeout=5)
        except httpx.HTTPError:
            return None
        return r.status_code, r.json()

    def wait_ready(self, timeout: float = 180.0) -> None:
        """Until health says ok (the robot process is up and reporting)."""
        def ready() -> bool:
            if self.proc is not None and self.proc.poll() is not None:
                tail = "\n".join(self.lines[-30:])
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{tail}")
            h = self.health()
            return h is not None and h[0] == 200 and h[1]["status"] == "ok"
        wait_until(ready, timeout, what="server ready", period=0.2)

    def wait_exit(self, timeout: float = 30.0) -> int:
        assert self.proc is not None
        return self.proc.wait(timeout=timeout)

    def kill9(self) -> None:
        os.kill(self.pid, signal.SIGKILL)
        self.wait_exit()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


# --- the scenario ---------------------------------------------------------------------------
def _truth(state: dict) -> tuple[float, float] | None:
    t = state.get("sim_truth")
    return None if t is None else (t["x"], t["y"])


def _history(c: httpx.Client) -> dict[str, Any]:
    missions = c.get("/api/missions", params={"limit": 1000}).json()
    runs = c.get("/api/runs", params={"limit": 1000}).json()
    return {"missions": {m["id"]: m for m in missions}, "runs": {r["id"]: r for r in runs}}


def _ensure_localized(c: httpx.Client) -> None:
    """After a restart the robot is not localized (its belief is a guess): tell it where it is.
    In simulation a fresh robot process starts at the map's start station."""
    s = c.get("/api/robot/state").json()
    if s.get("localized"):
        return
    truth = s.get("sim_truth") or {"x": 3.0, "y": 7.5, "yaw": 0.0}
    r = c.post("/api/robot/initial-pose", json=truth)
    r.raise_for_status()
    wait_until(lambda: c.get("/api/robot/state").json().get("localized"), 60, what="localized")


def _start_driving(c: httpx.Client) -> int:
    _ensure_localized(c)
    r = c.post("/api/missions", json={"name": "fault injection",
                                      "steps": [{"type": "navigate", "station": GOAL_STATION}]})
    r.raise_for_status()
    mid = r.json()["id"]
    last: dict[str, Any] = {}

    def driving() -> bool:
        s = c.get("/api/robot/state").json()
        p, now = _truth(s), time.monotonic()
        moving = False
        if p is not None and "p" in last and now - last["t"] >= 0.2:
            moving = math.dist(p, last["p"]) / (now - last["t"]) >= MOVING_MPS
        if p is not None and ("p" not in last or now - last["t"] >= 0.2):
            last.update(p=p, t=now)
        return moving

    wait_until(driving, 120, what="the forklift driving", period=0.05)
    time.sleep(1.0)  # well under way
    return mid


def _api_snapshot(serve: ServeProcess, c: httpx.Client, mid: int) -> dict[str, Any]:
    """What the API says right now (None where it does not answer)."""
    out: dict[str, Any] = {"health": None, "state": None, "mission": None}
    h = serve.health()
    if h is not None:
        out["health"] = {"http": h[0], "status": h[1]["status"]}
    try:
        s = c.get("/api/robot/state").json()
        m = c.get(f"/api/missions/{mid}").json()
    except httpx.HTTPError as exc:
        out["state"] = f"no answer ({type(exc).__name__})"
        return out
    out["state"] = {
        "available": s.get("available"), "stale": s.get("stale"), "localized": s.get("localized"),
        "drives_ok": s.get("drives_ok"),
        "errors": sorted({e["code"] for e in s.get("errors", [])}),
        "messages": sorted({f"{e['code']}: {e['message']}" for e in s.get("errors", [])})[:6],
    }
    out["mission"] = {"status": m["status"], "reason": m["reason"],
                      "steps": [st["status"] for st in m["steps"]]}
    return out


def _standstill_from_truth(c: httpx.Client, t0: float, pid: int, timeout: float = 20.0) -> dict[str, Any]:
    """Sample ``sim_truth`` until it has not moved more than STILL_M for STILL_WINDOW_S; the
    standstill time is the first sample of that window, after ``t0``. Only fresh states of the
    same robot process count (a stale snapshot of a dead process never moves)."""
    samples: list[tuple[float, tuple[float, float]]] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = c.get("/api/robot/state").json()
        if s["process"]["pid"] != pid or not s["process"]["alive"]:
            return {"standstill_s": None, "how": "the robot process died: ground truth lost"}
        p = _truth(s) if s.get("available") and not s.get("stale") else None
        now = time.monotonic()
        if p is not None:
            samples.append((now, p))
        # the earliest sample from which everything after (spanning the window) stays within STILL_M
        for i, (ti, pi) in enumerate(samples):
            if now - ti < STILL_WINDOW_S:
                break
            if all(math.dist(pi, pj) <= STILL_M for _, pj in samples[i:]):
                travelled = math.dist(samples[0][1], pi)
                return {"standstill_s": round(ti - t0, 3), "how": "sim_truth stopped moving",
                        "travelled_after_fault_m": round(travelled, 3)}
        time.sleep(0.02)
    return {"standstill_s": None, "how": f"still moving after {timeout} s"}


def _history_kept(before: dict[str, Any], after: dict[str, Any], mid: int) -> dict[str, Any]:
    lost_missions = sorted(set(before["missions"]) - set(after["missions"]))
    lost_runs = sorted(set(before["runs"]) - set(after["runs"]))
    m = after["missions"].get(mid)
    out = {"missions": len(after["missions"]), "runs": len(after["runs"]),
           "lost_missions": lost_missions, "lost_runs": lost_runs,
           "interrupted_mission": None if m is None else
           {"status": m["status"], "reason": m["reason"], "steps": [s["status"] for s in m["steps"]]}}
    out["ok"] = not lost_missions and not lost_runs and m is not None
    return out


def _run_with_trajectory(c: httpx.Client, mid: int) -> int:
    m = c.get(f"/api/missions/{mid}").json()
    if m.get("run_id") is None:
        return 0
    return len(c.get(f"/api/runs/{m['run_id']}").json()["trajectory"]["t"])


def fault_robot(serve: ServeProcess, c: httpx.Client) -> dict[str, Any]:
    mid = _start_driving(c)
    before = _history(c)
    pid = c.get("/api/robot/state").json()["process"]["pid"]
    t0 = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: pid_gone(pid), 10, what="robot process gone", period=0.005)
    gone = time.monotonic() - t0
    said = wait_until(lambda: (a := _api_snapshot(serve, c, mid))["state"]["available"] is False and a, 10,
                      what="API reports the robot down")
    said["after_s"] = round(time.monotonic() - t0, 3)
    wait_until(lambda: c.get(f"/api/missions/{mid}").json()["status"] == "failed", 20, what="mission failed")
    serve.wait_ready()
    recovered = round(time.monotonic() - t0, 3)
    after = _history(c)
    return {"fault": "robot (kill -9 of the robot process)", "api": said,
            "standstill": {"standstill_s": round(gone, 3),
                           "how": "robot process (and its simulated world) gone"},
            "recovered_s": recovered, "trajectory_samples": _run_with_trajectory(c, mid),
            "history": _history_kept(before, after, mid)}


def fault_server(serve: ServeProcess, c: httpx.Client) -> tuple[dict[str, Any], ServeProcess, httpx.Client]:
    mid = _start_driving(c)
    before = _history(c)
    pid = c.get("/api/robot/state").json()["process"]["pid"]
    t0 = time.monotonic()
    os.kill(serve.pid, signal.SIGKILL)
    wait_until(lambda: pid_gone(pid), 10, what="robot process gone with its server", period=0.005)
    gone = time.monotonic() - t0
    serve.wait_exit()
    said = _api_snapshot(serve, c, mid)
    c.close()
    again = ServeProcess(serve.data_dir, sim_speed=serve.sim_speed, backend=serve.backend).start()
    again.wait_ready()
    recovered = round(time.monotonic() - t0, 3)
    c2 = again.client()
    after = _history(c2)
    result = {"fault": "server (kill -9 of the server)", "api": said,
              "standstill": {"standstill_s": round(gone, 3),
                             "how": "robot process (and its simulated world) gone with its server"},
              "recovered_s": recovered, "trajectory_samples": _run_with_trajectory(c2, mid),
              "history": _history_kept(before, after, mid)}
    return result, again, c2


def fault_can(serve: ServeProcess, c: httpx.Client) -> dict[str, Any]:
    mid = _start_driving(c)
    before = _history(c)
    pid = c.get("/api/robot/state").json()["process"]["pid"]
    t0 = time.monotonic()
    os.kill(pid, signal.SIGUSR1)  # the host's CAN transmissions stop (robot/sim/faults.py)
    still = _standstill_from_truth(c, t0, pid)
    said = wait_until(lambda: (a := _api_snapshot(serve, c, mid))["state"]["drives_ok"] is False and a, 20,
                      what="API reports the drives' fault")
    said["after_s"] = round(time.monotonic() - t0, 3)
    time.sleep(LATER_S)
    later = _api_snapshot(serve, c, mid)
    later["after_s"] = round(time.monotonic() - t0, 3)
    after = _history(c)
    return {"fault": "can (host side of the bus silent)", "api": said, "api_later": later,
            "standstill": still, "recovered_s": None, "trajectory_samples": _run_with_trajectory(c, mid),
            "history": _history_kept(before, after, mid)}


def run(faults: tuple[str, ...] = FAULTS, sim_speed: float = 1.0, data_dir: Path | None = None) -> list[dict]:
    tmp = None
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="fault-injection-")
        data_dir = Path(tmp.name) / "data"
    serve = ServeProcess(data_dir, sim_speed=sim_speed).start()
    c = serve.client()
    results: list[dict] = []
    try:
        serve.wait_ready()
        for fault in faults:
            if fault == "robot":
                results.append(fault_robot(serve, c))
            elif fault == "server":
                res, serve, c = fault_server(serve, c)
                results.append(res)
            elif fault == "can":
                results.append(fault_can(serve, c))
            else:
                raise ValueError(f"unknown fault {fault!r} (choose from {', '.join(FAULTS)})")
    finally:
        c.close()
        serve.stop()
        if tmp is not None:
            tmp.cleanup()
    return results


def table(results: list[dict]) -> str:
    rows = [("fault", "API said", "still after", "history")]
    for r in results:
        a = r["api"]
        st = a["state"]
        hl = a["health"]
        said = [f"health {hl['http']} {hl['status']}" if hl else "health: no answer"]
        if isinstance(st, dict):
            said.append(f"available={st['available']} stale={st['stale']} errors={','.join(st['errors'])}")
            said.append(f"mission {a['mission']['status']}")
        else:
            said.append(f"state: {st}")
        still = r["standstill"]["standstill_s"]
        h = r["history"]
        hist = (f"{'kept' if h['ok'] else 'LOST'}: {h['missions']} missions, {h['runs']} runs, "
                f"{r['trajectory_samples']} samples; mission {h['interrupted_mission']['status']}"
                if h["interrupted_mission"] else "LOST: interrupted mission missing")
        rows.append((r["fault"].split(" ")[0], "; ".join(said),
                     "never" if still is None else f"{still:.2f} s", hist))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default=",".join(FAULTS), help="faults in order: robot,server,can")
    p.add_argument("--sim-speed", type=float, default=1.0)
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    results = run(tuple(f.strip() for f in args.only.split(",") if f.strip()), args.sim_speed)
    print(json.dumps(results, indent=2) if args.json else table(results))
    ok = all(r["history"]["ok"] and r["standstill"]["standstill_s"] is not None for r in results)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
