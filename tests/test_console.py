"""The operator console end to end: real headless Chromium (Playwright) against a real ``forklift
serve`` on loopback with the simulated forklift in fast simulation.

The tests run in file order on one server and one browser page, as an operator's shift would:
sign in, set the initial pose by press-and-drag, send a goal by drag and see the robot arrive,
edit the map and save a version, compose and run a two-step mission (pausing and resuming it),
find the run in history, drive by keyboard with the deadman, press the e-stop. Each test also runs
alone (``pytest tests/test_console.py::test_run_in_history``): it signs in and opens its own view,
and the history test runs its mission through the API when the composing test did not run. What the robot did
is checked on the server (``sim_truth``, the audit log, missions, runs), never by reading the UI
back. Screenshots of each view go to artifacts/screenshots/.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import httpx
import pytest
from console_support import ADMIN, CHROMIUM, CHROMIUM_ARGS, running_server, shot, wait_for

playwright_api = pytest.importorskip("playwright.sync_api")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]

START = (3.0, 7.5, 0.0)  # the service-station map's start station (the simulator's true start)
GOAL = (4.6, 7.5, 0.0)  # straight ahead, inside the bay apron
SIM_SPEED = 6.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("console"), sim_speed=SIM_SPEED, viser=True) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(browser, server):
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    pg = ctx.new_page()
    watch_errors(pg)
    yield pg
    ctx.close()


# --- helpers --------------------------------------------------------------------------------
def watch_errors(pg) -> None:
    """Collect uncaught exceptions, console errors and error toasts (failed async work) of a page."""
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(f"exception: {e}"))
    # a 404 from feature detection (GET /api/robot/info on servers without it) is expected
    pg.on(
        "console",
        lambda m: (
            m.type == "error"
            and "Failed to load resource" not in m.text
            and pg.errors.append(f"console: {m.text}")
        ),
    )


def error_toasts(pg) -> list[str]:
    return pg.locator(".toast.bad").all_text_contents()


def to_page(page, box: str, x: float, y: float) -> tuple[float, float]:
    """Page coordinates of the world point (x, y) on the map canvas inside ``box``."""
    return tuple(
        page.evaluate(
            """([sel, x, y]) => { const v = document.querySelector(sel).mapView;
                 const r = v.canvas.getBoundingClientRect(); const [sx, sy] = v.toScreen(x, y);
                 return [r.left + sx, r.top + sy]; }""",
            [box, x, y],
        )
    )


def wait_map(page, box: str) -> None:
    page.wait_for_function(f"document.querySelector('{box}')?.mapView?.grid != null", timeout=15000)


def drag_pose(page, box: str, x: float, y: float, yaw: float, length: float = 1.0) -> None:
    """Press at (x, y), drag towards ``yaw``, release: RViz's pose gesture."""
    x0, y0 = to_page(page, box, x, y)
    x1, y1 = to_page(page, box, x + length * math.cos(yaw), y + length * math.sin(yaw))
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=4)
    page.mouse.move(x1, y1, steps=4)
    page.mouse.up()


def last_audit(server, action: str) -> dict:
    rows = [r for r in server.http.get("/api/audit").json() if r["action"] == action]
    return json.loads(rows[0]["detail_json"]) if rows else {}


def sign_in(page) -> None:
    """Sign the page in as admin unless it already is (the token stays in the tab's session)."""
    page.wait_for_selector("#signin:not([hidden]), #shell:not([hidden])")
    if page.is_visible("#signin"):
        page.fill("#signin-token", ADMIN)
        page.click("#signin-submit")
        page.wait_for_selector("#shell:not([hidden])")


def goto(page, server, view: str) -> None:
    page.goto(f"{server.url}/#/{view}")
    sign_in(page)
    page.wait_for_selector(f"#view[data-view='{view}']")


def dist(a: dict, b: tuple) -> float:
    return math.hypot(a["x"] - b[0], a["y"] - b[1])


