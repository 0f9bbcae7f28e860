"""Live mapping end to end: a real ``forklift serve`` subprocess (uvicorn, SQLite, the real robot
process with the simulated forklift, the 3-D view) on a room the robot maps by teleop over the API,
then the console in headless Chromium doing the same by its buttons. The built map is judged against the
simulator's true room, the robot's pose after the stop against its ground truth."""

from __future__ import annotations

import base64
import math
import time

import numpy as np
import pytest
from console_support import running_server, wait_for
from slam_support import ROOM_DRIVE, mapping_room, wall_distances

from robot.mapfile import load_map

SIM_SPEED = 8.0
# a server start, two mapping drives, a browser: ~40 s on a loaded host
pytestmark = [pytest.mark.slow, pytest.mark.integration, pytest.mark.browser]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("mapping_live")
    room = mapping_room(d)
    with running_server(d, sim_speed=SIM_SPEED, viser=True, map_yaml=room, backend="direct") as srv:
        srv.room, srv.folder = room, d
        yield srv


def drive(srv, plan, period_s: float = 0.03) -> None:
    """Teleop over the API: each (v, w) held for its robot seconds (by the states' robot clock, so a
    loaded host that cannot run the simulation at full speed drives the same path), re-sent well
    inside the deadman."""
    for (v, w), seconds in plan:
        end = srv.state()["stamp"] + seconds
        while srv.state()["stamp"] < end:
            r = srv.http.post("/api/robot/teleop", json={"v": v, "w": w})
            assert r.status_code == 200, r.text
            time.sleep(period_s)
    srv.http.post("/api/robot/teleop", json={"v": 0.0, "w": 0.0})


def maps(srv) -> list[str]:
    return sorted(m["name"] for m in srv.http.get("/api/maps").json())


def test_mapping_refusals_and_too_few_scans(server):
    h = server.http
    r = h.post("/api/mapping/stop", json={"name": "nothing"})
    assert r.status_code == 409 and "not active" in r.json()["detail"]
    assert h.post("/api/mapping/cancel").status_code == 409
    assert h.post("/api/robot/estop").status_code == 200
    r = h.post("/api/mapping/start")
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    assert h.post("/api/robot/reset").status_code == 200
    r = h.post("/api/mapping/start", json={"resolution": 0.05})
    assert r.status_code == 200, r.text
    assert r.json()["active"] is True
    r = h.post("/api/mapping/start")
    assert r.status_code == 409 and "already" in r.json()["detail"]
    # while mapping: no mission, no initial pose
    r = h.post("/api/robot/goal", json={"station": "start"})
    assert r.status_code == 409 and "mapping is active" in r.json()["detail"]
    r = h.post("/api/robot/initial-pose", json={"x": 2.0, "y": 2.0, "yaw": 0.0})
    assert r.status_code == 409 and "mapping is active" in r.json()["detail"]
    before = maps(server)
    r = h.post("/api/mapping/stop", json={"name": "stub"})
    assert r.status_code == 422 and "too few scans" in r.json()["detail"], r.text
    assert maps(server) == before and not (server.folder / "data" / "mapping" / "stub").exists()
    assert h.get("/api/mapping").json()["active"] is True, "a refused stop leaves mapping running"
    r = h.post("/api/mapping/cancel")
    assert r.status_code == 200, r.text
    s = h.get("/api/robot/state").json()
    assert s["mapping"]["active"] is False and s["map_yaml"].endswith("room.yaml")
    assert maps(server) == before


