"""The server's life and death: the robot process dies with it, one server and one robot process per
data directory, missions left running by a dead server are ended, health and state never present
a dead process's snapshot as the present.

Real processes throughout: ``forklift serve`` as a subprocess killed with SIGKILL, real flock'ed
lock files, a real SQLite file written as a crashed server leaves it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from fault_injection import ROOT, TOKEN, ServeProcess, pid_gone
from server_support import ADMIN, FAKE_TARGET, SyncASGIClient, make_map, wait_until

from server.app import create_app
from server.db import Store, utcnow
from server.pidlock import ROBOT_LOCK, SERVER_LOCK, LockHeld
from server.settings import Settings
from server.station import Station
from server.supervisor import ROBOT_LOCKED_EXIT, RobotSupervisor

pytestmark = pytest.mark.integration


def _settings(tmp_path: Path, **kw) -> Settings:
    base = {"data_dir": tmp_path / "data", "map": make_map(tmp_path), "viser_port": 0, "admin_token": ADMIN,
            "sim_speed": 20.0, "restart_delay_s": 0.2}
    return Settings(**{**base, **kw})


def _lock_holder(path: Path) -> subprocess.Popen:
    """A separate live process holding ``path`` the way a server or robot process does."""
    code = textwrap.dedent(f"""
        import sys, time
        from server.pidlock import PidLock
        lock = PidLock({str(path)!r}).acquire()
        print("locked", flush=True)
        time.sleep(600)
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


# --- finding 4: the robot process dies with its server; one of each per data directory ---------
def test_kill_9_of_the_server_takes_its_robot_process_along_and_a_second_server_is_refused(tmp_path):
    first = ServeProcess(tmp_path / "data", sim_speed=5.0, backend="direct").start()
    try:
        first.wait_ready()
        with first.client() as c:
            robot_pid = c.get("/api/robot/state").json()["process"]["pid"]
        # a second server on the same data directory while the first lives: refused, naming it
        second = subprocess.run(
            [sys.executable, "-m", "server.cli", "serve", "--data-dir", str(tmp_path / "data"),
             "--port", "0", "--viser-port", "0", "--mqtt-port", "0"],
            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), "FORKLIFT_ADMIN_TOKEN": TOKEN},
            capture_output=True, text=True, timeout=120,
        )
        assert second.returncode == 2, second.stdout + second.stderr
        assert f"process {first.pid} holds" in second.stderr and SERVER_LOCK in second.stderr
        assert not pid_gone(robot_pid)  # the refused server touched nothing
        os.kill(first.pid, signal.SIGKILL)
        first.wait_exit()
        wait_until(lambda: pid_gone(robot_pid), timeout=2.0, period=0.01, what="robot process gone")
    finally:
        first.stop()
    # the lock files the killed processes left behind do not block the next server
    again = ServeProcess(tmp_path / "data", sim_speed=5.0, backend="direct").start()
    try:
        started = lambda: any("console http://" in ln for ln in again.lines)  # noqa: E731
        wait_until(lambda: started() or again.proc.poll() is not None, timeout=120, what="next server")
        assert again.proc.poll() is None, "\n".join(again.lines)
    finally:
        again.stop()


def test_a_server_refuses_to_start_beside_a_live_robot_process(tmp_path):
    """E.g. a robot process of a server killed on a platform without the parent-death signal."""
    s = _settings(tmp_path)
    s.data_dir.mkdir(parents=True)
    holder = _lock_holder(s.data_dir / ROBOT_LOCK)
    try:
        with pytest.raises(LockHeld, match=rf"robot process is already running: process {holder.pid} holds"):
            Station(s, robot_target=FAKE_TARGET)
        assert not s.db_path.exists()  # refused before the database was opened
        # the same through `forklift serve`: exit code 2 and the message
        r = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--data-dir", str(s.data_dir),
                            "--port", "0", "--viser-port", "0", "--mqtt-port", "0", "--map", str(s.map)],
                           cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and f"process {holder.pid} holds" in r.stderr, r.stderr
    finally:
        holder.kill()
        holder.wait()
    st = Station(s, robot_target=FAKE_TARGET)  # the holder is dead: its lock file does not block
    st.stop()


