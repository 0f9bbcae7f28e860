"""End to end over real HTTP: uvicorn on loopback, the real robot process (simulated forklift, AMCL,
planner, controller) on the default service-station map, a real SQLite file.

Claims are checked against the simulator's ground truth (``sim_truth``), not the estimate alone.
The simulated world runs 5x real time; the drives are the simulated CANopen controllers on
python-can's virtual bus, as ``forklift serve`` runs them by default.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import time

import httpx
import pytest
from mcap.reader import make_reader
from server_support import ADMIN, auth, station_server, wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from robot.recording.mcap_log import CHANNELS, read_mcap
from server.settings import REPO_ROOT

pytestmark = pytest.mark.integration

SIM_SPEED = 5.0


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    settings = {
        "data_dir": d / "data",
        "map": REPO_ROOT / "maps" / "service_station.yaml",
        "viser_port": 0,
        "admin_token": ADMIN,
        "sim_speed": SIM_SPEED,
        "backend": "auto",  # CANopen drives on the virtual bus (real time x SIM_SPEED)
        "restart_delay_s": 0.5,
    }
    with station_server(settings) as (station, port):
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=30)
        wait_until(
            lambda: client.get("/api/health").json()["state_age_s"] is not None,
            timeout=120,
            what="first robot state",
        )
        yield station, client, port
        client.close()


def state(client) -> dict:
    return client.get("/api/robot/state").json()


def dist(a: dict, b: dict) -> float:
    return math.hypot(a["x"] - b["x"], a["y"] - b["y"])


def wait_mission(client, mid: int, timeout: float = 240.0) -> dict:
    return wait_until(
        lambda: (
            (m := client.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed", "canceled")
            and m
        ),
        timeout=timeout,
        what=f"mission {mid} to end",
    )


def test_starts_localized_at_the_start_station_with_ground_truth(live):
    _, client, _ = live
    stations = {s["name"]: s for s in client.get("/api/stations").json()}
    s = state(client)
    assert s["localized"] is True
    assert "sim_truth" in s
    assert dist(s["sim_truth"], stations["start"]) < 0.05
    assert dist(s["pose"], s["sim_truth"]) < 0.10


def test_set_pose_then_two_step_mission_succeeds_and_is_recorded(live, tmp_path):
    _, client, _ = live
    stations = {s["name"]: s for s in client.get("/api/stations").json()}
    truth = state(client)["sim_truth"]
    # set by hand half a metre and 20 deg off (and claimed confident): the robot matches its scan
    # against the map and corrects the pose before it moves (issue 14)
    r = client.post(
        "/api/robot/initial-pose",
        json={
            "x": truth["x"] - 0.3,
            "y": truth["y"] + 0.4,
            "yaw": truth["yaw"] + math.radians(20.0),
            "covariance": [[4e-4, 0, 0], [0, 4e-4, 0], [0, 0, 4e-4]],
        },
    )
    assert r.status_code == 200
    wait_until(lambda: (s := state(client))["localized"] and dist(s["pose"], s["sim_truth"]) < 0.05,
               what="localized at the true pose")
    r = client.post(
        "/api/missions",
        json={
            "name": "two bays",
            "steps": [
                {"type": "navigate", "station": "bay_1", "xy_tolerance": 0.10, "yaw_tolerance": 0.05},
                {"type": "navigate", "station": "bay_2", "xy_tolerance": 0.10, "yaw_tolerance": 0.05},
            ],
        },
    )
    assert r.status_code == 201, r.text
    m = wait_mission(client, r.json()["id"])
    assert m["status"] == "succeeded", (m.get("reason"), m.get("steps"), state(client).get("errors"))
    s = state(client)
    # measured against the simulator's ground truth: the tolerance plus the localization error
    assert dist(s["sim_truth"], stations["bay_2"]) < 0.10 + 0.05, s["sim_truth"]
    run = client.get(f"/api/runs/{m['run_id']}").json()
    assert run["outcome"] == "succeeded"
    est, tru = run["trajectory"]["estimate"], run["trajectory"]["truth"]
    assert len(est) >= 10 and len(tru) == len(est)
    # the recorded path visits bay_1 and ends at bay_2, in ground truth
    assert min(math.hypot(x - stations["bay_1"]["x"], y - stations["bay_1"]["y"]) for x, y, _ in tru) < 0.2
    assert math.hypot(tru[-1][0] - stations["bay_2"]["x"], tru[-1][1] - stations["bay_2"]["y"]) < 0.15
    assert run["distance_m"] > 4.0
    # the run's error figures agree with its own trajectory (max over every state >= over the samples;
    # the final error is the last sample's)
    errs = [math.hypot(e[0] - t[0], e[1] - t[1]) for e, t in zip(est, tru, strict=True)]
    assert run["max_error_m"] >= max(errs) - 1e-9
    assert run["final_error_m"] == pytest.approx(errs[-1], abs=1e-9)
    assert [e["kind"] for e in run["events"]].count("step") == 2
    # the run's MCAP recording: scans, odometry, estimate, frames, plan and truth, Foxglove schemas
    assert run["recording"] == f"/api/runs/{run['id']}/recording.mcap"
    rec = client.get(run["recording"])
    assert rec.status_code == 200 and rec.headers["content-type"] == "application/octet-stream"
    with io.BytesIO(rec.content) as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    topics = {c.topic: (summary.schemas[c.schema_id].name, counts[c.id]) for c in summary.channels.values()}
    assert {t: v[0] for t, v in topics.items()} == CHANNELS
    assert topics["/scan"][1] > 100 and topics["/sim/truth"][1] == topics["/pose"][1]
    path = tmp_path / "run.mcap"
    path.write_bytes(rec.content)
    scans = read_mcap(path)  # what `forklift map build run.mcap --format mcap` reads
    assert len(scans) == topics["/scan"][1] and scans[-1].odom.distance_to(scans[0].odom) > 3.0
    assert client.get("/api/runs/999999/recording.mcap").status_code == 404


def test_pause_resume_cancel_on_the_real_navigator(live):
    _, client, _ = live
    r = client.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_3"}]})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    wait_until(
        lambda: (
            state(client)["navigation"]["state"] == "following" and abs(state(client)["velocity"]["v"]) > 0.05
        ),
        timeout=60,
        what="robot driving",
    )
    assert client.post(f"/api/missions/{mid}/pause").json()["status"] == "paused"
    wait_until(lambda: state(client)["navigation"]["state"] == "paused", timeout=20, what="navigator paused")
    wait_until(lambda: abs(state(client)["velocity"]["v"]) < 0.01, timeout=20, what="robot stopped")
    t0 = state(client)["sim_truth"]
    time.sleep(1.0)  # 5 s of robot time
    assert dist(state(client)["sim_truth"], t0) < 0.02  # it really stands (ground truth)
    assert client.post(f"/api/missions/{mid}/resume").json()["status"] == "running"
    wait_until(lambda: dist(state(client)["sim_truth"], t0) > 0.10, timeout=60, what="moving again")
    assert client.post(f"/api/missions/{mid}/cancel").json()["status"] == "canceled"
    wait_until(
        lambda: state(client)["navigation"]["state"] == "canceled", timeout=20, what="navigator canceled"
    )
    wait_until(lambda: abs(state(client)["velocity"]["v"]) < 0.01, timeout=20, what="stopped after cancel")
    run_id = client.get(f"/api/missions/{mid}").json()["run_id"]
    assert client.get(f"/api/runs/{run_id}").json()["outcome"] == "canceled"


def test_websocket_streams_live_state_with_scan(live):
    _, _, port = live
    with connect(f"ws://127.0.0.1:{port}/api/ws?token={ADMIN}", open_timeout=10) as ws:
        msgs = [json.loads(ws.recv(timeout=10)) for _ in range(3)]
    assert all(m["type"] == "state" for m in msgs)
    assert len(msgs[-1]["state"]["scan_points"]) > 10
    assert msgs[-1]["state"]["stamp"] > msgs[0]["state"]["stamp"]
    with (
        pytest.raises(InvalidStatus, match="403"),
        connect(f"ws://127.0.0.1:{port}/api/ws?token=wrong", open_timeout=10) as ws,
    ):
        ws.recv(timeout=5)


def test_killed_mid_mission_reported_restarted_and_failed(live):
    station, client, _ = live
    r = client.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_3"}]})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    wait_until(
        lambda: state(client)["navigation"]["state"] in ("following", "recovering"),
        timeout=60,
        what="robot under way",
    )
    pid = state(client)["process"]["pid"]
    os.kill(pid, signal.SIGKILL)
    m = wait_mission(client, mid, timeout=30)
    assert m["status"] == "failed" and "killed by signal SIGKILL" in m["reason"]
    wait_until(
        lambda: (
            (s := state(client))["process"]["alive"]
            and s["process"]["pid"] != pid
            and s.get("stamp") is not None
            and s["process"]["restarts"] == 1
        ),
        timeout=120,
        what="restart",
    )
    time.sleep(0.5)
    s = state(client)
    assert s["localized"] is False and "not_localized" in [e["code"] for e in s["errors"]]
    assert client.post("/api/missions", json={"steps": [{"type": "wait", "seconds": 1}]}).status_code == 409
    # the new simulated world starts at the start station again; tell the robot so
    start = next(x for x in client.get("/api/stations").json() if x["name"] == "start")
    assert (
        client.post("/api/robot/initial-pose", json={k: start[k] for k in ("x", "y", "yaw")}).status_code
        == 200
    )
    wait_until(lambda: state(client)["localized"], timeout=30, what="localized after restart")
    assert station.supervisor.restarts == 1
