"""REST API through httpx's ASGI transport, against a real SQLite file and a real robot *process*.

The robot process here is the test-only fake (tests/fake_robot.py: straight-line motion, instant
answers) because these tests are about the API's contract: roles, validation, the mission queue's
statuses, map versions. The real navigation stack runs in tests/test_api_live.py.
"""

from __future__ import annotations

import base64
import io
import zipfile

import numpy as np
import pytest
from server_support import ADMIN, FAKE_TARGET, SyncASGIClient, make_map, wait_until

from server.app import create_app
from server.settings import Settings
from server.station import Station

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    d = tmp_path_factory.mktemp("api")
    s = Settings(
        data_dir=d / "data",
        map=make_map(d),
        viser_port=0,
        admin_token=ADMIN,
        sim_speed=20.0,
        restart_delay_s=0.2,
    )
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    st.supervisor.wait_for_state(timeout=60)
    yield st
    st.stop()


@pytest.fixture(scope="module")
def app(station):
    return create_app(station, manage_station=False)


@pytest.fixture(scope="module")
def admin(app):
    c = SyncASGIClient(app, ADMIN)
    yield c
    c.close()


def make_client(app, admin, role: str) -> SyncASGIClient:
    r = admin.post("/api/tokens", json={"name": f"{role}-user", "role": role})
    assert r.status_code == 201, r.text
    return SyncASGIClient(app, r.json()["token"])


@pytest.fixture(scope="module")
def viewer(app, admin):
    c = make_client(app, admin, "viewer")
    yield c
    c.close()


@pytest.fixture(scope="module")
def operator(app, admin):
    c = make_client(app, admin, "operator")
    yield c
    c.close()


def wait_idle(station):
    wait_until(lambda: not station.missions.busy(), timeout=30, what="mission queue to drain")


def wait_status(client, mid: int, statuses: tuple[str, ...], timeout: float = 30.0) -> dict:
    return wait_until(
        lambda: (m := client.get(f"/api/missions/{mid}").json())["status"] in statuses and m,
        timeout=timeout,
        what=f"mission {mid} in {statuses}",
    )


def counts(station) -> dict[str, int]:
    return {
        t: station.store.query(f"select count(*) as n from {t}")[0]["n"]
        for t in ("missions", "mission_steps", "map_versions", "maps", "tokens", "runs", "audit")
    }


# --- access control ---------------------------------------------------------------------------
def test_health_needs_no_token_and_reports_robot(app):
    c = SyncASGIClient(app, None)
    r = c.get("/api/health")
    c.close()
    assert r.status_code == 200
    assert r.json()["robot_alive"] is True


def test_missing_and_wrong_token_are_401(app):
    anon = SyncASGIClient(app, None)
    bad = SyncASGIClient(app, "not-a-real-token-xxxxxxxx")
    try:
        r = anon.get("/api/robot/state")
        assert r.status_code == 401 and "bearer" in r.json()["detail"].lower()
        r = bad.get("/api/robot/state")
        assert r.status_code == 401 and "unknown" in r.json()["detail"]
        assert anon.post("/api/robot/estop").status_code == 401
    finally:
        anon.close()
        bad.close()


def test_viewer_cannot_start_a_mission_or_edit_maps(station, viewer):
    before = counts(station)
    r = viewer.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_1"}]})
    assert r.status_code == 403 and "operator" in r.json()["detail"]
    r = viewer.post(
        "/api/maps/test_station/edits",
        json={"ops": [{"op": "cells", "cells": [[10, 10]], "value": "occupied"}]},
    )
    assert r.status_code == 403
    assert viewer.post("/api/robot/teleop", json={"v": 0.1, "w": 0}).status_code == 403
    assert viewer.post("/api/tokens", json={"name": "x", "role": "admin"}).status_code == 403
    assert counts(station) == before
    # but the viewer reads the state
    assert viewer.get("/api/robot/state").status_code == 200


