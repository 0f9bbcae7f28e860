"""Swap jobs end to end against the test-only fake robot process (tests/fake_robot.py: real spawn,
real queues, packs as points that ride on lifted forks and a load "sensor" that says when one
does): a swap, and every failure of the issue's point 5 with the inventory checked against the
fake world's packs. tests/test_station_live.py runs a swap on the real robot stack."""

from __future__ import annotations

import os
import signal

import pytest
from server_support import ADMIN, FAKE_TARGET, SyncASGIClient, wait_until

from robot.geometry import Pose2D
from robot.payload import pack_pose_for_dock
from robot.runtime.interface import GlobalLocalization, SetInitialPose, SimRemovePack
from server.app import create_app
from server.settings import REPO_ROOT, Settings
from server.station import Station
from server.swap_jobs import SWAP_PHASES

pytestmark = pytest.mark.integration

MAP = REPO_ROOT / "maps" / "service_station.yaml"
START = Pose2D(3.0, 7.5, 0.0)
ENDED = ("succeeded", "failed", "canceled", "interrupted")


def settings(folder) -> Settings:
    return Settings(data_dir=folder / "data", map=MAP, viser_port=0, admin_token=ADMIN, sim_speed=50.0,
                    restart_delay_s=0.2, station_seed_packs=5)


def start(s: Settings, set_pose: bool = True) -> Station:
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    st.supervisor.wait_for_state(lambda x: x.sim_packs is not None and len(x.sim_packs) >= 5, timeout=60)
    if not set_pose:  # the fake starts localized where it is
        return st
    st.supervisor.send(SetInitialPose(START))
    st.supervisor.wait_for_state(lambda x: x.pose.x == START.x, timeout=10)
    return st


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    st = start(settings(tmp_path_factory.mktemp("swaps")))
    yield st
    st.stop()


@pytest.fixture(scope="module")
def api(station):
    c = SyncASGIClient(create_app(station, manage_station=False))
    yield c
    c.close()


def locations(st: Station) -> list[tuple]:
    rows = st.store.query("select id, slot, van_id, on_forks from batteries order by id")
    return [tuple(r.values()) for r in rows]


def world_matches_inventory(st: Station) -> None:
    """Every pack the station holds is in the fake world where the inventory says, and no other."""
    inv = st.inventory
    held = inv.in_station()
    ids = sorted(b["id"] for b in held)
    state = st.supervisor.wait_for_state(lambda s: sorted(p.pack_id for p in s.sim_packs) == ids, timeout=5)
    world = {p.pack_id: p for p in state.sim_packs}
    stations = st.stations()
    for b in held:
        loc, p = inv.location(b), world[b["id"]]
        if loc["kind"] == "forks":  # riding, or (a fresh world) resting where the lowered forks are
            assert p.on_forks or p.pose.distance_to(pack_pose_for_dock(state.sim_truth)) < 0.02
            continue
        dock = stations[loc["name"]] if loc["kind"] == "slot" else stations[
            f"{st.store.get('vans', b['van_id'])['bay']}_dock"]
        want = pack_pose_for_dock(dock)
        assert not p.on_forks and p.pose.distance_to(want) < 0.02, (b["id"], loc, p.pose)


def job(api, jid) -> dict:
    return api.get(f"/api/swaps/{jid}").json()


def wait_job(api, jid, statuses=ENDED, timeout=60) -> dict:
    return wait_until(lambda: (j := job(api, jid))["status"] in statuses and j, timeout=timeout,
                      what=f"swap {jid} {statuses}")


def new_swap(api, plate: str, bay: str, soc: float = 20.0) -> int:
    r = api.post("/api/vans", json={"plate": plate, "bay": bay, "soc": soc})
    assert r.status_code == 201, r.text
    r = api.post("/api/swaps", json={"bay": bay, "van": plate})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def carrying(station) -> bool:
    return station.inventory.on_forks() is not None


