"""The station's live-mapping rules (server/mapping_service.py) on the in-process app and the fake
robot process, which answers StartMapping/StopMapping without mapping: cheap refusals the real
end-to-end test (tests/test_mapping_live.py) does not cover, each asserting nothing was stored."""

from __future__ import annotations

import pytest
from server_support import ADMIN, SyncASGIClient, fake_station, fake_station_settings, wait_until

from server.app import create_app

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    with fake_station(**fake_station_settings(tmp_path_factory.mktemp("mapping_rules"))) as st:
        yield st


@pytest.fixture(scope="module")
def clients(station):
    app = create_app(station, manage_station=False)
    admin = SyncASGIClient(app, ADMIN)
    tokens = {role: admin.post("/api/tokens", json={"name": role, "role": role}).json()["token"]
              for role in ("viewer", "operator")}
    out = {"admin": admin, **{role: SyncASGIClient(app, t) for role, t in tokens.items()}}
    yield out
    for c in out.values():
        c.close()


def test_start_is_refused_during_a_mission_and_for_viewers(station, clients):
    op = clients["operator"]
    assert clients["viewer"].post("/api/mapping/start").status_code == 403
    assert clients["viewer"].get("/api/mapping").json()["active"] is False
    r = op.post("/api/robot/goal", json={"station": "bay_1"})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    wait_until(lambda: station.missions.active_id == mid, 10, what="the mission running")
    r = op.post("/api/mapping/start")
    assert r.status_code == 409 and "mission" in r.json()["detail"]
    assert op.post(f"/api/missions/{mid}/cancel").status_code == 200
    wait_until(lambda: not station.missions.busy(), 10, what="the mission ended")
    assert op.get("/api/mapping").json()["active"] is False


def test_while_mapping_missions_poses_and_activation_are_refused_and_a_short_map_not_saved(station, clients):
    op, admin = clients["operator"], clients["admin"]
    maps_before = admin.get("/api/maps").json()
    r = op.post("/api/mapping/start", json={"resolution": 0.05})
    assert r.status_code == 200 and r.json()["active"] is True, r.text
    assert r.json()["started_by"] == "operator"
    assert op.post("/api/robot/goal", json={"station": "bay_1"}).status_code == 409
    assert op.post("/api/robot/initial-pose", json={"x": 2.0, "y": 2.0}).status_code == 409
    r = admin.post("/api/maps/test_station/activate")
    assert r.status_code == 409 and "mapping is active" in r.json()["detail"]
    # bad input: a name that is not allowed, one that is taken, too few scans: 422, nothing saved
    r = op.post("/api/mapping/stop", json={"name": "../etc"})
    assert r.status_code == 422 and "not allowed" in r.json()["detail"]
    r = op.post("/api/mapping/stop", json={"name": "test_station"})
    assert r.status_code == 422 and "exists already" in r.json()["detail"]
    r = op.post("/api/mapping/stop", json={"name": "short"})
    assert r.status_code == 422 and "too few scans" in r.json()["detail"]
    assert r.json()["detail"].startswith("map not saved")
    assert admin.get("/api/maps").json() == maps_before
    assert not (station.settings.data_dir / "mapping" / "short").exists()
    assert op.get("/api/mapping").json()["active"] is True, "mapping goes on after a refused stop"
    assert op.get("/api/mapping/grid").status_code == 404  # the fake publishes no grid
    r = op.post("/api/mapping/cancel")
    assert r.status_code == 200 and r.json()["mapping"]["active"] is False
    assert op.post("/api/mapping/cancel").status_code == 409
    assert op.post("/api/mapping/stop").status_code == 409
    assert admin.get("/api/maps").json() == maps_before
    actions = [a["action"] for a in admin.get("/api/audit").json()]
    assert "mapping_start" in actions and "mapping_cancel" in actions


def test_bad_resolution_is_422(clients):
    r = clients["operator"].post("/api/mapping/start", json={"resolution": 5.0})
    assert r.status_code == 422
    assert clients["operator"].get("/api/mapping").json()["active"] is False