# --- the shift --------------------------------------------------------------------------------
def test_sign_in_with_token_and_role(page, server):
    page.goto(server.url + "/")
    page.wait_for_selector("#signin:not([hidden])")
    shot(page, "01_signin")
    page.fill("#signin-token", "not-a-valid-token-at-all")
    page.click("#signin-submit")
    page.wait_for_function("document.getElementById('signin-error').textContent.length > 0")
    assert "unknown" in page.text_content("#signin-error")
    assert page.is_hidden("#shell")

    page.fill("#signin-token", ADMIN)
    page.click("#signin-submit")
    page.wait_for_selector("#shell:not([hidden])")
    assert page.text_content("#user-role") == "admin"
    page.wait_for_selector("#chip-conn.ok")  # the live WebSocket is up
    page.wait_for_selector("#kpi-loc")
    assert "Localized" in page.text_content("#kpi-loc")
    assert page.is_visible("#btn-estop")
    # the 3-D view link points at the server's viser port
    href = page.get_attribute("#link-3d", "href")
    assert href == f"http://127.0.0.1:{server.viser_port}/"
    assert httpx.get(href, timeout=10).status_code == 200  # and the 3-D view answers there
    wait_map(page, "#view .mapbox")
    time.sleep(0.5)
    shot(page, "02_dashboard")
    assert not page.errors, page.errors


def test_set_initial_pose_by_drag(page, server):
    # knock the estimate off first (through the API), so that only the drag can put it back; far
    # enough (4 m) that the robot's scan matching of an initial pose cannot pull it back itself
    truth = server.state()["sim_truth"]
    r = server.http.post("/api/robot/initial-pose", json={"x": truth["x"] + 4.0, "y": truth["y"], "yaw": 0.6})
    assert r.status_code == 200, r.text
    wait_for(lambda: dist(server.state()["pose"], (truth["x"], truth["y"])) > 1.0, 20, "estimate moved off")

    goto(page, server, "map")
    wait_map(page, "#live-map")
    truth = server.state()["sim_truth"]
    page.click("#tool-pose")
    drag_pose(page, "#live-map", truth["x"], truth["y"], truth["yaw"])
    page.wait_for_function("document.querySelector('#tool-pan').classList.contains('active')")

    sent = last_audit(server, "initial_pose")
    assert math.hypot(sent["x"] - truth["x"], sent["y"] - truth["y"]) < 0.06, sent  # a pixel or two
    assert abs(math.remainder(sent["yaw"] - truth["yaw"], math.tau)) < 0.08, sent
    s = wait_for(
        lambda: (
            (s := server.state())["localized"]
            and dist(s["pose"], (s["sim_truth"]["x"], s["sim_truth"]["y"])) < 0.1
            and s
        ),
        20,
        "the estimate to sit on the ground truth",
    )
    assert abs(math.remainder(s["pose"]["yaw"] - s["sim_truth"]["yaw"], math.tau)) < 0.1
    shot(page, "03_live_map_pose_set")


