"""The station on a real ``forklift serve`` (subprocess, real HTTP, the real robot stack on the
service-station map, simulated packs): a swap succeeds and the inventory equals the simulator's
packs; then ``kill -9`` of the server mid-carry and a restart leave the job ``interrupted`` with the
packs conserved, and abort sets the carried pack down in a slot (checked against the simulator).

Kept cheap without asserting less: the service-station map with its ``start`` moved into the aisle
between bay_3 and rack_4 (no drive across the station first), two packs seeded (into rack_4 and
rack_1; rack_3 stays free: the first round is bay_3 -> rack_3 -> rack_4 -> bay_3, and the second
swap finds a charged pack at once instead of waiting for one to charge), the robot at the highest speed-up the
stepped clock allows (it never outruns the stack, so the run is as fast as the host computes it),
and the kill as soon as the pick is confirmed.
"""

from __future__ import annotations

import os
import shutil
import signal

import pytest
from fault_injection import ServeProcess
from server_support import wait_until

from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.payload import pack_pose_for_dock
from server.settings import REPO_ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]
MAP = REPO_ROOT / "maps" / "service_station.yaml"
STATIONS = load_map(str(MAP)).stations
START = "start: {x: 14.0, y: 5.4, yaw: 1.570796}"  # in the aisle, facing bay_3
SIM_SPEED = 1000.0  # a maximum: the stepped clock waits for the stack, never runs ahead of it


def station_map(folder) -> str:
    """The service-station map with its start beside bay_3 (the rest as it is)."""
    folder.mkdir()
    for f in MAP.parent.glob("service_station.*"):
        shutil.copy(f, folder / f.name)
    st = folder / "service_station.stations.yaml"
    lines = st.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("start:"))
    lines[i] = "  " + START
    st.write_text("\n".join(lines) + "\n")
    return str(folder / MAP.name)


def consistent(c) -> bool:
    """GET /api/inventory against the simulator's packs in GET /api/robot/state."""
    inv = c.get("/api/inventory").json()
    state = c.get("/api/robot/state").json()
    world = {p["id"]: p for p in state.get("sim_packs") or []}
    held = {b["id"]: b["location"] for b in inv["batteries"]}
    if sorted(world) != sorted(held):
        return False
    bay_of = {v["plate"]: v["bay"] for v in inv["vans"]}
    for bid, loc in held.items():
        p = world[bid]
        if loc["kind"] == "forks":  # riding, or (a restarted robot's fresh world) under its lowered forks
            t = state["sim_truth"]
            under = pack_pose_for_dock(Pose2D(t["x"], t["y"], t["yaw"]))
            if not p["on_forks"] and Pose2D(p["x"], p["y"], p["yaw"]).distance_to(under) > 0.03:
                return False
            continue
        dock = loc["name"] if loc["kind"] == "slot" else f"{bay_of[loc['name']]}_dock"
        want = pack_pose_for_dock(STATIONS[dock])
        if p["on_forks"] or Pose2D(p["x"], p["y"], p["yaw"]).distance_to(want) > 0.03:
            return False
    return True


def wait_job(c, jid, statuses, timeout=600.0) -> dict:
    return wait_until(lambda: (j := c.get(f"/api/swaps/{jid}").json())["status"] in statuses and j,
                      timeout=timeout, period=0.2, what=f"swap {jid} in {statuses}")


def test_live_swap_then_kill_9_mid_carry_and_abort_to_a_slot(tmp_path):
    data = tmp_path / "data"
    env = {"FORKLIFT_STATION_SEED_PACKS": "2", "FORKLIFT_MAP": station_map(tmp_path / "map")}
    srv = ServeProcess(data, sim_speed=SIM_SPEED, backend="direct", env=env).start()
    try:
        srv.wait_ready()
        with srv.client() as c:
            wait_until(lambda: consistent(c), timeout=60, what="packs in the world")
            assert c.post("/api/vans", json={"plate": "G-LV 1", "bay": "bay_3", "soc": 25}).status_code == 201
            r = c.post("/api/swaps", json={"bay": "bay_3", "van": "G-LV 1"})
            assert r.status_code == 201, r.text
            j = wait_job(c, r.json()["id"], ("succeeded", "failed", "canceled", "interrupted"))
            assert j["status"] == "succeeded", j["reason"]
            assert (j["depleted_slot"], j["charged_slot"]) == ("rack_3", "rack_4")
            wait_until(lambda: consistent(c), timeout=10, what="inventory equals the world")
            inv = c.get("/api/inventory").json()
            assert inv["vans"][0]["battery_id"] == j["charged_battery_id"] == "PK-0001"
            assert inv["slots"][[x["name"] for x in inv["slots"]].index("rack_4")]["battery_id"] is None
            assert c.post("/api/vans/G-LV%201/depart").status_code == 200
            # the second swap: the server is killed while the forks carry the van's pack
            assert c.post("/api/vans", json={"plate": "G-LV 2", "bay": "bay_3", "soc": 25}).status_code == 201
            jid = c.post("/api/swaps", json={"bay": "bay_3", "van": "G-LV 2"}).json()["id"]
            wait_until(lambda: c.get("/api/inventory").json()["forks"]["battery_id"] is not None,
                       timeout=600, period=0.1, what="carrying")
            count = len(c.get("/api/inventory").json()["batteries"])
        os.kill(srv.pid, signal.SIGKILL)
        srv.wait_exit()
    finally:
        srv.stop()
    srv = ServeProcess(data, sim_speed=SIM_SPEED, backend="direct", env=env).start()
    try:
        srv.wait_ready()
        with srv.client() as c:
            j = c.get(f"/api/swaps/{jid}").json()
            assert j["status"] == "interrupted" and "server stopped" in j["reason"]
            assert j["confirmed_phase"] in ("pick_depleted", "back_out_bay", "carry_to_slot", "dock_slot")
            inv = c.get("/api/inventory").json()
            assert inv["forks"]["battery_id"] == j["depleted_battery_id"] and inv["conserved"]
            assert len(inv["batteries"]) == count
            wait_until(lambda: consistent(c), timeout=60, what="packs back in the restarted world")
            r = c.post(f"/api/swaps/{jid}/abort")
            assert r.status_code == 200, r.text
            j = wait_job(c, jid, ("succeeded", "failed", "canceled", "interrupted"))
            assert j["status"] == "canceled", j["reason"]
            inv = c.get("/api/inventory").json()
            slots = {s["name"]: s["battery_id"] for s in inv["slots"]}
            assert slots[j["abort_slot"]] == j["depleted_battery_id"] and inv["forks"]["battery_id"] is None
            assert len(inv["batteries"]) == count and inv["conserved"]
            wait_until(lambda: consistent(c), timeout=10, what="inventory equals the world")
    finally:
        srv.stop()