def test_a_teleop_drive_maps_the_room_and_the_robot_runs_on_the_new_map(server):
    h = server.http
    active_before = h.get("/api/robot/info").json()["map"]
    assert h.post("/api/mapping/start").status_code == 200
    drive(server, ROOM_DRIVE)
    prog = h.get("/api/mapping").json()
    assert prog["active"] and prog["nodes"] >= 15 and prog["scans"] > prog["nodes"]
    assert prog["free_area_m2"] > 30.0
    g = h.get("/api/mapping/grid").json()
    assert g["grid_version"] >= 1 and g["width"] * g["height"] == len(base64.b64decode(g["data"]))
    # the 3-D view shows the map being built (a view-only client: no ticket), not the room's map
    from test_viser_view import ViserClient, named

    viewer = ViserClient(server.viser_port)
    try:
        size = (g["width"] * g["resolution"], g["height"] * g["resolution"])
        def shown(ms):
            return any(math.isclose(m["props"]["render_width"], size[0])
                       and math.isclose(m["props"]["render_height"], size[1])
                       for m in named(ms, "ImageMessage", "/map"))

        viewer.pump_until(shown, timeout=15)
    finally:
        viewer.ws.close()
    assert size != (10.0, 7.0)
    r = h.post("/api/mapping/stop", json={"name": "room_mapped"})
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["map"] == "room_mapped" and out["version"] == 1 and out["note"].startswith("mapped on ")
    versions = h.get("/api/maps/room_mapped/versions").json()
    assert [v["version"] for v in versions] == [1] and versions[0]["note"] == out["note"]
    info = h.get("/api/robot/info").json()["map"]
    assert info == {"name": "room_mapped", "version": 1} and info != active_before
    # the robot runs on the stored copy and is localized there, against its ground truth
    s = h.get("/api/robot/state").json()
    assert "room_mapped-v1" in s["map_yaml"] and s["mapping"]["active"] is False
    time.sleep(0.5)
    s = h.get("/api/robot/state").json()
    assert s["localized"] and math.hypot(s["pose"]["x"] - s["sim_truth"]["x"],
                                         s["pose"]["y"] - s["sim_truth"]["y"]) < 0.05
    # the stored map is the true room (judged on the simulator's world, not the estimate)
    built = load_map(s["map_yaml"]).grid
    truth = load_map(server.room).grid
    d = wall_distances(built, truth)
    assert len(d) > 300 and np.mean(d <= 0.05) > 0.95
    assert np.mean(wall_distances(built, truth, 0, into_walls=True) > 0.05) < 0.002
    r = h.post("/api/mapping/stop", json={"name": "room_mapped"})
    assert r.status_code == 409  # stop without a start


def test_console_maps_by_hold_to_drive_and_opens_the_new_map_in_the_editor(server):
    """The one browser test: start on the Mapping page, hold a drive button (the robot turns on the
    spot, each 10 deg a map node), watch the growing map arrive, stop and save, and find the new map
    as version 1 in the editor."""
    from console_support import ADMIN, CHROMIUM, CHROMIUM_ARGS, shot
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            pg = browser.new_context(viewport={"width": 1440, "height": 1000}).new_page()
            errors: list[str] = []
            pg.on("pageerror", lambda e: errors.append(str(e)))
            pg.goto(server.url + "/#/mapping")
            pg.fill("#signin-token", ADMIN)
            pg.click("#signin-submit")
            pg.wait_for_selector("#view[data-view='mapping'] #btn-mapping-start:not([disabled])")
            assert pg.is_disabled("#btn-mapping-stop")
            yaw0 = server.state()["sim_truth"]["yaw"]
            pg.click("#btn-mapping-start")
            pg.wait_for_selector("#mapping-chip.info", timeout=15000)
            pg.hover("#drive-l")
            pg.mouse.down()
            try:
                wait_for(lambda: server.state()["mapping"]["nodes"] >= 14, 60, "map nodes while turning")
            finally:
                pg.mouse.up()
            truth = server.state()["sim_truth"]
            turned = abs(math.remainder(truth["yaw"] - yaw0, math.tau))
            assert turned > 0.5, "the held button turned the robot"
            # the deadman: released, the robot stands (in truth) within a second of robot time
            t = server.state()["stamp"]
            wait_for(lambda: server.state()["stamp"] > t + 1.0, 30, "a robot second")
            a = server.state()["sim_truth"]
            wait_for(lambda: server.state()["stamp"] > t + 2.0, 30, "another robot second")
            b = server.state()["sim_truth"]
            assert abs(math.remainder(b["yaw"] - a["yaw"], math.tau)) < 0.01 and math.hypot(
                b["x"] - a["x"], b["y"] - a["y"]) < 0.005
            # the growing map reached the page's map view
            shown = "document.querySelector('#mapping-map').mapView.grid?.grid_version || 0"
            wait_for(lambda: pg.evaluate(shown) >= 2, 20, "the growing map on the page")
            assert "map nodes" in pg.text_content("#mapping-progress")
            shot(pg, "mapping-live")
            pg.fill("#mapping-name", "console_room")
            pg.click("#btn-mapping-stop")
            pg.wait_for_function("location.hash === '#/editor?map=console_room'", timeout=30000)
            pg.wait_for_selector("#version-list .version[data-version='1']", timeout=15000)
            version = pg.text_content("#version-list .version[data-version='1']")
            assert "mapped on" in version and "active" in version
            assert pg.eval_on_selector("#editor-map", "s => s.value") == "console_room"
            shot(pg, "mapping-saved-in-editor")
            assert not errors, errors
        finally:
            browser.close()
    versions = server.http.get("/api/maps/console_room/versions").json()
    assert [v["version"] for v in versions] == [1]
    assert server.http.get("/api/robot/info").json()["map"] == {"name": "console_room", "version": 1}