def test_operator_cannot_manage_maps_or_tokens(operator):
    assert operator.post("/api/maps/test_station/activate", json={}).status_code == 403
    assert operator.get("/api/tokens").status_code == 403


def test_estop_is_available_to_every_role_and_audited(station, viewer, operator):
    r = viewer.post("/api/robot/estop")
    assert r.status_code == 200
    wait_until(lambda: station.supervisor.latest().estop, what="e-stop in the robot state")
    # teleop refused while e-stopped, reset needs an operator
    assert operator.post("/api/robot/teleop", json={"v": 0.1, "w": 0.0}).status_code == 409
    assert viewer.post("/api/robot/reset").status_code == 403
    assert operator.post("/api/robot/reset").status_code == 200
    wait_until(lambda: not station.supervisor.latest().estop, what="e-stop released")
    rows = station.store.query("select who, action from audit where action in ('estop', 'reset') order by id")
    assert ("viewer-user", "estop") in {(r["who"], r["action"]) for r in rows}
    assert ("operator-user", "reset") in {(r["who"], r["action"]) for r in rows}
    assert operator.post("/api/missions/resume-queue").status_code == 200  # leave the queue running


def test_reset_leaves_the_queue_held_until_an_operator_resumes_it(station, viewer, operator):
    """EN ISO 13850: releasing the e-stop never starts motion; an operator resumes the queue."""
    wait_idle(station)
    assert operator.post("/api/robot/estop").status_code == 200
    wait_until(lambda: station.supervisor.latest().estop, what="e-stop")
    r = operator.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_2"}]})
    assert r.status_code == 201, r.text  # held, not refused: the answer says so
    m = r.json()
    mid = m["id"]
    assert m["status"] == "queued" and "e-stop is active" in m["queue_held"] and m["queue_resume_required"]
    s = operator.get("/api/robot/state").json()
    assert "e-stop is active" in s["queue_held"] and s["queue_resume_required"] is True
    assert operator.post("/api/missions/resume-queue").status_code == 409  # not while pressed
    assert operator.post("/api/robot/reset").status_code == 200
    wait_until(lambda: not station.supervisor.latest().estop, what="e-stop released")
    released = station.supervisor.latest()
    # several seconds of robot time after the release: the mission has not started, nothing moved
    wait_until(lambda: station.supervisor.latest().stamp > released.stamp + 5.0, what="5 s of robot time")
    later = station.supervisor.latest()
    assert operator.get(f"/api/missions/{mid}").json()["status"] == "queued"
    assert later.nav_state == released.nav_state and later.goal == released.goal
    assert later.pose.distance_to(released.pose) < 1e-9 and later.v == 0.0
    s = operator.get("/api/robot/state").json()
    assert s["queue_resume_required"] is True and "operator must resume the queue" in s["queue_held"]
    # the explicit start: operators only, audited
    assert viewer.post("/api/missions/resume-queue").status_code == 403
    r = operator.post("/api/missions/resume-queue")
    assert r.status_code == 200 and r.json()["resumed"] is True and r.json()["queue_resume_required"] is False
    assert wait_status(operator, mid, ("succeeded", "failed"))["status"] == "succeeded"
    rows = station.store.query("select who, action from audit where action = 'queue_resume'")
    assert ("operator-user", "queue_resume") in {(x["who"], x["action"]) for x in rows}
    assert operator.get("/api/robot/state").json()["queue_resume_required"] is False


def test_tokens_are_stored_hashed(station, admin):
    r = admin.post("/api/tokens", json={"name": "hash-check", "role": "viewer"})
    token = r.json()["token"]
    dump = "\n".join(station.store.db.iterdump())
    assert token not in dump and ADMIN not in dump
    assert admin.get("/api/auth/me").json()["role"] == "admin"
    tid = r.json()["id"]
    assert admin.delete(f"/api/tokens/{tid}").status_code == 200
    c = SyncASGIClient(create_app(station, manage_station=False), token)
    assert c.get("/api/robot/state").status_code == 401  # revoked
    c.close()


