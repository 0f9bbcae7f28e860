"""The console opens the live 3-D view signed in: headless Chromium (Playwright) against a real
uvicorn server with the fake robot process and the real viser server on loopback. The "3-D view"
button asks ``POST /api/view3d/link`` and opens viser's page with the one-time ticket; viser's own
page then connects with it, and the 3-D view binds that browser to the console user."""

from __future__ import annotations

from pathlib import Path

import pytest
from console_support import CHROMIUM, CHROMIUM_ARGS, shot
from server_support import ADMIN, FAKE_TARGET, fake_station_settings, free_port, station_server, wait_until

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]


def test_console_button_opens_the_3d_view_signed_in_without_the_token(tmp_path):
    settings = {**fake_station_settings(tmp_path), "viser_port": free_port()}
    with station_server(settings, FAKE_TARGET) as (station, port):
        station.supervisor.wait_for_state(timeout=60)
        with playwright_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                ctx = browser.new_context(viewport={"width": 1280, "height": 800})
                page = ctx.new_page()
                page.goto(f"http://127.0.0.1:{port}/")
                page.fill("#signin-token", ADMIN)
                page.click("#signin-submit")
                page.wait_for_selector("#shell:not([hidden])")
                with ctx.expect_page(timeout=30_000) as opened:
                    page.click("#link-3d")
                view = opened.value
                view.wait_for_url("**websocket=**", timeout=30_000)
                assert ADMIN not in view.url
                assert f":{station.settings.viser_port}/" in view.url
                session = wait_until(
                    lambda: next((s for s in station.view3d.sessions.values() if s.who is not None), None),
                    timeout=60,
                    what="the viser page connected with its ticket",
                )
                assert session.who.name == "admin (FORKLIFT_ADMIN_TOKEN)" and session.mode is not None
                view.wait_for_function(
                    "document.body.innerText.includes('signed in as admin')", timeout=30_000
                )
                shot(view, "view3d_signed_in")
            finally:
                browser.close()
