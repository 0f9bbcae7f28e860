"""Test helpers for the server tests: a small station map on disk and a started station + app."""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, OccupancyGrid
from robot.mapfile import MapBundle, save_map

ADMIN = "test-admin-token-0123456789"
FAKE_TARGET = "fake_robot:run_fake_robot"


def make_map(folder: Path, name: str = "test_station") -> Path:
    """A 10 m x 8 m walled room with stations start, bay_1, bay_2 (a real ROS map on disk)."""
    grid = OccupancyGrid.empty(10.0, 8.0, 0.05)
    grid.data[:2, :] = OCCUPIED
    grid.data[-2:, :] = OCCUPIED
    grid.data[:, :2] = OCCUPIED
    grid.data[:, -2:] = OCCUPIED
    bundle = MapBundle(
        grid=grid,
        name=name,
        stations={
            "start": Pose2D(2.0, 2.0, 0.0),
            "bay_1": Pose2D(5.0, 2.0, 0.0),
            "bay_2": Pose2D(5.0, 5.0, math.pi / 2),
        },
    )
    return save_map(bundle, folder / f"{name}.yaml")


def fake_station_settings(folder: Path) -> dict:
    """Settings for a station on the fake robot (fast restarts, no 3-D view) in ``folder``."""
    return {"data_dir": folder / "data", "map": make_map(folder), "viser_port": 0, "admin_token": ADMIN,
            "sim_speed": 20.0, "restart_delay_s": 0.2}


def wait_until(predicate, timeout: float = 30.0, period: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last value {last!r})")


def auth(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


__all__ = [
    "ADMIN",
    "FAKE_TARGET",
    "SyncASGIClient",
    "auth",
    "fake_station",
    "fake_station_server",
    "fake_station_settings",
    "free_port",
    "make_map",
    "np",
    "station_server",
    "wait_until",
]


class SyncASGIClient:
    """httpx's ASGI transport (in-process, no sockets) behind a synchronous facade for plain tests."""

    def __init__(self, app, token: str | None = ADMIN, client: tuple[str, int] = ("127.0.0.1", 123)) -> None:
        import asyncio

        import httpx

        self._loop = asyncio.new_event_loop()
        headers = auth(token) if token else {}
        self._client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app, client=client), base_url="http://station",
                                         headers=headers, timeout=30.0)

    def request(self, method: str, url: str, **kw):
        return self._loop.run_until_complete(self._client.request(method, url, **kw))

    def get(self, url: str, **kw):
        return self.request("GET", url, **kw)

    def post(self, url: str, **kw):
        return self.request("POST", url, **kw)

    def delete(self, url: str, **kw):
        return self.request("DELETE", url, **kw)

    def close(self) -> None:
        self._loop.run_until_complete(self._client.aclose())
        self._loop.close()


def free_port() -> int:
    """A loopback TCP port nobody listens on right now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def fake_station(**settings_kw):
    """A started ``Station`` on the fake robot process (``Settings(**settings_kw)``), stopped after;
    yields it once the robot has sent its first state."""
    from server.settings import Settings
    from server.station import Station

    station = Station(Settings(**settings_kw), robot_target=FAKE_TARGET)
    station.start()
    try:
        station.supervisor.wait_for_state(timeout=60)
        yield station
    finally:
        station.stop()


@contextmanager
def station_server(settings_kw: dict, robot_target: str | None = None):
    """A real uvicorn server on loopback around a ``Station`` built from ``Settings(**settings_kw)``.

    Yields ``(station, port)``; ``robot_target`` picks a test robot process (default: the real one).
    """
    import threading

    import uvicorn

    from server.app import create_app
    from server.settings import Settings
    from server.station import Station

    port = free_port()
    extra = {"robot_target": robot_target} if robot_target else {}
    station = Station(Settings(port=port, **settings_kw), **extra)
    config = uvicorn.Config(create_app(station), host="127.0.0.1", port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        wait_until(lambda: server.started, timeout=30, what="uvicorn started")
        yield station, port
    finally:
        server.should_exit = True
        thread.join(30)


@contextmanager
def fake_station_server(folder: Path):
    """``station_server`` on the fake robot in ``folder`` (``fake_station_settings``), once the robot
    has sent its first state: yields ``(station, client, port)``, ``client`` an admin ``httpx.Client``
    on it. The module-scoped server of the API and console tests that need no navigation stack."""
    import httpx

    with station_server(fake_station_settings(folder), FAKE_TARGET) as (station, port):
        station.supervisor.wait_for_state(timeout=60)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=30) as client:
            yield station, client, port