# --- robot -------------------------------------------------------------------------------------
def test_state_has_vda5050_fields_and_sim_truth(viewer):
    s = viewer.get("/api/robot/state?full=true").json()
    for key in (
        "pose",
        "covariance",
        "localized",
        "localization_score",
        "velocity",
        "drives_ok",
        "homed",
        "navigation",
        "mission",
        "errors",
        "estop",
        "sim_truth",
        "scan_points",
        "particles",
    ):
        assert key in s, key
    assert len(s["covariance"]) == 3


def test_initial_pose_moves_the_estimate(station, operator):
    r = operator.post("/api/robot/initial-pose", json={"x": 3.0, "y": 3.0, "yaw": 0.5})
    assert r.status_code == 200
    s = wait_until(
        lambda: (p := operator.get("/api/robot/state").json()["pose"])["x"] == 3.0 and p, what="pose set"
    )
    assert s["y"] == 3.0 and s["yaw"] == pytest.approx(0.5)


def test_teleop_moves_then_deadman_stops(station, operator):
    wait_idle(station)
    x0 = station.supervisor.latest().pose
    for _ in range(3):
        assert operator.post("/api/robot/teleop", json={"v": 0.5, "w": 0.0}).status_code == 200
    # three commands in a row are one driving session in the audit log
    rows = station.store.query("select who from audit where action = 'teleop'")
    assert [r["who"] for r in rows] == ["operator-user"]
    moved = wait_until(lambda: station.supervisor.latest().pose.distance_to(x0) > 0.05, what="teleop motion")
    assert moved
    # after the deadman time (robot clock) the pose stops changing
    wait_until(lambda: station.supervisor.latest().v == 0.0, what="deadman stop")
    p1 = station.supervisor.latest().pose
    wait_until(lambda: station.supervisor.states_received > 0, what="")
    import time

    time.sleep(0.3)
    assert station.supervisor.latest().pose.distance_to(p1) < 1e-9


# --- missions -----------------------------------------------------------------------------------
def test_two_step_mission_to_stations_succeeds_and_is_recorded(station, operator):
    wait_idle(station)
    r = operator.post(
        "/api/missions",
        json={
            "name": "two bays",
            "steps": [{"type": "navigate", "station": "bay_1"}, {"type": "navigate", "station": "bay_2"}],
        },
    )
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["status"] in ("queued", "running") and [s["goal"]["x"] for s in m["steps"]] == [5.0, 5.0]
    done = wait_status(operator, m["id"], ("succeeded", "failed", "canceled"))
    assert done["status"] == "succeeded", done
    assert [s["status"] for s in done["steps"]] == ["succeeded", "succeeded"]
    pose = station.supervisor.latest().pose
    assert pose.distance_to(station.stations()["bay_2"]) < 0.05
    run = operator.get(f"/api/runs/{done['run_id']}").json()
    assert run["outcome"] == "succeeded" and run["mission_id"] == m["id"]
    assert len(run["trajectory"]["estimate"]) >= 5 and len(run["trajectory"]["truth"]) >= 5
    assert run["distance_m"] > 3.0
    kinds = [e["kind"] for e in run["events"]]
    assert kinds[0] == "start" and kinds.count("step") == 2 and kinds[-1] == "end"
    assert any(r["id"] == run["id"] for r in operator.get("/api/runs").json())


def test_lift_and_wait_steps(station, operator):
    wait_idle(station)
    r = operator.post(
        "/api/missions", json={"steps": [{"type": "lift", "height": 0.2}, {"type": "wait", "seconds": 2}]}
    )
    done = wait_status(operator, r.json()["id"], ("succeeded", "failed", "canceled"))
    assert done["status"] == "succeeded", done
    assert abs(station.supervisor.latest().lift_height_m - 0.2) < 0.006


