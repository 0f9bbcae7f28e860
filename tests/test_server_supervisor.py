"""The supervisor's kill/restart path: a robot process killed mid-mission is reported, restarted
with the last known map, reported not localized until a pose is set, and the mission fails.

Runs against the test-only fake robot process (tests/fake_robot.py) because what is tested is the
process handling (real spawn, real SIGKILL, real queues); tests/test_api_live.py repeats the kill
against the real robot stack.
"""

from __future__ import annotations

import os
import signal

import pytest
from server_support import ADMIN, FAKE_TARGET, SyncASGIClient, make_map, wait_until

from robot.geometry import Pose2D
from robot.runtime.interface import SetInitialPose, SetMap
from server.app import create_app
from server.settings import Settings
from server.station import Station
from server.supervisor import RobotSupervisor, RobotUnavailable, describe_exit

pytestmark = pytest.mark.integration


@pytest.fixture
def station(tmp_path):
    s = Settings(
        data_dir=tmp_path / "data",
        map=make_map(tmp_path),
        viser_port=0,
        admin_token=ADMIN,
        sim_speed=5.0,
        restart_delay_s=0.2,
    )
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    st.supervisor.wait_for_state(timeout=60)
    yield st
    st.stop()


def test_describe_exit():
    assert describe_exit(-9) == "killed by signal SIGKILL"
    assert describe_exit(3) == "exited with code 3"


def test_bad_target_is_refused():
    with pytest.raises(ValueError, match="module:function"):
        RobotSupervisor(object(), target="no_colon_here")


def test_commands_reach_the_process_and_states_come_back(station):
    sup = station.supervisor
    sup.send(SetInitialPose(Pose2D(4.0, 3.0, 1.0)))
    s = sup.wait_for_state(lambda s: s.pose.x == 4.0, timeout=10)
    assert (s.pose.y, s.pose.yaw) == (3.0, 1.0)
    assert sup.states_received > 1 and sup.state_age_s() < 1.0


def test_clean_stop_ends_the_process(tmp_path):
    s = Settings(data_dir=tmp_path / "d", map=make_map(tmp_path), viser_port=0, admin_token=ADMIN)
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    st.supervisor.wait_for_state(timeout=60)
    proc = st.supervisor._proc
    st.stop()
    assert not proc.is_alive()
    assert proc.exitcode == 0  # it obeyed Shutdown rather than being terminated


def test_killed_mid_mission_is_reported_restarted_and_mission_failed(station):
    sup = station.supervisor
    app = create_app(station, manage_station=False)
    api = SyncASGIClient(app, ADMIN)
    try:
        # the last known map: activate a second version, so a restart must use it
        r = api.post(
            "/api/maps/test_station/edits",
            json={"ops": [{"op": "set_station", "name": "bay_9", "pose": {"x": 8, "y": 6}}]},
        )
        assert r.status_code == 201
        act = api.post("/api/maps/test_station/activate", json={}).json()
        wait_until(lambda: any(e.message == act["path"] for e in sup.latest().errors), what="map switched")
        r = api.post(
            "/api/missions",
            json={
                "steps": [
                    {"type": "navigate", "pose": {"x": 9.0, "y": 7.0}},
                    {"type": "navigate", "station": "bay_1"},
                ]
            },
        )
        mid = r.json()["id"]
        wait_until(lambda: sup.latest().nav_state == "following", what="mission under way")
        old_pid = sup.pid
        os.kill(old_pid, signal.SIGKILL)
        m = wait_until(
            lambda: (m := api.get(f"/api/missions/{mid}").json())["status"] == "failed" and m,
            timeout=20,
            what="mission failed",
        )
        assert "killed by signal SIGKILL" in m["reason"]
        assert [s["status"] for s in m["steps"]] == ["failed", "canceled"]
        run = api.get(f"/api/runs/{m['run_id']}").json()
        assert run["outcome"] == "failed" and "SIGKILL" in run["reason"]
        assert "robot_died" in [e["kind"] for e in run["events"]]
        # restarted: a new process, with the last map it was given
        wait_until(lambda: sup.restarts == 1 and sup.alive, timeout=30, what="restart")
        assert sup.pid != old_pid
        wait_until(
            lambda: any(e.message == act["path"] for e in (sup.latest().errors or [])),
            timeout=30,
            what="new process runs the last map",
        )
        st = api.get("/api/robot/state").json()
        assert st["localized"] is False and st["localization_score"] == 0.0
        assert "not_localized" in [e["code"] for e in st["errors"]]
        assert st["process"]["last_death"].endswith("killed by signal SIGKILL")
        # no mission until a pose is set
        r = api.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_1"}]})
        assert r.status_code == 409 and "not localized" in r.json()["detail"]
        assert api.post("/api/robot/initial-pose", json={"x": 2.0, "y": 2.0, "yaw": 0.0}).status_code == 200
        wait_until(lambda: api.get("/api/robot/state").json()["localized"], what="localized again")
        r = api.post("/api/missions", json={"steps": [{"type": "navigate", "station": "bay_9"}]})
        assert r.status_code == 201
        done = wait_until(
            lambda: (
                (m := api.get(f"/api/missions/{r.json()['id']}").json())["status"] in ("succeeded", "failed")
                and m
            ),
            timeout=30,
            what="mission after restart",
        )
        assert done["status"] == "succeeded"
        audit = station.store.query("select action from audit where who = 'robot'")
        assert {"robot_process_died", "robot_process_restarted"} <= {a["action"] for a in audit}
    finally:
        api.close()


