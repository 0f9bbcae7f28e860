"""``forklift serve`` as a real subprocess: prints the generated admin token once, serves the API with
the real robot process, stops cleanly (robot process included) on SIGTERM."""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest
from server_support import wait_until

from server.serve import build_parser
from server.settings import REPO_ROOT

pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(data_dir, port):
    env = {k: v for k, v in os.environ.items() if not k.startswith("FORKLIFT_")}
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        str(port),
        "--data-dir",
        str(data_dir),
        "--viser-port",
        "0",
        "--mqtt-port",
        "0",
        "--sim-speed",
        "5",
        "--log-level",
        "info",
    ]
    proc = subprocess.Popen(
        cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: queue.Queue[str] = queue.Queue()
    proc.all_lines = []

    def read() -> None:
        for ln in proc.stdout:
            proc.all_lines.append(ln)
            lines.put(ln)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    proc.reader = reader
    return proc, lines


def read_until(lines, predicate, timeout=60.0) -> list[str]:
    seen, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            ln = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(ln)
        if predicate(ln):
            return seen
    raise AssertionError(f"expected output not seen; got {seen}")


def stop(proc) -> int:
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=30)
    proc.reader.join(10)  # all output read
    return rc


def test_parser_knows_the_settings():
    a = build_parser().parse_args(["--sim-speed", "4", "--no-sim", "--can-interface", "pcan",
                                   "--calibration", "cal.yaml"])
    assert (a.sim_speed, a.sim, a.can_interface, a.port) == (4.0, False, "pcan", None)
    assert a.calibration == "cal.yaml"


def test_serve_prints_token_once_serves_and_stops_cleanly(tmp_path):
    port = free_port()
    proc, lines = start(tmp_path / "data", port)
    try:
        seen = read_until(lines, lambda ln: ln.strip().startswith("fk_"))
        token = seen[-1].strip()
        read_until(lines, lambda ln: "console http://" in ln)
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"Authorization": f"Bearer {token}"})
        wait_until(lambda: _ok(c), timeout=90, what="server with a live robot")
        assert c.get("/api/auth/me").json()["role"] == "admin"
        robot_pid = c.get("/api/robot/state").json()["process"]["pid"]
        c.close()
    finally:
        rc = stop(proc)
    # uvicorn shuts down gracefully, then re-raises the SIGTERM it caught
    assert rc in (0, -signal.SIGTERM)
    out = proc.all_lines
    assert any("robot process stopped, exited with code 0" in ln for ln in out), out
    wait_until(lambda: not _pid_alive(robot_pid), timeout=10, what="robot process gone")
    # second start on the same data: no new token
    proc, lines = start(tmp_path / "data", port)
    try:
        seen = read_until(lines, lambda ln: "console http://" in ln)
        assert not any(ln.strip().startswith("fk_") for ln in seen)
    finally:
        stop(proc)


def _ok(c: httpx.Client) -> bool:
    try:
        h = c.get("/api/health").json()
    except httpx.HTTPError:
        return False
    return h["robot_alive"] and h["state_age_s"] is not None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