def test_goal_by_drag_and_robot_arrives(page, server):
    goto(page, server, "map")
    wait_map(page, "#live-map")
    n_before = len(server.http.get("/api/missions").json())
    page.click("#tool-goal")
    drag_pose(page, "#live-map", GOAL[0], GOAL[1], GOAL[2])
    missions = wait_for(
        lambda: (m := server.http.get("/api/missions").json()) and len(m) > n_before and m, 10, "goal mission"
    )
    goal = missions[0]["steps"][0]["goal"]
    assert math.hypot(goal["x"] - GOAL[0], goal["y"] - GOAL[1]) < 0.06, goal
    mid = missions[0]["id"]
    page.wait_for_function(
        "document.getElementById('chip-mission').textContent.includes('mission #')", timeout=20000
    )
    time.sleep(0.6)
    shot(page, "04_live_map_driving")
    m = wait_for(
        lambda: (
            (m := server.http.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and m
        ),
        90,
        "the goal mission to end",
    )
    assert m["status"] == "succeeded", (m["reason"], m["steps"])
    truth = server.state()["sim_truth"]  # the simulator's ground truth, not the estimate
    assert math.hypot(truth["x"] - goal["x"], truth["y"] - goal["y"]) < 0.10, truth
    assert abs(math.remainder(truth["yaw"] - goal["yaw"], math.tau)) < 0.10, truth
    shot(page, "05_live_map_arrived")


def test_live_map_pan_and_zoom(page, server):
    goto(page, server, "map")
    wait_map(page, "#live-map")
    view = "document.querySelector('#live-map').mapView"
    before = page.evaluate(f"[{view}.scale, {view}.cx, {view}.cy]")
    cx, cy = to_page(page, "#live-map", before[1], before[2])
    page.mouse.move(cx, cy)
    page.mouse.wheel(0, -400)  # zoom in about the cursor
    page.wait_for_function(f"{view}.scale > {before[0] * 1.3}")
    scale = page.evaluate(f"{view}.scale")
    page.mouse.down()  # pan: drag 100 px to the right moves the view centre 100/scale m left
    page.mouse.move(cx + 100, cy, steps=5)
    page.mouse.up()
    after = page.evaluate(f"[{view}.scale, {view}.cx, {view}.cy]")
    assert after[1] == pytest.approx(before[1] - 100 / scale, abs=0.05)
    assert after[2] == pytest.approx(before[2], abs=0.05)
    page.click("button:has-text('Fit')")
    assert page.evaluate(f"{view}.scale") == pytest.approx(before[0], rel=1e-6)


def test_edit_map_and_save_version(page, server):
    name = server.http.get("/api/maps").json()[0]["name"]
    before = server.http.get(f"/api/maps/{name}").json()
    goto(page, server, "editor")
    wait_map(page, "#view .mapbox")
    box = "#view .mapbox"

    # pen: a short wall of occupied cells in open floor
    page.click("#tool-pen")
    page.select_option("#pen-value", "occupied")
    x0, y0 = to_page(page, box, 17.0, 2.0)
    x1, y1 = to_page(page, box, 18.5, 2.0)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=12)
    page.mouse.up()
    # eraser over the stroke's last part
    page.click("#tool-eraser")
    page.mouse.move(*to_page(page, box, 18.0, 2.0))
    page.mouse.down()
    page.mouse.move(*to_page(page, box, 18.7, 2.0), steps=6)
    page.mouse.up()
    # a speed zone, closed with Enter
    page.click("#tool-polygon")
    page.select_option("#poly-action", "speed")
    page.fill("#zone-name", "ui_slow")
    page.fill("#zone-speed", "0.4")
    for px, py in ((19.0, 1.0), (21.0, 1.0), (20.0, 2.5)):
        page.mouse.click(*to_page(page, box, px, py))
    page.keyboard.press("Enter")
    page.wait_for_selector("#zone-list tr[data-name='ui_slow']")
    # delete an existing station from the list
    page.click("#station-list tr[data-name='charger']")
    page.click("#btn-station-delete")
    page.wait_for_selector("#station-list tr[data-name='charger']", state="detached")
    # a keep-out polygon
    page.click("#tool-polygon")
    page.select_option("#poly-action", "keepout")
    page.fill("#zone-name", "ui_keepout")
    for px, py in ((16.5, 12.0), (18.5, 12.0), (18.5, 13.5), (16.5, 13.5), (16.5, 12.0)):
        page.mouse.click(*to_page(page, box, px, py))
    page.wait_for_selector("#zone-list tr[data-name='ui_keepout']")
    # a station placed by press-and-drag (position, then heading), then renamed
    page.click("#tool-station")
    sx, sy = to_page(page, box, 17.5, 9.0)
    ex, ey = to_page(page, box, 17.5, 10.0)
    page.mouse.move(sx, sy)
    page.mouse.down()
    page.mouse.move(ex, ey, steps=6)
    page.mouse.up()
    page.fill("#station-name", "ui_station")
    page.click("#btn-station-apply")
    page.wait_for_selector("#station-list tr[data-name='ui_station']")
    # undo the rename and redo it
    page.click("#btn-undo")
    page.wait_for_selector("#station-list tr[data-name='ui_station']", state="detached")
    page.click("#btn-redo")
    page.wait_for_selector("#station-list tr[data-name='ui_station']")
    # move it by dragging (the station tool is still active)
    page.mouse.move(*to_page(page, box, 17.5, 9.0))
    page.mouse.down()
    page.mouse.move(*to_page(page, box, 18.0, 8.5), steps=6)
    page.mouse.up()
    shot(page, "06_editor_edited")

    page.fill("#save-note", "console test edit")
    page.click("#btn-save")
    page.wait_for_function(
        "document.getElementById('editor-version').textContent"
        f".startsWith('version {len(before['versions']) + 1}')"
    )
    after = server.http.get(f"/api/maps/{name}").json()
    assert len(after["versions"]) == len(before["versions"]) + 1
    assert after["versions"][-1]["note"] == "console test edit"
    st = after["stations"]["ui_station"]
    assert abs(st["x"] - 18.0) < 0.06 and abs(st["y"] - 8.5) < 0.06, st  # placed, then moved
    assert abs(math.remainder(st["yaw"] - math.pi / 2, math.tau)) < 0.08, st
    zones = {z["name"]: z for z in after["zones"]}
    assert zones["ui_keepout"]["kind"] == "keepout" and len(zones["ui_keepout"]["polygon"]) >= 4
    assert zones["ui_slow"]["kind"] == "speed" and zones["ui_slow"]["max_speed_mps"] == pytest.approx(0.4)
    assert "charger" in before["stations"] and "charger" not in after["stations"]
    # the pen stroke: cells along y = 2.0 from x = 17.2 to 17.8 are occupied in the new version only,
    # and the erased part (18.1 to 18.5) is free again
    import base64

    import numpy as np

    def occupied_along(version: int, x0: float = 17.2, x1: float = 17.8) -> float:
        g = server.http.get(f"/api/maps/{name}/grid", params={"version": version}).json()
        data = np.frombuffer(base64.b64decode(g["data"]), dtype=np.int8).reshape(g["height"], g["width"])
        row = int((2.0 - g["origin"]["y"]) / g["resolution"])
        cols = [int((x - g["origin"]["x"]) / g["resolution"]) for x in np.arange(x0, x1, 0.05)]
        return float(np.mean([data[row, c] >= 65 for c in cols]))

    assert occupied_along(before["version"]) == 0.0
    assert occupied_along(after["version"]) == 1.0
    assert occupied_along(after["version"], 18.1, 18.5) == 0.0
    time.sleep(0.3)
    shot(page, "07_editor_saved")

    # restore the previous version from the versions list: a new head equal to the old one
    page.click(f"#version-list .version[data-version='{before['version']}'] button:has-text('Restore')")
    page.wait_for_function(
        f"document.getElementById('editor-version').textContent.startsWith('version {after['version'] + 1}')"
    )
    restored = server.http.get(f"/api/maps/{name}").json()
    assert "ui_station" not in restored["stations"] and "charger" in restored["stations"]
    assert occupied_along(restored["version"]) == 0.0