def test_queue_runs_in_order_and_cancel_a_queued_one(station, operator):
    wait_idle(station)
    a = operator.post("/api/missions", json={"steps": [{"type": "navigate", "station": "start"}]}).json()
    b = operator.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_1"}]}).json()
    c = operator.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_2"}]}).json()
    assert operator.post(f"/api/missions/{b['id']}/cancel").json()["status"] == "canceled"
    done_c = wait_status(operator, c["id"], ("succeeded", "failed"))
    done_a = operator.get(f"/api/missions/{a['id']}").json()
    assert done_a["status"] == "succeeded" and done_c["status"] == "succeeded"
    assert done_a["ended_at"] <= done_c["started_at"]
    assert operator.get(f"/api/missions/{b['id']}").json()["started_at"] is None


def test_pause_resume_and_cancel_a_running_mission(station, operator):
    wait_idle(station)
    operator.post("/api/robot/initial-pose", json={"x": 1.0, "y": 1.0, "yaw": 0.0})
    r = operator.post("/api/missions", json={"steps": [{"type": "navigate", "pose": {"x": 8.5, "y": 6.5}}]})
    mid = r.json()["id"]
    wait_until(lambda: station.supervisor.latest().nav_state == "following", what="robot following")
    p = operator.post(f"/api/missions/{mid}/pause")
    assert p.status_code == 200 and p.json()["status"] == "paused"
    wait_until(lambda: station.supervisor.latest().nav_state == "paused", what="robot paused")
    x_paused = station.supervisor.latest().pose
    import time

    time.sleep(0.3)
    assert station.supervisor.latest().pose.distance_to(x_paused) < 1e-9  # it really stopped
    assert operator.post(f"/api/missions/{mid}/pause").status_code == 409  # already paused
    assert operator.post("/api/robot/teleop", json={"v": 0.1, "w": 0}).status_code == 409  # mission active
    assert operator.post(f"/api/missions/{mid}/resume").json()["status"] == "running"
    wait_until(lambda: station.supervisor.latest().pose.distance_to(x_paused) > 0.05, what="moving again")
    c = operator.post(f"/api/missions/{mid}/cancel")
    assert c.status_code == 200 and c.json()["status"] == "canceled"
    wait_until(lambda: station.supervisor.latest().nav_state == "canceled", what="robot canceled")
    assert operator.post(f"/api/missions/{mid}/resume").status_code == 409
    run = operator.get(f"/api/runs/{c.json()['run_id']}").json()
    assert run["outcome"] == "canceled"
    assert {"paused", "resumed"} <= {e["kind"] for e in run["events"]}


def test_navigation_failure_fails_the_mission_with_the_reason(station, operator):
    wait_idle(station)
    r = operator.post(
        "/api/missions",
        json={
            "steps": [
                # free on the map (so accepted), but the fake robot's sensors see an obstacle there
                {"type": "navigate", "pose": {"x": 7.0, "y": 4.0}},
                {"type": "navigate", "station": "bay_1"},
            ]
        },
    )
    done = wait_status(operator, r.json()["id"], ("succeeded", "failed", "canceled"))
    assert done["status"] == "failed" and "goal lies in an obstacle" in done["reason"]
    assert [s["status"] for s in done["steps"]] == ["failed", "canceled"]
    assert operator.get(f"/api/runs/{done['run_id']}").json()["outcome"] == "failed"


def test_goal_outside_the_map_is_refused(operator):
    r = operator.post("/api/missions", json={"steps": [{"type": "navigate", "pose": {"x": 1500, "y": 1}}]})
    assert r.status_code == 422 and "outside the active map" in r.json()["detail"]


def test_goal_shortcut_queues_a_one_step_mission(station, operator):
    wait_idle(station)
    r = operator.post("/api/robot/goal", json={"station": "bay_1"})
    assert r.status_code == 201 and len(r.json()["steps"]) == 1
    assert wait_status(operator, r.json()["id"], ("succeeded", "failed"))["status"] == "succeeded"