def depart(api, plate):
    assert api.post(f"/api/vans/{plate.replace(' ', '%20')}/depart").status_code == 200


def test_a_swap_moves_both_packs_and_the_inventory_follows_the_world(api, station):
    jid = new_swap(api, "G-AB 123", "bay_2", soc=22.0)
    j0 = job(api, jid)
    dep = api.get("/api/inventory").json()["vans"][0]["battery_id"]
    j = wait_job(api, jid)
    assert j["status"] == "succeeded", j["reason"]
    assert [p["name"] for p in j["phases"]][:3] == ["approach_bay", "dock_bay", "pick_depleted"]
    assert all(p["status"] == "succeeded" and p["robot_t1"] >= p["robot_t0"] for p in j["phases"])
    assert j0["status"] in ("queued", "running") and j["depleted_battery_id"] == dep
    inv = api.get("/api/inventory").json()
    assert inv["forks"] == {"battery_id": None, "load_detected": False}
    van = next(v for v in inv["vans"] if v["plate"] == "G-AB 123")
    assert van["battery_id"] == j["charged_battery_id"] != dep
    slots = {s["name"]: s["battery_id"] for s in inv["slots"]}
    assert slots[j["depleted_slot"]] == dep and slots[j["charged_slot"]] is None
    assert inv["conserved"] and len(inv["batteries"]) == 6
    world_matches_inventory(station)
    moves = station.store.query("select detail_json from audit where action = 'battery_moved' order by id")
    assert len(moves) == 4  # van -> forks -> slot, slot -> forks -> van
    depleted = next(b for b in inv["batteries"] if b["id"] == dep)
    assert depleted["charging"] and depleted["eta_full_s"] > 0
    pts = api.get(f"/api/batteries/{dep}/soc").json()["points"]
    assert pts[0][1] == 22.0 and pts[-1][1] > 22.0 and pts[-1][0] > pts[0][0]
    assert api.get("/api/swaps?van=G-AB%20123").json()[0]["id"] == jid
    assert api.get(f"/api/swaps?battery={dep}").json()[0]["id"] == jid
    r = api.post("/api/missions", json={"steps": [{"type": "wait", "seconds": 1}]})
    assert r.status_code == 201  # the swap is over: missions are accepted again
    wait_until(lambda: not station.missions.busy(), what="mission done")
    depart(api, "G-AB 123")
    world_matches_inventory(station)
    assert station.inventory.conserved()


def test_pick_that_senses_no_load_fails_and_changes_nothing(api, station):
    r = api.post("/api/vans", json={"plate": "G-NO 1", "bay": "bay_1", "soc": 20})
    bid = r.json()["battery_id"]
    wait_until(lambda: any(p.pack_id == bid for p in station.supervisor.latest().sim_packs), what="spawned")
    station.supervisor.send(SimRemovePack(bid))  # the pack is not where the inventory says
    before = locations(station)
    jid = api.post("/api/swaps", json={"bay": "bay_1", "van": "G-NO 1"}).json()["id"]
    j = wait_job(api, jid)
    assert j["status"] == "failed" and "no load sensed" in j["reason"] and bid in j["reason"]
    assert locations(station) == before
    assert station.supervisor.latest().lift_height_m < 0.01  # forks lowered again
    assert station.store.query("select * from audit where action = 'swap_failed'")
    depart(api, "G-NO 1")


def test_estop_during_a_carry_interrupts_and_resume_finishes(api, station):
    jid = new_swap(api, "G-ES 1", "bay_3")
    wait_until(lambda: carrying(station), what="carrying")
    assert api.post("/api/robot/estop").status_code == 200
    j = wait_job(api, jid)
    assert j["status"] == "interrupted" and "e-stop" in j["reason"]
    assert j["confirmed_phase"] == "pick_depleted"
    inv = api.get("/api/inventory").json()
    assert inv["forks"]["battery_id"] == j["depleted_battery_id"] and inv["forks"]["load_detected"]
    r = api.post(f"/api/swaps/{jid}/resume")
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    assert api.post("/api/robot/reset").status_code == 200
    wait_until(lambda: not station.supervisor.latest().estop, what="released")
    assert api.post("/api/missions", json={"steps": [{"type": "wait", "seconds": 1}]}).status_code == 409
    r = api.post(f"/api/swaps/{jid}/resume")
    assert r.status_code == 200, r.text
    j = wait_job(api, jid, ("succeeded", "failed", "canceled"))
    assert j["status"] == "succeeded", j["reason"]
    world_matches_inventory(station)
    depart(api, "G-ES 1")


