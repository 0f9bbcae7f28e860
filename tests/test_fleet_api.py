"""REST of the route graph (stored per map version, migration 0003) and the fleet endpoints without a
master control; on the fake robot process, through httpx's ASGI transport."""

from __future__ import annotations

import pytest

from server.app import create_app
from tests.server_support import ADMIN, SyncASGIClient, fake_station, fake_station_settings

pytestmark = pytest.mark.integration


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


def test_with_several_forklifts_the_server_runs_the_master_control(tmp_path):
    """``robots`` > 1: the master control runs on the active map's route graph and the vehicles'
    broker; tasks are refused with a reason when their goal is not on the graph. (The fake robot
    processes are no VDA 5050 vehicles, so no forklift shows up: the real ones are in
    tests/test_fleet_head_on.py.)"""
    from server.mqtt_broker import EmbeddedBroker
    from tests.server_support import free_port

    broker = EmbeddedBroker(free_port())
    broker.start()
    try:
        kw = dict(fake_station_settings(tmp_path), robots=2, mqtt_url=broker.url,
                  fleet_starts="start;4.0,2.0,0.0")
        with fake_station(**kw) as station:
            c = SyncASGIClient(create_app(station), ADMIN)
            try:
                r = c.get("/api/fleet/traffic")
                assert r.status_code == 200, r.text
                assert r.json()["vehicles"] == {} and r.json()["deadlocks"] == 0
                assert station.fleet_master.graph.nodes.keys() >= {"start", "bay_1", "bay_2"}
                r = c.post("/api/fleet/tasks", json={"legs": [{"goal": "bay_1", "action": "pick"}]})
                assert r.status_code == 201, r.text
                task = r.json()
                assert task["status"] == "queued" and task["legs"] == [{"goal": "bay_1", "actions": ["pick"]}]
                r = c.post("/api/fleet/tasks", json={"legs": [{"goal": "nowhere"}]})
                assert r.status_code == 422 and "nowhere" in r.json()["detail"]
                r = c.post(f"/api/fleet/tasks/{task['id']}/cancel")
                assert r.status_code == 200 and r.json()["status"] == "canceled"
                assert c.post("/api/fleet/tasks/t999/cancel").status_code == 404
            finally:
                c.close()
    finally:
        broker.stop()