# --- bad input: 4xx with a message, nothing changes -------------------------------------------------
BAD = [
    ("POST", "/api/robot/initial-pose", {"x": "a", "y": 0}, 422),
    ("POST", "/api/robot/initial-pose", {"x": 1, "y": 1, "yaw": 0, "covariance": [[1, 2], [3, 4]]}, 422),
    (
        "POST",
        "/api/robot/initial-pose",
        {"x": 1, "y": 1, "covariance": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]},
        422,
    ),
    ("POST", "/api/robot/initial-pose", {"x": 100, "y": 1}, 422),
    ("POST", "/api/robot/initial-pose", {"x": 1, "y": 1, "extra": 3}, 422),
    ("POST", "/api/robot/teleop", {"v": 5, "w": 0}, 422),
    ("POST", "/api/robot/teleop", {"v": 0.1}, 422),
    ("POST", "/api/robot/goal", {"station": "nowhere"}, 422),
    ("POST", "/api/robot/goal", {"station": "bay_1", "pose": {"x": 1, "y": 1}}, 422),
    ("POST", "/api/missions", {"steps": []}, 422),
    ("POST", "/api/missions", {"steps": [{"type": "fly"}]}, 422),
    ("POST", "/api/missions", {"steps": [{"type": "navigate"}]}, 422),
    ("POST", "/api/missions", {"steps": [{"type": "navigate", "station": "nowhere"}]}, 422),
    (
        "POST",
        "/api/missions",
        {"steps": [{"type": "navigate", "station": "bay_1"}, {"type": "lift", "height": 2.0}]},
        422,
    ),
    ("POST", "/api/missions", {"steps": [{"type": "wait", "seconds": -1}]}, 422),
    ("POST", "/api/missions", {"steps": [{"type": "dock", "station": "bay_1", "xy_tolerance": 0}]}, 422),
    ("POST", "/api/missions", {"steps": [{"type": "lift", "hieght": 0.1}]}, 422),
    ("POST", "/api/missions/999999/pause", None, 404),
    ("POST", "/api/missions/999999/resume", None, 404),
    ("POST", "/api/missions/999999/cancel", None, 404),
    ("GET", "/api/missions/999999", None, 404),
    ("GET", "/api/missions?status=bogus", None, 422),
    ("GET", "/api/runs/999999", None, 404),
    ("POST", "/api/maps", {"name": "bad", "yaml": "image: x.pgm\n", "image_base64": "AAAA"}, 422),
    ("POST", "/api/maps", {"name": "bad", "yaml": "resolution: 0.05", "image_base64": "%%%"}, 422),
    ("POST", "/api/maps", {"name": "../evil", "yaml": "x", "image_base64": ""}, 422),
    (
        "POST",
        "/api/maps/test_station/edits",
        {"ops": [{"op": "cells", "cells": [[99999, 0]], "value": "free"}]},
        422,
    ),
    (
        "POST",
        "/api/maps/test_station/edits",
        {"ops": [{"op": "cells", "cells": [[1, 1]], "value": "blue"}]},
        422,
    ),
    (
        "POST",
        "/api/maps/test_station/edits",
        {"ops": [{"op": "set_station", "name": "far", "pose": {"x": 50, "y": 50}}]},
        422,
    ),
    ("POST", "/api/maps/test_station/edits", {"ops": [{"op": "remove_station", "name": "start"}]}, 422),
    (
        "POST",
        "/api/maps/test_station/edits",
        {
            "ops": [
                {
                    "op": "set_zone",
                    "zone": {"name": "s", "kind": "speed", "polygon": [[1, 1], [2, 1], [2, 2]]},
                }
            ]
        },
        422,
    ),
    # a valid op followed by an invalid one: the whole edit is refused
    (
        "POST",
        "/api/maps/test_station/edits",
        {
            "ops": [
                {"op": "cells", "cells": [[5, 5]], "value": "occupied"},
                {"op": "remove_zone", "name": "none"},
            ]
        },
        422,
    ),
    ("POST", "/api/maps/nomap/edits", {"ops": [{"op": "cells", "cells": [[1, 1]], "value": "free"}]}, 404),
    ("POST", "/api/maps/test_station/versions/999/restore", None, 404),
    ("POST", "/api/maps/test_station/activate", {"version": 999}, 404),
    ("POST", "/api/maps/test_station/zip", None, 422),
    ("GET", "/api/maps/nomap", None, 404),
    ("GET", "/api/maps/test_station/files/passwd", None, 404),
    ("POST", "/api/tokens", {"name": "x", "role": "god"}, 422),
    ("DELETE", "/api/tokens/99999", None, 404),
]