def test_estop_between_two_phases_interrupts_and_refused_actions_change_nothing(api, station):
    """The e-stop comes just as a phase succeeded, before the next one was submitted: the job is
    interrupted (not left running with nothing to run); abort, cancel and resume under the e-stop
    answer 409 and write nothing."""
    from robot.runtime.interface import EStop

    jid = new_swap(api, "G-EB 1", "bay_1")

    def press_at_dock_bay(mid: int) -> None:
        entry = station.swaps._phase_of.get(mid)
        m = station.store.get("missions", mid)
        if entry and entry[2] == "dock_bay" and m["status"] == "succeeded" and not station.estop_latched:
            station.estop_latched = True  # as robot_service.press_estop, from the state thread
            station.missions.estop()
            station.supervisor.send(EStop())

    station.missions.listeners.append(press_at_dock_bay)
    try:
        j = wait_job(api, jid, ("interrupted", "succeeded", "failed", "canceled"), timeout=30)
    finally:
        station.missions.listeners.remove(press_at_dock_bay)
    assert j["status"] == "interrupted" and j["confirmed_phase"] == "dock_bay", j
    assert "pick_depleted could not start" in j["reason"] and "e-stop" in j["reason"]
    station.supervisor.wait_for_state(lambda s: s.estop, timeout=5)
    before = (job(api, jid), locations(station), station.store.query("select count(*) n from audit")[0]["n"])
    for action in ("abort", "cancel", "resume"):
        r = api.post(f"/api/swaps/{jid}/{action}")
        assert r.status_code == 409 and "e-stop" in r.json()["detail"], (action, r.text)
        after = (job(api, jid), locations(station),
                 station.store.query("select count(*) n from audit")[0]["n"])
        assert after == before, action  # a refused request changed nothing
    assert api.post("/api/robot/reset").status_code == 200
    wait_until(lambda: not station.supervisor.latest().estop, what="released")
    assert api.post(f"/api/swaps/{jid}/resume").status_code == 200
    j = wait_job(api, jid, ("succeeded", "failed", "canceled"))
    assert j["status"] == "succeeded", j["reason"]
    world_matches_inventory(station)
    depart(api, "G-EB 1")


def test_cancel_during_a_carry_sets_the_pack_down_in_a_slot(api, station):
    jid = new_swap(api, "G-CA 1", "bay_2")
    wait_until(lambda: carrying(station), what="carrying")
    r = api.post(f"/api/swaps/{jid}/cancel")
    assert r.status_code == 200 and r.json()["mode"] == "abort"
    j = wait_job(api, jid, ("succeeded", "failed", "canceled"))
    assert j["status"] == "canceled" and j["abort_slot"] in j["reason"]
    slots = {s["name"]: s["battery_id"] for s in api.get("/api/inventory").json()["slots"]}
    assert slots[j["abort_slot"]] == j["depleted_battery_id"]
    assert not carrying(station)
    world_matches_inventory(station)
    depart(api, "G-CA 1")
    assert station.inventory.conserved()


