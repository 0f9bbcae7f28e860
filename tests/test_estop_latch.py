"""The e-stop wins over a crashing robot process: a restart never releases it, and pressing it while
the process is down still fails the mission, holds the queue and reaches the restarted process."""

from __future__ import annotations

import os
import signal

import pytest
from server_support import ADMIN, SyncASGIClient, fake_station, fake_station_settings, wait_until

from server.app import create_app

pytestmark = pytest.mark.integration


@pytest.fixture
def station(tmp_path):
    with fake_station(**fake_station_settings(tmp_path)) as st:
        yield st


@pytest.fixture
def client(station):
    c = SyncASGIClient(create_app(station, manage_station=False), ADMIN)
    yield c
    c.close()


def kill_robot(station) -> int:
    pid, restarts = station.supervisor.pid, station.supervisor.restarts
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: station.supervisor.restarts == restarts + 1 and station.supervisor.alive,
               timeout=30, what="robot restarted")
    return pid


def test_a_robot_process_restarted_during_an_estop_comes_back_estopped(station, client):
    assert client.post("/api/robot/estop").json()["delivered"] is True
    station.supervisor.wait_for_state(lambda s: s.estop, timeout=20)
    old = kill_robot(station)
    s = station.supervisor.wait_for_state(lambda s: station.supervisor.pid != old and s.stamp > 0, timeout=30)
    s = station.supervisor.wait_for_state(lambda s: s.estop, timeout=10)  # the re-sent e-stop reached it
    assert s.estop
    assert client.post("/api/robot/reset").status_code == 200
    station.supervisor.wait_for_state(lambda s: not s.estop, timeout=20)
    kill_robot(station)  # released: a later restart does not e-stop the robot again
    station.supervisor.wait_for_state(lambda s: s.stamp > 0.5, timeout=30)
    assert not station.supervisor.latest().estop


def test_estop_pressed_while_the_robot_process_is_down_is_latched_and_applied(station, client):
    r = client.post("/api/missions", json={"steps": [{"type": "wait", "seconds": 60}]})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    wait_until(lambda: client.get(f"/api/missions/{mid}").json()["status"] == "running", what="mission runs")
    station.supervisor.restart_delay_s = 3.0  # a window in which the process is down
    os.kill(station.supervisor.pid, signal.SIGKILL)
    wait_until(lambda: not station.supervisor.alive, timeout=10, what="robot process down")
    r = client.post("/api/robot/estop")
    assert r.status_code == 200 and r.json()["delivered"] is False
    assert client.get("/api/robot/state").json()["queue_resume_required"] is True
    wait_until(lambda: station.supervisor.alive, timeout=30, what="robot restarted")
    s = station.supervisor.wait_for_state(lambda s: s.estop, timeout=20)
    assert s.estop
    assert client.get(f"/api/missions/{mid}").json()["status"] == "failed"