@pytest.mark.parametrize(("method", "path", "body", "status"), BAD, ids=[f"{m} {p}" for m, p, _, _ in BAD])
def test_bad_input_is_4xx_with_message_and_changes_nothing(station, admin, method, path, body, status):
    wait_idle(station)
    before = counts(station)
    pose_before = station.supervisor.latest().pose
    kw = {"json": body} if body is not None else {}
    r = admin.request(method, path, **kw)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and len(detail) > 5
    assert counts(station) == before
    assert station.supervisor.latest().pose == pose_before


# --- maps ---------------------------------------------------------------------------------------
def test_map_edit_creates_a_version_and_can_be_undone(station, admin, viewer):
    wait_idle(station)
    head = admin.get("/api/maps/test_station").json()
    v0 = head["version"]
    grid0 = base64.b64decode(admin.get("/api/maps/test_station/grid").json()["data"])
    r = admin.post(
        "/api/maps/test_station/edits",
        json={
            "note": "block a cell, add a bay",
            "ops": [
                {"op": "cells", "cells": [[40, 40], [41, 40]], "value": "occupied"},
                {
                    "op": "polygon",
                    "polygon": [[6.0, 6.0], [6.5, 6.0], [6.5, 6.5], [6.0, 6.5]],
                    "value": "unknown",
                },
                {"op": "set_station", "name": "bay_3", "pose": {"x": 7.0, "y": 2.0, "yaw": 3.14}},
                {
                    "op": "set_zone",
                    "zone": {"name": "wash", "kind": "keepout", "polygon": [[3, 5], [4, 5], [4, 6]]},
                },
                {
                    "op": "set_zone",
                    "zone": {
                        "name": "slow",
                        "kind": "speed",
                        "max_speed_mps": 0.2,
                        "polygon": [[1, 5], [2, 5], [2, 6]],
                    },
                },
            ],
        },
    )
    assert r.status_code == 201, r.text
    assert r.json()["version"] == v0 + 1
    g1 = admin.get("/api/maps/test_station/grid").json()
    data1 = base64.b64decode(g1["data"])
    w = g1["width"]
    assert data1[40 * w + 40] == 100 and data1[40 * w + 41] == 100 and grid0[40 * w + 40] == 0
    assert (data1[int(6.25 / 0.05) * w + int(6.25 / 0.05)] & 0xFF) == 0xFF  # -1 unknown
    assert "bay_3" in g1["stations"] and {z["name"] for z in g1["zones"]} == {"wash", "slow"}
    # the download is a ROS map set that carries the edit
    z = zipfile.ZipFile(io.BytesIO(viewer.get("/api/maps/test_station/download").content))
    assert {"test_station.yaml", "test_station.stations.yaml"} <= set(z.namelist())
    assert b"bay_3" in z.read("test_station.stations.yaml")
    # undo = restore the previous version (a new version; nothing lost)
    r = admin.post(f"/api/maps/test_station/versions/{v0}/restore")
    assert r.status_code == 201 and r.json()["version"] == v0 + 2
    assert base64.b64decode(admin.get("/api/maps/test_station/grid").json()["data"]) == grid0
    versions = admin.get("/api/maps/test_station/versions").json()
    assert [v["version"] for v in versions][-3:] == [v0, v0 + 1, v0 + 2]
    assert "bay_3" in admin.get(f"/api/maps/test_station?version={v0 + 1}").json()["stations"]
    audit = station.store.query("select action from audit where action like 'map_%'")
    assert {"map_edit", "map_restore"} <= {a["action"] for a in audit}


