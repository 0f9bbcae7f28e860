"""Every forklift on the broker in the console, and pause/resume per forklift, in headless Chromium.

A real server (uvicorn, SQLite, the fake robot process as FL-1's stand-in) on a real MQTT broker
(amqtt), and two further VDA 5050 vehicles FL-2 and FL-3: the real vehicle side
(``robot.vda5050.runner.VehicleRunner``: real MQTT link, order book, instant actions, state and
factsheet messages) over a standing forklift's state instead of the full stack (the stack adds
nothing here but start-up time; ``tests/test_fleet_two_forklifts.py`` runs the full one). The
console's live map draws both in their colours, lists their state, and its Pause/Resume buttons
reach the one vehicle (``GET /api/fleet``, ``POST /api/fleet/{serial}/pause|resume``).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from console_support import CHROMIUM, CHROMIUM_ARGS, shot
from server_support import (
    ADMIN,
    FAKE_TARGET,
    auth,
    fake_station_settings,
    free_port,
    station_server,
    wait_until,
)

from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.runtime import interface as ri
from robot.vda5050.protocol import VdaConfig
from robot.vda5050.runner import VehicleRunner
from server.mqtt_broker import EmbeddedBroker

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")
FL2_STATE = "document.querySelector('.fleet-row[data-serial=\"FL-2\"] .fleet-state').innerText"


class StandingVehicle:
    """A VDA 5050 vehicle standing at ``pose``: the real vehicle side, cycled at 20 Hz."""

    def __init__(self, url: str, serial: str, pose: Pose2D) -> None:
        self.cfg = VdaConfig(mqtt_url=url, serial_number=serial, visualization_interval_s=0.2)
        self.runner = VehicleRunner(self.cfg, DEFAULT_PARAMS)
        self.pose = pose
        self.commands: list[ri.Command] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _state(self) -> ri.RobotState:
        return ri.RobotState(stamp=time.monotonic(), pose=self.pose, covariance=np.eye(3) * 1e-4,
                             localized=True, localization_score=0.9, v=0.0, w=0.0, steering_rad=0.0,
                             lift_height_m=0.0, drives_ok=True, homed=True, estop=False, nav_state="idle",
                             map_yaml="test_station.yaml")

    def _loop(self) -> None:
        while not self._stop.wait(0.05):
            self.runner.cycle(self._state(), self.commands.append)

    @property
    def paused(self) -> bool:
        return self.runner.vehicle.paused

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.runner.close()


def canvas_pixels(page, rgb: tuple[int, int, int], tol: int = 6) -> int:
    """How many pixels of the live map's canvas have this colour (within ``tol`` per channel)."""
    return page.evaluate("""([r, g, b, tol]) => {
      const c = document.querySelector('#live-map canvas');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (Math.abs(d[i] - r) <= tol && Math.abs(d[i + 1] - g) <= tol && Math.abs(d[i + 2] - b) <= tol) n++;
      }
      return n;
    }""", [*rgb, tol])


def hex_rgb(colour: str) -> tuple[int, int, int]:
    return tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))


@pytest.mark.slow
def test_console_shows_every_forklift_and_pauses_one(tmp_path):
    broker = EmbeddedBroker(free_port())
    broker.start()
    settings = {**fake_station_settings(tmp_path), "mqtt_url": broker.url, "viser_port": free_port()}
    fl2 = StandingVehicle(broker.url, "FL-2", Pose2D(5.0, 2.0, 0.0))
    fl3 = StandingVehicle(broker.url, "FL-3", Pose2D(5.0, 5.5, math.pi / 2))
    try:
        with station_server(settings, FAKE_TARGET) as (station, port):
            station.supervisor.wait_for_state(timeout=60)
            http = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=10.0)

            def forklifts():
                return http.get("/api/fleet").json()["forklifts"]

            fleet = wait_until(lambda: (f := forklifts()) and all(
                f.get(s, {}).get("state") and f[s]["footprint"] for s in ("FL-2", "FL-3")) and f,
                30.0, what="FL-2 and FL-3 in /api/fleet")
            assert fleet["FL-2"]["connection"] == "ONLINE"
            assert fleet["FL-2"]["pose"]["x"] == pytest.approx(5.0)
            assert fleet["FL-2"]["colour"] != fleet["FL-3"]["colour"]
            assert http.post("/api/fleet/FL-9/pause").status_code == 404
            assert http.post("/api/fleet/FL-2/jump").status_code == 422
            assert http.post("/api/fleet/FL-2/pause", headers=auth("nope")).status_code == 401
            # cancel reaches the vehicle too (FL-3 has no order: the standard's answer is FAILED)
            r = http.post("/api/fleet/FL-3/cancel")
            assert r.status_code == 202
            aid = r.json()["action_id"]
            wait_until(lambda: any(a["id"] == aid and a["status"] == "FAILED"
                                   for a in forklifts()["FL-3"]["state"]["actions"]), 15.0,
                       what="cancel answered")
            # a message that is not schema-valid is refused, never shown
            bad = station.fleet_service.invalid
            broker_pub = VehicleRunner(VdaConfig(mqtt_url=broker.url, serial_number="FL-8"), DEFAULT_PARAMS)
            broker_pub.link.connected.wait(10)
            broker_pub.link.publish("state", {"headerId": "one", "serialNumber": "FL-8"})
            wait_until(lambda: station.fleet_service.invalid > bad, 10.0, what="the bad state refused")
            assert forklifts().get("FL-8", {}).get("state") is None
            broker_pub.close()
            # the 3-D view shows both, in their colours
            wait_until(lambda: {"FL-2", "FL-3"} <= set(station.view3d._fleet_nodes), 20.0,
                       what="the 3-D view's forklifts")
            node = station.view3d._fleet_nodes["FL-3"]
            assert tuple(node.position)[:2] == pytest.approx((5.0, 5.5))

            with playwright_api.sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                try:
                    page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                    page.goto(f"http://127.0.0.1:{port}/")
                    page.fill("#signin-token", ADMIN)
                    page.click("#signin-submit")
                    page.wait_for_selector("#shell:not([hidden])")
                    page.goto(f"http://127.0.0.1:{port}/#/map")
                    page.wait_for_selector('.fleet-row[data-serial="FL-2"]', timeout=30_000)
                    page.wait_for_selector('.fleet-row[data-serial="FL-3"]', timeout=30_000)
                    # both drawn on the map in their own colours
                    for serial in ("FL-2", "FL-3"):
                        colour = hex_rgb(fleet[serial]["colour"])
                        wait_until(lambda c=colour: canvas_pixels(page, c) > 100, 20.0,
                                   what=f"{serial} drawn")
                    shot(page, "fleet_live_map")
                    row2 = page.locator('.fleet-row[data-serial="FL-2"]')
                    assert "standing" in row2.locator(".fleet-state").inner_text()
                    row2.locator('button[data-fleet-action="pause"]').click()
                    wait_until(lambda: fl2.paused, 15.0, what="FL-2 paused")
                    assert not fl3.paused  # the other one is left alone
                    page.wait_for_function(f"() => {FL2_STATE}.includes('paused')", timeout=15_000)
                    row2.locator('button[data-fleet-action="resume"]').click()
                    wait_until(lambda: not fl2.paused, 15.0, what="FL-2 resumed")
                    page.wait_for_function(f"() => !{FL2_STATE}.includes('paused')", timeout=15_000)
                finally:
                    browser.close()
            audit = [r["action"] for r in station.store.query("SELECT action FROM audit")]
            assert "fleet_pause" in audit and "fleet_resume" in audit
            http.close()
    finally:
        fl2.close()
        fl3.close()
        broker.stop()