def test_export_and_import_ros_map_files(page, server, tmp_path):
    import zipfile

    name = server.http.get("/api/maps").json()[0]["name"]
    goto(page, server, "editor")
    wait_map(page, "#view .mapbox")
    page.wait_for_function(f"document.getElementById('editor-map').value === {json.dumps(name)}")
    with page.expect_download() as dl:
        page.click("#btn-export")
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    with zipfile.ZipFile(path) as zf:
        files = set(zf.namelist())
        yaml_text = zf.read(f"{name}.yaml").decode()
    assert {f"{name}.yaml", f"{name}.stations.yaml"} <= files
    image = next(f for f in files if f.endswith((".pgm", ".png")))
    assert image.split("/")[-1] in yaml_text  # the YAML names its image, as map_server expects
    # import the files one by one (YAML + image + stations) under a new name
    with zipfile.ZipFile(path) as zf:
        zf.extractall(tmp_path / "unzipped")
    page.set_input_files("#import-files", [str(tmp_path / "unzipped" / f) for f in sorted(files)])
    page.fill("#import-name", "imported_copy")
    page.click("#btn-import")
    page.wait_for_function("document.getElementById('editor-map').value === 'imported_copy'")
    copy = server.http.get("/api/maps/imported_copy").json()
    orig = server.http.get(f"/api/maps/{name}").json()
    assert (copy["width"], copy["height"], copy["resolution"]) == (
        orig["width"],
        orig["height"],
        orig["resolution"],
    )
    assert copy["stations"].keys() == orig["stations"].keys()
    shot(page, "08a_editor_imported")