def test_a_second_robot_process_refuses_to_start_while_one_holds_the_robot_lock(tmp_path):
    holder = _lock_holder(tmp_path / ROBOT_LOCK)
    sup = RobotSupervisor(object(), target=FAKE_TARGET, restart_delay_s=30.0, lock_dir=tmp_path)
    try:
        sup.start()
        wait_until(lambda: sup.deaths, timeout=60, what="the refused robot process' exit")
        assert sup.deaths[0]["exitcode"] == ROBOT_LOCKED_EXIT
        assert ROBOT_LOCK in sup.deaths[0]["reason"]
    finally:
        sup.stop()
        holder.kill()
        holder.wait()


IDLE_PARENT = """
import time
from server.supervisor import RobotSupervisor

def idle(config, commands, states):  # a robot process that never looks at its parent
    while True:
        time.sleep(1)

if __name__ == "__main__":
    sup = RobotSupervisor(None, target=idle)
    sup.start()
    print(sup.pid, flush=True)
    time.sleep(600)
"""


def test_the_kernel_kills_the_robot_process_with_its_server(tmp_path):
    """PR_SET_PDEATHSIG: even a robot process that never checks on its parent dies with it."""
    script = tmp_path / "idle_parent.py"
    script.write_text(IDLE_PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path,
                              env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, text=True)
    try:
        robot_pid = int(parent.stdout.readline())
        assert not pid_gone(robot_pid)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        wait_until(lambda: pid_gone(robot_pid), timeout=2.0, period=0.01, what="robot process gone")
    finally:
        parent.kill()


ORPHAN_PARENT = """
import multiprocessing as mp, sys
from robot.runtime.config import RuntimeConfig
from robot.runtime.process import run_robot_process

if __name__ == "__main__":
    ctx = mp.get_context("spawn")
    commands, states = ctx.Queue(), ctx.Queue()
    config = RuntimeConfig(map_yaml=sys.argv[1], sim=True, sim_speed=1.0, backend="can")
    child = ctx.Process(target=run_robot_process, args=(config, commands, states), daemon=True)
    child.start()
    states.get(timeout=300)  # the robot is up
    print(child.pid, flush=True)
    while True:
        states.get()
"""


def test_without_the_parent_death_signal_the_robot_loop_stops_the_drives_when_its_server_dies(tmp_path):
    """The guard for platforms without prctl: the real robot process started without
    ``die_with_parent`` notices its parent's death in its own loop, stops the drives and exits."""
    script = tmp_path / "parent.py"
    script.write_text(ORPHAN_PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(make_map(tmp_path))], cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": str(ROOT)},
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []  # the child writes to the stderr it shares with its parent: read it all
    reader = threading.Thread(target=lambda: err.extend(parent.stderr), daemon=True)
    reader.start()
    try:
        robot_pid = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        wait_until(lambda: pid_gone(robot_pid), timeout=2.0, period=0.01, what="orphaned robot process gone")
        reader.join(10)  # EOF: the child is gone
        said = f"robot process {robot_pid}: the server (pid {parent.pid}) is gone: stopping the drives"
        assert any(said in ln for ln in err), "".join(err)
    finally:
        parent.kill()