def test_a_failing_inventory_write_at_the_pick_records_nothing(api, station, monkeypatch):
    jid = new_swap(api, "G-WR 1", "bay_1")
    before = locations(station)

    def broken(*a, **k):
        raise OSError("disk I/O error (injected)")

    monkeypatch.setattr(station.inventory, "move", broken)
    j = wait_job(api, jid)
    monkeypatch.undo()
    assert j["status"] == "interrupted" and "injected" in j["reason"]
    assert locations(station) == before  # the pick was not recorded, nor its phase
    phases = {p["name"]: p["status"] for p in j["phases"]}
    assert phases["pick_depleted"] == "failed" and j["confirmed_phase"] == "dock_bay"
    r = api.post(f"/api/swaps/{jid}/abort")  # nothing on the forks (as far as the inventory knows)
    assert r.status_code == 200 and [p["name"] for p in r.json()["phases"]][-1] == "lower_forks"
    j = wait_job(api, jid, ("succeeded", "failed", "canceled"))
    assert j["status"] == "canceled"
    world_matches_inventory(station)  # lowered where it stood: the pack is back in the van
    depart(api, "G-WR 1")


def test_robot_process_crash_during_a_carry_then_abort_to_a_slot(api, station):
    jid = new_swap(api, "G-RC 1", "bay_3")
    wait_until(lambda: carrying(station), what="carrying")
    old = station.supervisor.pid
    os.kill(old, signal.SIGKILL)
    j = wait_job(api, jid)
    assert j["status"] == "interrupted" and "robot process" in j["reason"]
    # the restarted process has a fresh world: the station puts its packs back, the carried one
    # where the forks are
    sup = station.supervisor
    wait_until(lambda: sup.alive and sup.pid != old and sup.has_current_state, what="robot restarted")
    held = len(station.inventory.in_station())
    state = sup.wait_for_state(lambda s: len(s.sim_packs or []) == held, timeout=30)
    assert any(p.pack_id == j["depleted_battery_id"] for p in state.sim_packs)
    # the fake restarts at (0, 0), a pose it cannot match (in the test map's walls): the operator
    # localizes it globally (it then stands localized where it is, the pack under its forks)
    station.supervisor.send(GlobalLocalization())
    station.supervisor.wait_for_state(lambda s: s.localized, timeout=10)
    r = api.post(f"/api/swaps/{jid}/abort")
    assert r.status_code == 200, r.text
    j = wait_job(api, jid, ("succeeded", "failed", "canceled"))
    assert j["status"] == "canceled", j["reason"]
    slots = {s["name"]: s["battery_id"] for s in api.get("/api/inventory").json()["slots"]}
    assert slots[j["abort_slot"]] == j["depleted_battery_id"]
    world_matches_inventory(station)
    depart(api, "G-RC 1")


def test_server_stopped_mid_swap_leaves_it_interrupted_and_abort_ends_in_a_slot(tmp_path):
    s = settings(tmp_path)
    st = start(s)
    c = SyncASGIClient(create_app(st, manage_station=False))
    try:
        jid = new_swap(c, "G-SK 1", "bay_1")
        wait_until(lambda: carrying(st) and job(c, jid)["phase"] == "carry_to_slot", what="carrying")
    finally:
        c.close()
        st.stop()  # nothing is written at a stop: the database is as a kill leaves it
    st = start(s, set_pose=False)
    c = SyncASGIClient(create_app(st, manage_station=False))
    try:
        j = job(c, jid)
        assert j["status"] == "interrupted"
        assert SWAP_PHASES.index(j["confirmed_phase"]) >= SWAP_PHASES.index("pick_depleted")
        assert "server stopped" in j["reason"]
        assert st.inventory.conserved() and st.inventory.on_forks()["id"] == j["depleted_battery_id"]
        world_matches_inventory(st)  # the carried pack is put where the restarted robot's forks are
        r = c.post(f"/api/swaps/{jid}/abort")
        assert r.status_code == 200, r.text
        j = wait_job(c, jid, ("succeeded", "failed", "canceled"))
        assert j["status"] == "canceled", j["reason"]
        slots = {x["name"]: x["battery_id"] for x in c.get("/api/inventory").json()["slots"]}
        assert slots[j["abort_slot"]] == j["depleted_battery_id"]
        world_matches_inventory(st)
    finally:
        c.close()
        st.stop()