def test_compose_and_run_two_step_mission(page, server):
    goto(page, server, "missions")
    page.wait_for_selector("#add-navigate")
    page.fill("#mission-name", "bay 1 and lift")
    page.click("#add-navigate")
    page.wait_for_selector(
        ".step-row[data-index='0'] select.step-station option[value='bay_1']", state="attached"
    )
    page.select_option(".step-row[data-index='0'] select.step-station", "bay_1")
    page.click("#add-lift")
    page.fill(".step-row[data-index='1'] input.step-height", "0.1")
    shot(page, "08_missions_composed")
    page.click("#btn-queue")
    m = wait_for(
        lambda: (
            (ms := server.http.get("/api/missions").json()) and ms[0]["name"] == "bay 1 and lift" and ms[0]
        ),
        10,
        "the mission",
    )
    mid = m["id"]
    assert [s["type"] for s in m["steps"]] == ["navigate", "lift"]
    assert m["steps"][0]["station"] == "bay_1" and m["steps"][1]["height"] == pytest.approx(0.1)

    card = f".mission[data-id='{mid}']"
    page.wait_for_selector(f"{card}[data-status='running'] button[data-action='pause']", timeout=30000)
    page.click(f"{card} button[data-action='pause']")
    wait_for(lambda: server.http.get(f"/api/missions/{mid}").json()["status"] == "paused", 10, "paused")
    page.wait_for_selector(f"{card}[data-status='paused'] button[data-action='resume']")
    shot(page, "09_missions_paused")
    page.click(f"{card} button[data-action='resume']")
    wait_for(lambda: server.http.get(f"/api/missions/{mid}").json()["status"] != "paused", 10, "resumed")
    page.wait_for_selector(f"{card} li[data-status='running']")
    done = wait_for(
        lambda: (
            (x := server.http.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and x
        ),
        120,
        "the mission to end",
    )
    assert done["status"] == "succeeded", (done["reason"], done["steps"])
    s = server.state()
    bay = server.http.get("/api/stations").json()
    bay_1 = next(b for b in bay if b["name"] == "bay_1")
    assert math.hypot(s["sim_truth"]["x"] - bay_1["x"], s["sim_truth"]["y"] - bay_1["y"]) < 0.10, s[
        "sim_truth"
    ]
    assert s["lift_height_m"] == pytest.approx(0.1, abs=0.01)
    page.wait_for_selector(f"{card}[data-status='succeeded']")
    assert page.locator(f"{card} li[data-status='succeeded']").count() == 2
    shot(page, "10_missions_done")
    page.mission_run_id = done["run_id"]


def run_bay_1_and_lift(server) -> int:
    """The composing test's mission sent through the API: the id of its run once it succeeded."""
    r = server.http.post("/api/missions", json={"name": "bay 1 and lift", "steps": [
        {"type": "navigate", "station": "bay_1"}, {"type": "lift", "height": 0.1}]})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    done = wait_for(
        lambda: (m := server.http.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed")
        and m,
        120,
        "the mission to end",
    )
    assert done["status"] == "succeeded", (done["reason"], done["steps"])
    return done["run_id"]


def test_run_in_history(page, server):
    run_id = getattr(page, "mission_run_id", None) or run_bay_1_and_lift(server)
    goto(page, server, "history")
    row = f"#runs-table tr[data-id='{run_id}']"
    page.wait_for_selector(row)
    assert page.get_attribute(row, "data-outcome") == "succeeded"
    page.click(row)
    page.wait_for_selector("#run-events td:has-text('step 2: lift')")  # 1-based, as the mission card
    run = server.http.get(f"/api/runs/{run_id}").json()
    assert run["trajectory"]["truth"], "the run has no ground-truth trajectory"
    # the ground-truth trajectory is drawn: the canvas is green where the truth passes
    page.wait_for_function("document.querySelector('#view .mapbox').mapView.grid != null")
    time.sleep(0.4)
    shot(page, "12_history")
    truth = run["trajectory"]["truth"]
    along = [0.0]
    for a, b in itertools.pairwise(truth):
        along.append(along[-1] + math.hypot(b[0] - a[0], b[1] - a[1]))
    for k in (1, 2, 3):  # a quarter, half and three quarters of the way (by distance)
        pt = truth[next(i for i, d in enumerate(along) if d >= along[-1] * k / 4)]
        rgb = page.evaluate(
            """([x, y]) => { const v = document.querySelector('#view .mapbox').mapView;
                 const [sx, sy] = v.toScreen(x, y);
                 const d = window.devicePixelRatio || 1; let best = [0, 0, 0];
                 for (let dx = -4; dx <= 4; dx++) for (let dy = -4; dy <= 4; dy++) {
                   const p = v.ctx.getImageData(Math.round(sx * d) + dx, Math.round(sy * d) + dy, 1, 1).data;
                   if (p[1] - p[0] - p[2] > best[1] - best[0] - best[2]) best = [p[0], p[1], p[2]]; }
                 return best; }""",
            [pt[0], pt[1]],
        )
        assert rgb[1] > rgb[0] + 40 and rgb[1] > rgb[2] + 20, f"no ground-truth line at {pt}: {rgb}"


def _moves_then_stops(server, press, release, what: str) -> float:
    """Hold an input until the true robot moved 5 cm, release it, and see the robot stop."""
    a = server.state()["sim_truth"]
    press()
    wait_for(lambda: dist(server.state()["sim_truth"], (a["x"], a["y"])) > 0.05, 10, f"{what}: motion", 0.05)
    release()

    def still():
        p = server.state()["sim_truth"]
        time.sleep(0.4)
        q = server.state()["sim_truth"]
        return math.hypot(p["x"] - q["x"], p["y"] - q["y"]) < 0.005

    wait_for(still, 10, f"{what}: the robot to stop after release")
    moved = dist(server.state()["sim_truth"], (a["x"], a["y"]))
    assert 0.05 < moved < 1.0, (what, moved)
    return moved


def test_teleop_keyboard_joystick_gamepad_with_deadman(page, server):
    goto(page, server, "teleop")
    wait_map(page, "#view .mapbox")

    def key_down():
        page.keyboard.down("w")
        page.wait_for_selector("#deadman.on")
        shot(page, "13_teleop_driving")

    def key_up():
        page.keyboard.up("w")
        page.wait_for_selector("#deadman.off")

    _moves_then_stops(server, key_down, key_up, "keyboard")

    box = page.locator("#joystick").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def joy_down():
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx, cy - box["height"] * 0.3, steps=3)  # push forward
        page.wait_for_selector("#deadman.on")

    def joy_up():
        page.mouse.up()
        page.wait_for_selector("#deadman.off")

    _moves_then_stops(server, joy_down, joy_up, "joystick")

    # The Gamepad API cannot be fed by headless Chromium: stand in for the device (not for the
    # console) with a pad whose LB (deadman) is held and left stick pushed forward, then released.
    page.evaluate(
        """() => { const pad = { id: "test pad", axes: [0, -0.8, 0, 0],
                 buttons: Array.from({ length: 16 }, () => ({ pressed: false, value: 0 })) };
                 window.__pad = pad; navigator.getGamepads = () => [pad]; }"""
    )

    def pad_down():
        page.evaluate("() => { window.__pad.buttons[4] = { pressed: true, value: 1 }; }")
        page.wait_for_selector("#deadman.on")
        assert "deadman held" in page.text_content("#gamepad-info")

    def pad_up():
        page.evaluate("() => { window.__pad.buttons[4] = { pressed: false, value: 0 }; }")  # deadman let go
        page.wait_for_selector("#deadman.off")

    _moves_then_stops(server, pad_down, pad_up, "gamepad")


def test_estop_stops_a_moving_robot(page, server):
    goto(page, server, "map")
    wait_map(page, "#live-map")
    page.click("#live-stations button[data-station='bay_2']")
    mid = wait_for(
        lambda: (m := server.http.get("/api/missions").json()) and m[0]["status"] == "running" and m[0]["id"],
        20,
        "the bay_2 goal to run",
    )
    a = server.state()["sim_truth"]
    wait_for(
        lambda: dist(server.state()["sim_truth"], (a["x"], a["y"])) > 0.05, 30, "the robot under way", 0.05
    )
    page.click("#btn-estop")
    wait_for(lambda: server.state().get("estop") is True, 10, "the robot's e-stop")
    page.wait_for_selector("#estop-banner:not([hidden])")
    m = wait_for(
        lambda: (x := server.http.get(f"/api/missions/{mid}").json())["status"] != "running" and x,
        10,
        "mission end",
    )
    assert m["status"] == "failed" and "e-stop" in m["reason"], m
    p = server.state()["sim_truth"]
    time.sleep(0.5)
    q = server.state()["sim_truth"]
    assert math.hypot(p["x"] - q["x"], p["y"] - q["y"]) < 0.005, (p, q)  # stopped and staying
    assert any(r["action"] == "estop" for r in server.http.get("/api/audit").json())  # recorded
    goto(page, server, "dashboard")
    page.wait_for_selector("#kpi-drives")
    time.sleep(0.4)
    shot(page, "14_estop")
    page.click("#btn-estop-reset")
    wait_for(lambda: server.state().get("estop") is False, 10, "the e-stop released")
    page.wait_for_selector("#estop-banner", state="hidden")
    page.wait_for_selector("#queue-banner:not([hidden])")  # released, but nothing starts by itself
    assert server.state()["queue_resume_required"] is True
    page.click("#btn-resume-queue")
    page.wait_for_selector("#queue-banner", state="hidden")
    assert server.state()["queue_resume_required"] is False
    assert not page.errors, page.errors
    assert not error_toasts(page), error_toasts(page)


def test_viewer_sees_but_cannot_drive(browser, server):
    r = server.http.post("/api/tokens", json={"name": "viewer-ui", "role": "viewer"})
    token = r.json()["token"]
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    pg = ctx.new_page()
    watch_errors(pg)
    try:
        pg.goto(server.url + "/")
        pg.fill("#signin-token", token)
        pg.click("#signin-submit")
        pg.wait_for_selector("#shell:not([hidden])")
        assert pg.text_content("#user-role") == "viewer"
        pg.goto(f"{server.url}/#/map")
        pg.wait_for_selector("#tool-pose")
        assert pg.is_disabled("#tool-pose") and pg.is_disabled("#tool-goal")
        pg.goto(f"{server.url}/#/editor")
        pg.wait_for_selector("#btn-save")
        assert pg.is_disabled("#btn-save") and pg.is_disabled("#tool-pen")
        pg.goto(f"{server.url}/#/missions")
        pg.wait_for_selector("#btn-queue")
        assert pg.is_disabled("#btn-queue")
        assert pg.is_visible("#btn-estop")  # e-stop stays with every role
        shot(pg, "15_viewer_missions")
        assert not pg.errors and not error_toasts(pg), (pg.errors, error_toasts(pg))
    finally:
        ctx.close()


def test_admin_creates_and_revokes_an_operator_token(page, browser, server):
    goto(page, server, "access")
    page.fill("#token-name", "night shift")
    page.select_option("#token-role", "operator")
    page.click("#btn-token-create")
    token = page.locator("#token-value").text_content().strip()
    assert server.http.get("/api/auth/me", headers={"Authorization": f"Bearer {token}"}).json()["role"] == (
        "operator"
    )
    shot(page, "16_access")
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    pg = ctx.new_page()
    try:
        pg.goto(server.url + "/")
        pg.fill("#signin-token", token)
        pg.click("#signin-submit")
        pg.wait_for_selector("#shell:not([hidden])")
        assert pg.text_content("#user-role") == "operator"
        assert pg.is_hidden("#rail a[data-view='access']")  # admin only
        assert "locked" in pg.get_attribute("#rail a[data-view='editor']", "class")
        assert "locked" not in (pg.get_attribute("#rail a[data-view='teleop']", "class") or "")
        pg.goto(f"{server.url}/#/map")
        pg.wait_for_selector("#tool-goal")
        assert pg.is_enabled("#tool-goal") and pg.is_enabled("#tool-pose")
        pg.goto(f"{server.url}/#/missions")  # polls the queue
        pg.wait_for_selector("#mission-list .mission")
        # revoked by the admin: the token stops working and the operator's console signs out
        tid = next(t["id"] for t in server.http.get("/api/tokens").json() if t["name"] == "night shift")
        page.click(f"#token-list tr[data-id='{tid}'] button:has-text('Revoke')")
        wait_for(
            lambda: (
                server.http.get("/api/auth/me", headers={"Authorization": f"Bearer {token}"}).status_code
                == 401
            ),
            10,
            "the token revoked",
        )
        pg.wait_for_selector("#signin:not([hidden])", timeout=10000)
        assert "Signed out" in pg.text_content("#signin-error")
    finally:
        ctx.close()
