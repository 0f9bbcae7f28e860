"""What GET /api/robot/state reports beside the pose: the battery, the global path only while
navigating, and the served JSON being the station's own state dict with each snapshot's arrays
encoded once; and the run's map recorded with a run. Over real HTTP (uvicorn on loopback), a real
SQLite file, the test-only fake robot process (tests/fake_robot.py)."""

from __future__ import annotations

import dataclasses
import json

import pytest
from server_support import fake_station_server, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with fake_station_server(tmp_path_factory.mktemp("robot_state")) as served:
        yield served


def state(client, full: bool = False) -> dict:
    return client.get(f"/api/robot/state?full={'true' if full else 'false'}").json()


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
