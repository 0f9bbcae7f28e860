"""``forklift serve`` with its embedded MQTT broker and ``forklift robot`` beside it, as real
subprocesses: both forklifts come online as VDA 5050 vehicles on the one broker (FL-1 in 3.0.0,
FL-2 in 2.0.0), every message of each is valid against its version's official schema while FL-2
refuses a malformed order and drives a short one, ``forklift robot`` leaves with OFFLINE on
SIGTERM; a taken broker port does not stop the server."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys

import httpx
import pytest

from robot.vda5050.protocol import VdaConfig
from server.serve import start_broker
from server.settings import REPO_ROOT, Settings
from tests.server_support import ADMIN, free_port, make_map, wait_until
from tests.vda_support import Master, node, order

pytestmark = pytest.mark.integration


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FORKLIFT_")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["FORKLIFT_ADMIN_TOKEN"] = ADMIN
    return env


def test_serve_embeds_the_broker_and_forklift_robot_joins_it(tmp_path):
    mqtt_port, http_port = free_port(), free_port()
    the_map = make_map(tmp_path)
    serve = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--data-dir", str(tmp_path / "data"), "--port",
         str(http_port), "--viser-port", "0", "--mqtt-port", str(mqtt_port), "--map", str(the_map),
         "--sim-speed", "2"], cwd=REPO_ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    robot = None
    fl1 = VdaConfig(mqtt_url=f"mqtt://127.0.0.1:{mqtt_port}", serial_number="FL-1")
    fl2 = VdaConfig(mqtt_url=fl1.mqtt_url, serial_number="FL-2", version="2.0.0")
    masters: list[Master] = []
    try:
        # started at once: the vehicle keeps trying until the server's broker listens
        robot = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "robot", "--mqtt-url", fl2.mqtt_url, "--serial", "FL-2",
             "--vda5050-version", "2.0.0", "--map", str(the_map), "--start", "bay_1", "--sim-speed", "4"],
            cwd=REPO_ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_until(lambda: _listening(mqtt_port), 60.0, what="embedded broker")
        masters = [Master(fl1, mqtt_port), Master(fl2, mqtt_port)]
        for m in masters:
            m.wait_state(lambda s: True, 90.0, f"state of {m.cfg.serial_number}")
            assert m.of("connection")[-1]["connectionState"] == "ONLINE"
            wait_until(lambda m=m: m.of("factsheet"), 10.0, what="factsheet")
        s1, s2 = masters[0].last_state(), masters[1].last_state()
        assert s1["mobileRobotPosition"]["mapId"] == "test_station" and s1["version"] == "3.0.0"
        assert abs(s2["agvPosition"]["x"] - 5.0) < 0.2 and s2["version"] == "2.0.0"  # started at bay_1
        # FL-2 (2.0.0): a malformed order refused, a short order driven, a far start node refused
        m2 = masters[1]
        n0 = node(fl2, "n0", 0, 5.0, 2.0, dev=0.3, map_id="test_station")
        n1 = node(fl2, "n1", 2, 6.2, 2.0, dev=0.15, map_id="test_station")
        bad = order(fl2, "bad", 0, [n0, n1])
        del bad["edges"][0]["startNodeId"]
        m2.send("order", bad)
        m2.wait_state(lambda s: [e for e in s["errors"] if e["errorType"] == "validationError"], 20.0)
        m2.send("order", order(fl2, "o1", 0, [n0, n1]))
        s = m2.wait_state(lambda s: s["lastNodeId"] == "n1" and not s["driving"], 90.0, "n1 reached")
        pos = s["agvPosition"]
        assert s["errors"] == [] and math.hypot(pos["x"] - 6.2, pos["y"] - 2.0) < 0.15
        m2.send("order", order(fl2, "o2", 0, [node(fl2, "far", 0, 8.0, 6.0, map_id="test_station"), n1]))
        s = m2.wait_state(lambda s: [e for e in s["errors"] if e["errorType"] == "orderError"], 20.0)
        assert s["orderId"] == "o1"
        # the server still serves its own robot as before
        with httpx.Client(base_url=f"http://127.0.0.1:{http_port}",
                          headers={"Authorization": f"Bearer {ADMIN}"}) as c:
            wait_until(lambda: c.get("/api/health").status_code == 200, 60.0, what="server healthy")
            vda = c.get("/api/robot/info").json()["vda5050"]
            assert vda == {"version": "3.0.0", "manufacturer": "forklift-station", "serial_number": "FL-1",
                           "topic_prefix": "vda5050/v3/forklift-station/FL-1", "broker": fl1.mqtt_url}
        robot.send_signal(signal.SIGTERM)
        assert robot.wait(30) == 0
        wait_until(lambda: masters[1].of("connection")[-1]["connectionState"] == "OFFLINE", 10.0,
                   what="OFFLINE")
        assert masters[0].invalid == [] and masters[1].invalid == []
    finally:
        for m in masters:
            m.close()
        for p in (robot, serve):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(30)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_a_taken_broker_port_leaves_vda5050_off_with_a_clear_message(capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        broker, url = start_broker(Settings(mqtt_port=port))
    assert broker is None and url == ""
    err = capsys.readouterr().err
    assert f"port {port}" in err and "--mqtt-port" in err and "FORKLIFT_MQTT_URL" in err
    broker, url = start_broker(Settings(mqtt_port=0))
    assert broker is None and url == ""