def test_commands_while_down_are_refused_with_503(tmp_path):
    s = Settings(
        data_dir=tmp_path / "d", map=make_map(tmp_path), viser_port=0, admin_token=ADMIN, restart_delay_s=30.0
    )
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    try:
        st.supervisor.wait_for_state(timeout=60)
        os.kill(st.supervisor.pid, signal.SIGKILL)
        wait_until(lambda: not st.supervisor.alive and st.supervisor.deaths, timeout=10, what="death noticed")
        with pytest.raises(RobotUnavailable):
            st.supervisor.send(SetMap("x.yaml"))
        api = SyncASGIClient(create_app(st, manage_station=False), ADMIN)
        r = api.post("/api/robot/reset")
        assert r.status_code == 503 and "not running" in r.json()["detail"]
        r = api.post("/api/robot/estop")  # the e-stop is latched by the station instead (test_estop_latch)
        assert r.status_code == 200 and r.json()["delivered"] is False
        h = api.get("/api/health").json()
        assert h["status"] == "degraded" and h["robot_alive"] is False
        api.close()
    finally:
        st.stop()


def crash_at_once(config, commands, states) -> None:
    """A robot process that dies at start (a crash loop)."""
    raise SystemExit(3)


def test_crash_loop_backs_off_and_reports_the_exit_code(tmp_path):
    sup = RobotSupervisor(object(), target=crash_at_once, restart_delay_s=0.05)
    sup.start()
    try:
        # four spawns of a fresh interpreter: the wait bounds the host's spawn time (seconds each on a
        # loaded 2-core machine), what is asserted is the supervisor's own record below
        wait_until(lambda: len(sup.deaths) >= 4, timeout=90, what="four deaths")
        assert all(d["reason"] == "robot process exited with code 3" for d in sup.deaths)
        # each quick death doubles the wait before the next restart
        assert [d["restart_in_s"] for d in sup.deaths[:4]] == pytest.approx([0.05, 0.1, 0.2, 0.4])
    finally:
        sup.stop()


def test_ctrl_c_in_the_terminal_does_not_kill_the_robot(station):
    """Ctrl+C reaches the whole process group; only the server may stop the robot (cleanly)."""
    sup = station.supervisor
    pid = sup.pid
    os.kill(pid, signal.SIGINT)
    n = sup.states_received
    wait_until(lambda: sup.states_received > n + 20, what="states keep coming")
    assert sup.alive and sup.pid == pid and sup.deaths == []


def crash_with_fatal_error(config, commands, states) -> None:
    """Reports a fatal error in one last state, then dies (as the real process does on a crash)."""
    import numpy as np

    from robot.runtime.interface import RobotError, RobotState

    states.put(
        RobotState(
            stamp=1.0,
            pose=Pose2D(),
            covariance=np.eye(3),
            localized=True,
            localization_score=1.0,
            v=0.0,
            w=0.0,
            steering_rad=0.0,
            lift_height_m=0.0,
            drives_ok=False,
            homed=True,
            estop=False,
            nav_state="idle",
            errors=[RobotError("stack_crashed", "ZeroDivisionError: boom", "fatal")],
        )
    )
    states.close()
    states.join_thread()
    raise SystemExit(1)


def test_death_reason_carries_the_last_fatal_error():
    sup = RobotSupervisor(object(), target=crash_with_fatal_error, restart_delay_s=5.0)
    sup.start()
    try:
        wait_until(lambda: sup.deaths, timeout=30, what="death")
        assert sup.deaths[0]["reason"] == (
            "robot process exited with code 1 (last fatal error: stack_crashed: ZeroDivisionError: boom)"
        )
    finally:
        sup.stop()


def test_a_respawned_robot_reports_before_its_navigator_is_warm(tmp_path):
    """The real robot process, with a navigator warm-up that takes a minute (a cold cache): the
    first process and its replacement after a kill -9 each publish a current state (health ok,
    not stale, the new pid) well before their warm-up ends, and say they are warming up."""
    from slow_warmup_robot import SLOW_WARM_UP_S

    s = Settings(data_dir=tmp_path / "data", map=make_map(tmp_path), viser_port=0, admin_token=ADMIN,
                 sim_speed=1.0, backend="direct", restart_delay_s=0.2)
    st = Station(s, robot_target="slow_warmup_robot:run_slow_warmup_robot")
    api = SyncASGIClient(create_app(st, manage_station=False), ADMIN)
    bound = SLOW_WARM_UP_S / 2  # a bounded wait, shorter than the warm-up: no timing claim

    def current(pid_not=None):
        if api.get("/api/health").json()["status"] != "ok":
            return None
        x = api.get("/api/robot/state").json()
        return not x["stale"] and x["process"]["pid"] not in (None, pid_not) and x

    st.start()
    try:
        first = wait_until(current, timeout=bound, what="first state")
        assert first["navigation"]["warming_up"] is True
        old_pid = first["process"]["pid"]
        os.kill(old_pid, signal.SIGKILL)
        again = wait_until(lambda: current(old_pid), timeout=bound, what="a respawned state")
        assert again["navigation"]["warming_up"] is True and st.supervisor.restarts == 1
    finally:
        api.close()
        st.stop()