# --- finding 11: missions left by a dead server; health and state after a restart --------------
def test_missions_left_running_by_a_dead_server_end_with_every_step_terminal(tmp_path):
    s = _settings(tmp_path)
    s.data_dir.mkdir(parents=True)
    store = Store(s.db_path)  # the database as a server killed mid-mission leaves it
    ids = {}
    left = {"running": ["succeeded", "running", "pending"], "paused": ["running", "pending"],
            "queued": ["pending"]}
    for status, steps in left.items():
        mid = store.insert("missions", {"name": status, "status": status, "current_step": None, "reason": "",
                                        "run_id": None, "created_at": utcnow(), "created_by": "test",
                                        "started_at": None, "ended_at": None})
        for i, st in enumerate(steps):
            store.insert("mission_steps", {"mission_id": mid, "idx": i, "type": "wait",
                                           "params_json": json.dumps({"seconds": 1}), "status": st,
                                           "reason": "", "started_at": None, "ended_at": None})
        ids[status] = mid
    store.close()
    st = Station(s, robot_target=FAKE_TARGET)
    try:
        for status in ("running", "paused"):
            m = st.missions.get(ids[status])
            assert (m["status"], m["reason"]) == ("failed", "server stopped while it ran")
            steps = [(x["status"], x["reason"]) for x in m["steps"]]
            assert "running" not in [x["status"] for x in m["steps"]]
            assert ("failed", "server stopped while it ran") in steps
            assert all(x["ended_at"] for x in m["steps"] if x["status"] != "succeeded")
        assert [x["status"] for x in st.missions.get(ids["running"])["steps"]] == [
            "succeeded", "failed", "canceled"]
        assert [x["status"] for x in st.missions.get(ids["paused"])["steps"]] == ["failed", "canceled"]
        queued = st.missions.get(ids["queued"])  # a queued mission never started: it stays queued
        assert queued["status"] == "queued" and queued["steps"][0]["status"] == "pending"
    finally:
        st.stop()


def gated_fake_robot(config, commands, states) -> None:
    """The fake robot, held back until the gate file exists (a robot process still starting up)."""
    from fake_robot import run_fake_robot

    gate = Path(os.environ["FK_TEST_ROBOT_GATE"])
    while not gate.exists():
        time.sleep(0.02)
    run_fake_robot(config, commands, states)


def test_health_and_state_never_present_a_dead_process_snapshot_as_current(tmp_path, monkeypatch):
    gate = tmp_path / "gate"
    monkeypatch.setenv("FK_TEST_ROBOT_GATE", str(gate))  # inherited by the spawned robot process
    st = Station(_settings(tmp_path), robot_target=f"{__name__}:gated_fake_robot")
    st.start()
    api = SyncASGIClient(create_app(st, manage_station=False), ADMIN)
    try:
        # first start: process up, no state yet -> starting, 503
        r = api.get("/api/health")
        assert r.status_code == 503 and r.json()["status"] == "starting" and r.json()["robot_alive"]
        assert api.get("/api/robot/state").json()["available"] is False
        gate.touch()
        wait_until(lambda: api.get("/api/health").status_code == 200, what="first state")
        s = api.get("/api/robot/state").json()
        assert s["available"] is True and s["stale"] is False and s["stale_age_s"] is None
        # the robot process dies; the restarted one has not reported yet
        gate.unlink()
        old = st.supervisor.pid
        os.kill(old, signal.SIGKILL)
        wait_until(lambda: st.supervisor.alive and st.supervisor.pid != old, what="restarted process")
        r = api.get("/api/health")
        assert r.status_code == 503 and r.json()["status"] == "starting"
        assert r.json()["state_age_s"] < 5.0  # young enough that the old check said "ok"
        s = api.get("/api/robot/state").json()
        assert s["available"] is False and s["stale"] is True and s["stale_age_s"] > 0
        assert "robot_state_stale" in [e["code"] for e in s["errors"]]
        assert s["pose"] is not None  # the last thing known is still shown, as such
        gate.touch()
        wait_until(lambda: api.get("/api/health").status_code == 200, what="the new process' first state")
        s = api.get("/api/robot/state").json()
        assert s["available"] is True and s["stale"] is False
        assert "robot_state_stale" not in [e["code"] for e in s["errors"]]
    finally:
        api.close()
        st.stop()


def test_state_of_a_dead_process_is_marked_stale_while_it_is_down(tmp_path):
    st = Station(_settings(tmp_path, restart_delay_s=30.0), robot_target=FAKE_TARGET)
    st.start()
    api = SyncASGIClient(create_app(st, manage_station=False), ADMIN)
    try:
        st.supervisor.wait_for_state(timeout=60)
        os.kill(st.supervisor.pid, signal.SIGKILL)
        wait_until(lambda: st.supervisor.deaths, timeout=10, what="death noticed")
        time.sleep(0.2)
        s = api.get("/api/robot/state").json()
        assert s["available"] is False and s["stale"] is True and s["stale_age_s"] >= 0.2
        assert "robot_process_down" in [e["code"] for e in s["errors"]]
    finally:
        api.close()
        st.stop()
