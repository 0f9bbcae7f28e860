"""REST of the route graph (stored per map version, migration 0003) and the fleet endpoints without a
master control; on the fake robot process, through httpx's ASGI transport."""

from __future__ import annotations

import pytest

from server.app import create_app
from tests.server_support import ADMIN, SyncASGIClient, fake_station, fake_station_settings


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with fake_station(**fake_station_settings(tmp_path_factory.mktemp("fleet_api"))) as station:
        c = SyncASGIClient(create_app(station), ADMIN)
        yield c, station
        c.close()


def test_route_graph_is_derived_once_edited_whole_and_reset(client):
    c, station = client
    name = station.maps.active()[1].name
    r = c.get(f"/api/maps/{name}/route-graph")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["derived"] is True and body["version"] == 1
    graph = body["graph"]
    assert set(station.maps.active()[1].stations) <= {n["id"] for n in graph["nodes"]}
    assert c.get(f"/api/maps/{name}/route-graph").json()["graph"] == graph  # stored, not re-derived
    # an edit: one edge slower; stored with the version, marked not derived
    graph["edges"][0]["max_speed_mps"] = 0.2
    r = c.request("PUT", f"/api/maps/{name}/route-graph", json=graph)
    assert r.status_code == 200, r.text
    got = c.get(f"/api/maps/{name}/route-graph?version=1").json()
    assert got["derived"] is False and got["graph"]["edges"][0]["max_speed_mps"] == 0.2
    # bad input: 422 naming the field, and the stored graph unchanged
    bad = dict(graph, edges=[dict(graph["edges"][0], start="nowhere")])
    r = c.request("PUT", f"/api/maps/{name}/route-graph", json=bad)
    assert r.status_code == 422 and "edges[0].start" in r.json()["detail"]
    off = dict(graph, nodes=[dict(graph["nodes"][0], x=500.0), *graph["nodes"][1:]])
    r = c.request("PUT", f"/api/maps/{name}/route-graph", json=off)
    assert r.status_code == 422 and "off the map" in r.json()["detail"]
    assert c.get(f"/api/maps/{name}/route-graph").json()["graph"]["edges"][0]["max_speed_mps"] == 0.2
    r = c.delete(f"/api/maps/{name}/route-graph")
    assert r.status_code == 200 and r.json()["derived"] is True
    assert r.json()["graph"]["edges"][0]["max_speed_mps"] != 0.2
    assert c.get(f"/api/maps/{name}/route-graph?version=9").status_code == 404
    rows = station.store.query("select action from audit where action like 'route_graph%'")
    assert [x["action"] for x in rows] == ["route_graph_edit", "route_graph_reset"]


def test_fleet_endpoints_say_when_no_master_control_runs(client):
    c, _ = client
    r = c.get("/api/fleet/traffic")
    assert r.status_code == 409 and "master control" in r.json()["detail"]
    r = c.post("/api/fleet/tasks", json={"legs": [{"goal": "start"}]})
    assert r.status_code == 409
