"""The live WebSocket (/api/ws): mission changes pushed as they happen, and a socket whose token is
revoked closed with 4401. Over a real WebSocket to uvicorn on loopback with the test-only fake robot
process (tests/fake_robot.py)."""

from __future__ import annotations

import json
import time

import pytest
from server_support import ADMIN, fake_station_server
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with fake_station_server(tmp_path_factory.mktemp("api_websocket")) as served:
        yield served


def token(client, role: str, name: str) -> tuple[int, str]:
    r = client.post("/api/tokens", json={"name": name, "role": role})
    assert r.status_code == 201, r.text
    return r.json()["id"], r.json()["token"]


# --- WebSocket ----------------------------------------------------------------------------------
def test_websocket_pushes_mission_changes(srv):
    _, client, port = srv
    with connect(f"ws://127.0.0.1:{port}/api/ws?token={ADMIN}&full=false", open_timeout=10) as ws:
        first = json.loads(ws.recv(timeout=10))
        assert first["type"] == "state"
        r = client.post(
            "/api/missions",
            json={"steps": [{"type": "navigate", "station": "bay_1"}, {"type": "wait", "seconds": 10}]},
        )
        mid = r.json()["id"]
        seen: list[tuple[str, int | None, str]] = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            msg = json.loads(ws.recv(timeout=10))
            if msg["type"] != "missions":
                continue
            for m in msg["missions"]:
                if m["id"] == mid:
                    seen.append((m["status"], m["current_step"], m["steps"][-1]["status"]))
            if seen and seen[-1][0] == "succeeded":
                break
    # changes closer together than one 0.1 s cycle come as one message (queued -> running does)
    statuses = [s[0] for s in seen]
    assert statuses[-1] == "succeeded" and "running" in statuses
    assert ("running", 1, "running") in seen  # the step change was pushed too (10 s wait = 0.5 s wall)
    assert seen[-1][2] == "succeeded"


def test_websocket_of_a_revoked_token_is_closed(srv):
    _, client, port = srv
    tid, tok = token(client, "viewer", "ws-revoked")
    with connect(f"ws://127.0.0.1:{port}/api/ws?token={tok}&full=false", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "state"
        assert client.delete(f"/api/tokens/{tid}").status_code == 200
        with pytest.raises(ConnectionClosed) as closed:
            for _ in range(100):  # 10 s of state messages at 10 Hz at most
                ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
