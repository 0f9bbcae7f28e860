"""Console views kept live by the server: the missions view follows the WebSocket's pushes without
polling, history shows a run on the run's own map (and downloads its recording), and the live map
offers global localization for a pose the robot cannot match. Headless Chromium (Playwright) against
a real uvicorn server on loopback with the test-only fake robot process (tests/fake_robot.py). What
the robot and server did is read from the server, not from the page."""

from __future__ import annotations

from pathlib import Path

import pytest
from console_support import CHROMIUM, open_view, signed_in_page
from server_support import (
    ADMIN,
    fake_station_server,
    wait_until,
)

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with fake_station_server(tmp_path_factory.mktemp("console_views")) as (_, client, port):
        yield f"http://127.0.0.1:{port}", client


@pytest.fixture(scope="module")
def page(srv):
    with signed_in_page(srv[0], ADMIN) as pg:
        yield pg


def state(client) -> dict:
    return client.get("/api/robot/state").json()


def test_missions_view_follows_pushes_without_polling(page, srv):
    url, client = srv
    open_view(page, url, "missions")
    first = client.post("/api/missions", json={"steps": [{"type": "wait", "seconds": 1}]}).json()["id"]
    done = f"#mission-list .mission[data-id='{first}'][data-status='succeeded']"
    page.wait_for_selector(done, timeout=15000)
    # from now on the queue cannot be read by REST: only the socket's pushes can update the page
    page.route("**/api/missions?limit=25", lambda route: route.abort())
    try:
        blocked = page.evaluate(
            "fetch('/api/missions?limit=25', {headers: {Authorization: 'Bearer ' + arguments[0]}})"
            ".then(() => false, () => true)".replace("arguments[0]", repr(ADMIN))
        )
        assert blocked, "the route does not block the queue's REST read"
        r = client.post(
            "/api/missions",
            json={"steps": [{"type": "navigate", "station": "bay_1"}, {"type": "wait", "seconds": 20}]},
        )
        mid = r.json()["id"]
        card = f"#mission-list .mission[data-id='{mid}']"
        page.wait_for_selector(f"{card}[data-status='running'] li[data-status='running']", timeout=15000)
        page.wait_for_selector(f"{card}[data-status='succeeded']", timeout=20000)
        assert page.locator(f"{card} li[data-status='succeeded']").count() == 2
    finally:
        page.unroute("**/api/missions?limit=25")
    assert client.get(f"/api/missions/{mid}").json()["status"] == "succeeded"


def test_history_uses_the_runs_map(page, srv):
    url, client = srv
    run_id = client.get("/api/runs?limit=1").json()[0]["id"]
    run_map = client.get(f"/api/runs/{run_id}").json()["map"]
    version_reads: list[str] = []
    page.on("request", lambda r: "/versions" in r.url and version_reads.append(r.url))
    open_view(page, url, "history")
    page.wait_for_selector(f"#runs-table tr[data-id='{run_id}']")
    page.click(f"#runs-table tr[data-id='{run_id}']")
    wait_until(
        lambda: f"{run_map['name']} v{run_map['version']}" in (page.text_content("#run-detail") or ""),
        timeout=10,
        what="the run's map in the detail",
    )
    page.wait_for_function("document.querySelector('#view .mapbox').mapView.grid != null", timeout=10000)
    assert version_reads == []  # no scan over every map's versions
    # the run's MCAP recording downloads through the token-authenticated API
    with page.expect_download() as dl:
        page.click("#btn-run-recording")
    assert dl.value.suggested_filename == f"run-{run_id}.mcap"
    assert Path(dl.value.path()).read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert not page.errors, page.errors


def test_a_pose_that_cannot_be_matched_offers_global_localization(page, srv):
    url, client = srv
    open_view(page, url, "map")
    page.wait_for_selector("#loc-help", state="attached")
    assert page.is_hidden("#loc-help")
    good = state(client)["pose"]
    assert client.post("/api/robot/initial-pose", json={"x": 0.1, "y": 0.1, "yaw": 0.0}).status_code == 200
    page.wait_for_selector("#loc-help:not([hidden])", timeout=10000)
    assert "global localization" in page.text_content("#loc-help-why")
    page.click("#btn-global-loc")
    page.wait_for_selector("#loc-help", state="hidden", timeout=10000)
    s = state(client)
    assert s["localized"] and not any(e["code"] == "cannot_localize" for e in s["errors"])
    actions = [a["action"] for a in client.get("/api/audit").json()]
    assert "global_localization" in actions
    assert client.post("/api/robot/initial-pose", json=good).status_code == 200
    assert not page.errors, page.errors
