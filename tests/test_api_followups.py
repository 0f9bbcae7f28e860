"""Battery, error acknowledgement and timestamps, the run's map, the path only while navigating, and
the WebSocket's mission pushes and revoked-token close: over real HTTP and a real WebSocket
(uvicorn on loopback), a real SQLite file, the test-only fake robot process (tests/fake_robot.py)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time

import httpx
import pytest
from server_support import ADMIN, FAKE_TARGET, auth, fake_station_settings, station_server, wait_until
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.errors import ErrorBook


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    settings = fake_station_settings(tmp_path_factory.mktemp("followups"))
    with station_server(settings, FAKE_TARGET) as (station, port):
        station.supervisor.wait_for_state(timeout=60)
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=30)
        yield station, client, port
        client.close()


def state(client, full: bool = False) -> dict:
    return client.get(f"/api/robot/state?full={'true' if full else 'false'}").json()


def press_estop(client, what: str) -> dict:
    """E-stop, then the robot state once it shows the e-stop and its error."""
    assert client.post("/api/robot/estop").status_code == 200
    return wait_until(
        lambda: (x := state(client))["estop"] and "estop_active" in [e["code"] for e in x["errors"]] and x,
        timeout=10,
        what=what,
    )


def token(client, role: str, name: str) -> tuple[int, str]:
    r = client.post("/api/tokens", json={"name": name, "role": role})
    assert r.status_code == 201, r.text
    return r.json()["id"], r.json()["token"]


def run_mission(client, steps: list[dict]) -> dict:
    r = client.post("/api/missions", json={"steps": steps})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    return wait_until(
        lambda: (m := client.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and m,
        timeout=30,
        what=f"mission {mid} done",
    )


# --- battery ------------------------------------------------------------------------------------
def test_battery_state_is_reported_and_drains_while_driving(srv):
    _, client, _ = srv
    before = state(client)["battery_state"]
    assert before["charging"] is False and 0.0 < before["battery_charge"] <= 80.0
    m = run_mission(client, [{"type": "navigate", "station": "bay_2"}])
    assert m["status"] == "succeeded"
    after = state(client)["battery_state"]
    assert after["battery_charge"] < before["battery_charge"]


def test_battery_not_measured_is_null(srv, monkeypatch):
    station, _, _ = srv
    s0 = station.supervisor.latest()
    blank = dataclasses.replace(s0, battery_charge=None, charging=False)  # the interface's defaults
    monkeypatch.setattr(station.supervisor, "latest", lambda: blank)
    assert station.state_dict()["battery_state"] == {"battery_charge": None, "charging": False}
    monkeypatch.setattr(station.supervisor, "latest", lambda: dataclasses.replace(s0, charging=True))
    assert station.state_dict()["battery_state"]["charging"] is True


# --- the run's map ------------------------------------------------------------------------------
def test_run_carries_the_map_name_and_version(srv):
    _, client, _ = srv
    m = run_mission(client, [{"type": "wait", "seconds": 0.2}])
    run = client.get(f"/api/runs/{m['run_id']}").json()
    active = client.get("/api/robot/info").json()["map"]
    assert run["map"] == {"name": active["name"], "version": active["version"]}
    versions = client.get(f"/api/maps/{active['name']}/versions").json()
    assert next(v["id"] for v in versions if v["version"] == active["version"]) == run["map_version_id"]


# --- the global path ----------------------------------------------------------------------------
def test_global_path_only_while_navigating(srv):
    station, client, _ = srv
    r = client.post("/api/missions", json={"steps": [{"type": "navigate", "station": "start"}]})
    mid = r.json()["id"]
    s = wait_until(
        lambda: (x := state(client, full=True))["navigation"]["state"] == "following" and x,
        timeout=20,
        what="following",
    )
    assert len(s["global_path"]) >= 2
    wait_until(lambda: client.get(f"/api/missions/{mid}").json()["status"] == "succeeded", timeout=30)
    s = state(client, full=True)
    assert s["navigation"]["state"] == "succeeded"
    assert station.supervisor.latest().global_path is not None  # the robot still holds it ...
    assert s["global_path"] is None  # ... the station does not show a finished plan


# --- errors -------------------------------------------------------------------------------------
def test_errors_have_timestamps_and_are_acknowledged_apart_from_the_estop(srv):
    _, client, _ = srv
    _, op = token(client, "operator", "op-errors")
    _, viewer = token(client, "viewer", "viewer-errors")
    opc = {"Authorization": f"Bearer {op}"}
    t_before = dt.datetime.now(dt.UTC)
    s = press_estop(client, "estop error")
    e = next(e for e in s["errors"] if e["code"] == "estop_active")
    since = dt.datetime.fromisoformat(e["since"])
    assert since >= t_before - dt.timedelta(seconds=1)
    assert e["since_robot_t"] is not None and e["since_robot_t"] <= s["stamp"]
    assert e["acknowledged"] is False
    fake = next(e for e in s["errors"] if e["code"] == "fake_map")
    assert dt.datetime.fromisoformat(fake["since"]) < since  # open since the robot started

    r = client.post("/api/robot/errors/clear", headers={"Authorization": f"Bearer {viewer}"})
    assert r.status_code == 403
    r = client.post("/api/robot/errors/clear", headers=opc, json={"codes": ["no_such_code"]})
    assert r.status_code == 422 and "no_such_code" in r.json()["detail"]
    r = client.post("/api/robot/errors/clear", headers=opc, json={"codes": ["estop_active"]})
    assert r.status_code == 200 and r.json()["acknowledged"] == ["estop_active"]

    s = state(client)
    assert s["estop"] is True  # acknowledging is not releasing
    assert [e["code"] for e in s["errors"]] == ["fake_map"]
    assert [e["code"] for e in s["acknowledged_errors"]] == ["estop_active"]
    assert s["acknowledged_errors"][0]["since"] == e["since"]

    assert client.post("/api/robot/reset", headers=opc).status_code == 200
    wait_until(lambda: not state(client)["estop"], timeout=10, what="estop released")
    wait_until(lambda: not state(client)["acknowledged_errors"], timeout=10, what="occurrence ended")
    time.sleep(0.05)
    s = press_estop(client, "the estop error again, unacknowledged")
    again = next(e for e in s["errors"] if e["code"] == "estop_active")
    assert again["acknowledged"] is False and again["since"] > e["since"]
    # no codes: everything listed
    r = client.post("/api/robot/errors/clear", headers=opc)
    assert r.json()["acknowledged"] == ["estop_active", "fake_map"]
    assert state(client)["errors"] == []
    assert client.post("/api/robot/reset", headers=opc).status_code == 200
    wait_until(lambda: not state(client)["estop"], timeout=10, what="estop released")
    audit = client.get("/api/audit").json()
    rows = audit if isinstance(audit, list) else audit["rows"]
    assert any(r["action"] == "errors_clear" and r["who"] == "op-errors" for r in rows)
    assert client.post("/api/missions/resume-queue", headers=opc).status_code == 200  # held since the e-stop


def test_fatal_errors_stay_listed_when_acknowledged():
    book = ErrorBook()
    book.observe("robot", ["drive_fault", "low_score"], robot_t=3.0)
    assert book.acknowledge() == ["drive_fault", "low_score"]
    listed, acked = book.annotate(
        "robot",
        [
            {"code": "drive_fault", "message": "m", "level": "fatal"},
            {"code": "low_score", "message": "m", "level": "warning"},
        ],
    )
    assert [(e["code"], e["acknowledged"]) for e in listed] == [("drive_fault", True)]
    assert [e["code"] for e in acked] == ["low_score"]
    assert listed[0]["since_robot_t"] == 3.0
    book.observe("robot", ["drive_fault"], robot_t=4.0)
    book.observe("robot", ["drive_fault", "low_score"], robot_t=5.0)
    listed, acked = book.annotate("robot", [{"code": "low_score", "message": "m", "level": "warning"}])
    assert acked == [] and listed[0]["acknowledged"] is False and listed[0]["since_robot_t"] == 5.0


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


# --- the state as served ------------------------------------------------------------------------
def test_served_state_is_the_state_dict_with_the_arrays_encoded_once_per_snapshot(srv, monkeypatch):
    """GET /api/robot/state is the station's own JSON (not FastAPI's encoder): the same content as
    ``state_dict``, a JSON content type, and the arrays of one snapshot encoded once whoever asks."""
    station, client, _ = srv
    r = client.get("/api/robot/state?full=true")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    served = r.json()
    assert {"scan_points", "global_path", "local_path", "particles", "pose", "process"} <= served.keys()
    s = station.supervisor.latest()
    monkeypatch.setattr(station.supervisor, "latest", lambda: s)  # one snapshot for the comparison
    assert station._arrays(s)[1] is station._arrays(s)[1]  # cached per snapshot, not re-encoded
    for full in (False, True):
        got = json.loads(station.state_json(full=full))
        want = json.loads(json.dumps(station.state_dict(full=full)))
        for d in (want, got):  # these change from one call to the next
            d["process"].pop("state_age_s")
            d.pop("stale_age_s", None)
        assert got == want
        assert ("scan_points" in got) is full and got["pose"]["x"] == s.pose.x