def test_map_upload_roundtrip_and_activate(station, admin, operator):
    wait_idle(station)
    data = admin.get("/api/maps/test_station/download").content
    r = admin.post("/api/maps/copy_station/zip", content=data, headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    z = zipfile.ZipFile(io.BytesIO(data))
    pgm = next(n for n in z.namelist() if n.endswith(".pgm"))
    again = admin.get(f"/api/maps/copy_station/files/{pgm}").content
    assert again == z.read(pgm)  # the image comes back byte for byte
    # JSON upload of the same files, then activate it: the robot gets SetMap, stations follow
    body = {
        "name": "json_station",
        "yaml": z.read("test_station.yaml").decode(),
        "image_base64": base64.b64encode(z.read(pgm)).decode(),
        "stations": z.read("test_station.stations.yaml").decode(),
    }
    assert admin.post("/api/maps", json=body).status_code == 201
    r = admin.post("/api/maps/json_station/activate", json={})
    assert r.status_code == 200, r.text
    assert station.supervisor.config.map_yaml == r.json()["path"]
    names = {m["name"]: m for m in admin.get("/api/maps").json()}
    assert names["json_station"]["active"] and not names["test_station"]["active"]
    assert {s["name"] for s in operator.get("/api/stations").json()} >= {"start", "bay_1", "bay_2"}
    r = admin.post("/api/maps/test_station/activate", json={})
    assert r.status_code == 200


def test_openapi_lists_the_endpoints(app):
    c = SyncASGIClient(app, None)
    spec = c.get("/openapi.json").json()
    assert c.get("/docs").status_code == 200
    c.close()
    paths = set(spec["paths"])
    for p in (
        "/api/health",
        "/api/robot/state",
        "/api/robot/initial-pose",
        "/api/robot/estop",
        "/api/robot/reset",
        "/api/robot/teleop",
        "/api/missions",
        "/api/missions/{mission_id}/pause",
        "/api/stations",
        "/api/maps",
        "/api/maps/{name}/edits",
        "/api/runs",
        "/api/runs/{run_id}",
    ):
        assert p in paths, p


def test_console_is_served_at_root(app):
    c = SyncASGIClient(app, None)
    r = c.get("/")
    c.close()
    assert r.status_code == 200 and "<html" in r.text.lower()


def test_robot_info_gives_the_footprint_and_3d_link(viewer):
    from robot.footprint import footprint_parts

    info = viewer.get("/api/robot/info").json()
    parts = footprint_parts()
    assert np.allclose(info["footprint"]["chassis"], parts[0])
    assert np.allclose(info["footprint"]["tines"], parts[1:])
    assert info["map"]["name"] == "test_station" and info["viser_url"] is None  # view off here


def test_timing_reports_state_arrivals(station, viewer):
    t = viewer.get("/api/robot/timing?window_s=2").json()
    assert t["n"] > 10 and t["wall_interval_s"]["mean"] > 0
    assert viewer.get("/api/robot/timing?window_s=0").status_code == 422


def test_global_localization_needs_an_operator_and_is_audited(station, viewer, operator):
    wait_idle(station)
    assert viewer.post("/api/robot/global-localization").status_code == 403
    assert operator.post("/api/robot/global-localization").status_code == 200
    assert station.store.query("select who from audit where action = 'global_localization'")[-1]["who"] == (
        "operator-user"
    )


def test_docs_are_served_without_internet(app):
    """Swagger UI and its scripts come from this server (a station has no CDN), and the spec lists the API."""
    c = SyncASGIClient(app, None)
    page = c.get("/docs")
    js = c.get("/docs-assets/swagger-ui-bundle.js")
    spec = c.get("/openapi.json").json()
    c.close()
    assert page.status_code == 200
    assert "/docs-assets/swagger-ui-bundle.js" in page.text
    assert "cdn" not in page.text.lower()
    assert js.status_code == 200 and len(js.content) > 100_000
    assert "/api/missions" in spec["paths"] and "/api/robot/state" in spec["paths"]
