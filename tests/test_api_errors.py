"""Robot errors over the API: each with the time it began, acknowledged one by one or all at once
apart from the e-stop itself (acknowledging is not releasing), and the error book's rule that a
fatal error stays listed when acknowledged. Over real HTTP (uvicorn on loopback), a real SQLite file,
the test-only fake robot process (tests/fake_robot.py)."""

from __future__ import annotations

import datetime as dt
import time

import pytest
from server_support import fake_station_server, wait_until

from server.errors import ErrorBook

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with fake_station_server(tmp_path_factory.mktemp("api_errors")) as served:
        yield served


def state(client, full: bool = False) -> dict:
    return client.get(f"/api/robot/state?full={'true' if full else 'false'}").json()


def press_estop(client, what: str) -> dict:
    """E-stop, then the robot state once it shows the e-stop and its error."""
    assert client.post("/api/robot/estop").status_code == 200
    return wait_until(
        lambda: (x := state(client))["estop"] and "drive_fault" in [e["code"] for e in x["errors"]] and x,
        timeout=10,
        what=what,
    )


def token(client, role: str, name: str) -> tuple[int, str]:
    r = client.post("/api/tokens", json={"name": name, "role": role})
    assert r.status_code == 201, r.text
    return r.json()["id"], r.json()["token"]


# --- errors -------------------------------------------------------------------------------------
def test_errors_have_timestamps_and_are_acknowledged_apart_from_the_estop(srv):
    _, client, _ = srv
    _, op = token(client, "operator", "op-errors")
    _, viewer = token(client, "viewer", "viewer-errors")
    opc = {"Authorization": f"Bearer {op}"}
    t_before = dt.datetime.now(dt.UTC)
    s = press_estop(client, "estop error")
    e = next(e for e in s["errors"] if e["code"] == "drive_fault")
    since = dt.datetime.fromisoformat(e["since"])
    assert since >= t_before - dt.timedelta(seconds=1)
    assert e["since_robot_t"] is not None and e["since_robot_t"] <= s["stamp"]
    assert e["acknowledged"] is False
    fake = next(e for e in s["errors"] if e["code"] == "fake_map")
    assert dt.datetime.fromisoformat(fake["since"]) < since  # open since the robot started

    r = client.post("/api/robot/errors/clear", headers={"Authorization": f"Bearer {viewer}"})
    assert r.status_code == 403
    r = client.post("/api/robot/errors/clear", headers=opc, json={"codes": ["no_such_code"]})
    assert r.status_code == 422 and "no_such_code" in r.json()["detail"]
    r = client.post("/api/robot/errors/clear", headers=opc, json={"codes": ["drive_fault"]})
    assert r.status_code == 200 and r.json()["acknowledged"] == ["drive_fault"]

    s = state(client)
    assert s["estop"] is True  # acknowledging is not releasing
    assert [e["code"] for e in s["errors"]] == ["fake_map"]
    assert [e["code"] for e in s["acknowledged_errors"]] == ["drive_fault"]
    assert s["acknowledged_errors"][0]["since"] == e["since"]

    assert client.post("/api/robot/reset", headers=opc).status_code == 200
    wait_until(lambda: not state(client)["estop"], timeout=10, what="estop released")
    wait_until(lambda: not state(client)["acknowledged_errors"], timeout=10, what="occurrence ended")
    time.sleep(0.05)
    s = press_estop(client, "the estop error again, unacknowledged")
    again = next(e for e in s["errors"] if e["code"] == "drive_fault")
    assert again["acknowledged"] is False and again["since"] > e["since"]
    # no codes: everything listed
    r = client.post("/api/robot/errors/clear", headers=opc)
    assert r.json()["acknowledged"] == ["drive_fault", "fake_map"]
    assert state(client)["errors"] == []
    assert client.post("/api/robot/reset", headers=opc).status_code == 200
    wait_until(lambda: not state(client)["estop"], timeout=10, what="estop released")
    audit = client.get("/api/audit").json()
    rows = audit if isinstance(audit, list) else audit["rows"]
    assert any(r["action"] == "errors_clear" and r["who"] == "op-errors" for r in rows)
    assert client.post("/api/missions/resume-queue", headers=opc).status_code == 200  # held since the e-stop


def test_fatal_errors_stay_listed_when_acknowledged():
    book = ErrorBook()
    book.observe("robot", ["drive_fault", "low_score"], robot_t=3.0)
    assert book.acknowledge() == ["drive_fault", "low_score"]
    listed, acked = book.annotate(
        "robot",
        [
            {"code": "drive_fault", "message": "m", "level": "fatal"},
            {"code": "low_score", "message": "m", "level": "warning"},
        ],
    )
    assert [(e["code"], e["acknowledged"]) for e in listed] == [("drive_fault", True)]
    assert [e["code"] for e in acked] == ["low_score"]
    assert listed[0]["since_robot_t"] == 3.0
    book.observe("robot", ["drive_fault"], robot_t=4.0)
    book.observe("robot", ["drive_fault", "low_score"], robot_t=5.0)
    listed, acked = book.annotate("robot", [{"code": "low_score", "message": "m", "level": "warning"}])
    assert acked == [] and listed[0]["acknowledged"] is False and listed[0]["since_robot_t"] == 5.0
