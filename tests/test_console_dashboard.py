"""The console's dashboard: the battery tile and the simulation's speed-up (the measured one when it
falls short), error acknowledgement that keeps the e-stop, and the queue held after an e-stop until an
operator resumes it. Headless Chromium (Playwright) against a real uvicorn server on loopback with the
test-only fake robot process (tests/fake_robot.py), so these checks need no navigation stack. What the
robot and server did is read from the server, not from the page."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from console_support import CHROMIUM, open_view, shot, signed_in_page
from server_support import (
    ADMIN,
    FAKE_TARGET,
    auth,
    fake_station_server,
    fake_station_settings,
    station_server,
    wait_until,
)

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with fake_station_server(tmp_path_factory.mktemp("console_dashboard")) as (_, client, port):
        yield f"http://127.0.0.1:{port}", client


@pytest.fixture(scope="module")
def page(srv):
    with signed_in_page(srv[0], ADMIN) as pg:
        yield pg


def state(client) -> dict:
    return client.get("/api/robot/state").json()


def test_dashboard_shows_the_battery(page, srv):
    url, client = srv
    open_view(page, url, "dashboard")
    page.wait_for_selector("#kpi-battery .value")
    charge = state(client)["battery_state"]["battery_charge"]  # idle: it does not drain
    assert charge is not None
    wait_until(
        lambda: page.text_content("#kpi-battery .value").strip() == f"{charge:.0f} %",
        timeout=10,
        what="battery tile",
    )
    assert "discharging" in page.text_content("#kpi-battery .sub")
    # the simulation's requested speed-up is shown beside the robot clock (with the measured one
    # only when it falls short, see test_dashboard_shows_a_degraded_speed_up)
    assert state(client)["sim_speedup"]["max"] == 20.0
    wait_until(lambda: page.text_content("#dash-speed").startswith("sim 20×"), timeout=10, what="speed chip")


def test_acknowledge_errors_keeps_the_estop(page, srv):
    url, client = srv
    open_view(page, url, "dashboard")
    assert client.post("/api/robot/estop").status_code == 200
    page.wait_for_selector("#errors li[data-code='drive_fault']", timeout=10000)
    assert "since" in page.text_content("#errors li[data-code='drive_fault'] .since")
    shot(page, "20_dashboard_errors_battery")
    page.click("#btn-ack-errors")
    wait_until(
        lambda: "drive_fault" in [e["code"] for e in state(client)["acknowledged_errors"]],
        timeout=10,
        what="acknowledged on the server",
    )
    assert state(client)["estop"] is True
    page.wait_for_selector("#errors-acked", timeout=10000)
    assert page.locator("#errors li[data-code='drive_fault']").count() == 0
    page.click("#btn-clear-errors")  # the reset button releases the e-stop
    wait_until(lambda: not state(client)["estop"], timeout=10, what="e-stop released")
    assert not page.errors, page.errors


def test_console_shows_the_queue_held_after_an_estop_and_resumes_it(page, srv):
    """A mission sent during an e-stop is held; the release does not start it; the operator's
    "Resume queue" does (EN ISO 13850: a reset never starts motion)."""
    url, client = srv
    open_view(page, url, "dashboard")
    assert client.post("/api/robot/estop").status_code == 200
    page.wait_for_selector("#estop-banner:not([hidden])", timeout=10000)
    note = page.text_content("#estop-banner")
    assert "held" in note and "resumes the queue" in note and "refused" not in note  # what really happens
    r = client.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_2"}]})
    assert r.status_code == 201 and r.json()["queue_resume_required"] is True, r.text
    mid = r.json()["id"]
    page.click("#btn-estop-reset")
    wait_until(lambda: not state(client)["estop"], timeout=10, what="e-stop released")
    page.wait_for_selector("#estop-banner", state="hidden", timeout=10000)
    page.wait_for_selector("#queue-banner:not([hidden]) #btn-resume-queue", timeout=10000)
    assert "no mission starts until an operator" in page.text_content("#queue-banner")
    t0 = state(client)["stamp"]
    wait_until(lambda: state(client)["stamp"] > t0 + 5.0, timeout=10, what="5 s of robot time")
    assert client.get(f"/api/missions/{mid}").json()["status"] == "queued"  # the release started nothing
    shot(page, "21_queue_held_after_estop")
    page.click("#btn-resume-queue")
    page.wait_for_selector("#queue-banner", state="hidden", timeout=10000)
    done = wait_until(
        lambda: (m := client.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and m,
        timeout=30,
        what="the held mission to run",
    )
    assert done["status"] == "succeeded", done
    audit = client.get("/api/audit").json()
    rows = audit if isinstance(audit, list) else audit["rows"]
    assert any(x["action"] == "queue_resume" for x in rows)
    assert not page.errors, page.errors


def test_dashboard_shows_a_degraded_speed_up(page, tmp_path, monkeypatch):
    """A robot that cannot keep up with the requested 20x (each cycle 60 ms of wall time longer: at
    most 5x) is shown as "sim 20× (actual N×)" with N the measured factor, not as 20x."""
    monkeypatch.setenv("FAKE_ROBOT_EXTRA_CYCLE_S", "0.06")  # inherited by the spawned fake robot
    settings = fake_station_settings(tmp_path)
    with (
        station_server(settings, FAKE_TARGET) as (station, port),
        httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=30) as client,
    ):
        station.supervisor.wait_for_state(timeout=60)

        def measured():
            sp = state(client)["sim_speedup"]
            return sp if sp["actual"] else None

        sp = wait_until(measured, timeout=20, what="a measured speed-up")
        assert sp["max"] == 20.0 and 0 < sp["actual"] <= 5.0
        ctx = page.context.browser.new_context(viewport={"width": 1440, "height": 900})  # a second browser
        try:
            pg = ctx.new_page()
            url = f"http://127.0.0.1:{port}"
            pg.goto(url + "/")
            pg.fill("#signin-token", ADMIN)
            pg.click("#signin-submit")
            pg.wait_for_selector("#shell:not([hidden])")
            open_view(pg, url, "dashboard")
            pg.wait_for_selector("#dash-speed[data-degraded='true']", timeout=10000)
            text = pg.text_content("#dash-speed")
            assert text.startswith("sim 20× (actual ") and text.endswith("×)"), text
            shown = float(text.removeprefix("sim 20× (actual ").removesuffix("×)"))
            assert 0 < shown <= 5.0
            shot(pg, "21_dashboard_degraded_speed")
        finally:
            ctx.close()
