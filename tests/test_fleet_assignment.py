"""Job assignment and charging decisions of the master control (server/fleet/master.py), without a
broker: vehicles are set up as the master would have learnt them, orders go to a list."""

from __future__ import annotations

import pytest

from robot.vda5050 import schema
from robot.vda5050.protocol import DIALECTS
from server.fleet.master import Leg, MasterConfig, MasterControl, Vehicle, choose_vehicle, pick
from tests.fleet_maps import station_graph

GRAPH = station_graph()


def master_with(vehicles: dict[str, tuple[str, float | None]], version: str = "3.0.0"
                ) -> tuple[MasterControl, list]:
    m = MasterControl(GRAPH, MasterConfig(mqtt_url="mqtt://127.0.0.1:1", map_id="service_station",
                                          version=version))
    d = DIALECTS[version]
    sent: list = []
    m.publish = lambda topic, msg: sent.append((topic, msg))
    for serial, (node, soc) in vehicles.items():
        n = GRAPH.nodes[node]
        state = {"orderId": "", "nodeStates": [], "actionStates": [], "errors": [], "information": [],
                 d.position: {"x": n.x, "y": n.y, "theta": 0.0, "mapId": "service_station",
                              d.position_ok: True},
                 d.power: {d.charge: soc if soc is not None else 0.0, "charging": False}}
        if soc is None:
            state["information"] = [{"infoType": "BATTERY_NOT_MEASURED", "infoLevel": "INFO"}]
        m.vehicles[serial] = Vehicle(serial, connection="ONLINE", state=state)
    return m, sent


def test_nearest_idle_forklift_with_enough_charge_gets_the_job():
    cands = {"FL-1": ("charger", 90.0), "FL-2": ("bay_2", 90.0), "FL-3": ("bay_3", 20.0)}
    assert choose_vehicle(GRAPH, "bay_3_dock", cands, 40.0) == ("FL-2", "")  # FL-3 is nearer but low
    assert choose_vehicle(GRAPH, "bay_1_dock", cands, 40.0)[0] in ("FL-1", "FL-2")
    serial, why = choose_vehicle(GRAPH, "bay_3_dock", {"FL-3": ("bay_3", 20.0)}, 40.0)
    assert serial is None and "20 %" in why
    assert choose_vehicle(GRAPH, "bay_3_dock", {"FL-3": ("bay_3", None)}, 40.0)[0] == "FL-3"  # not measured


@pytest.mark.parametrize("version", ["3.0.0", "2.0.0"])
def test_a_task_goes_to_the_nearest_and_a_low_forklift_goes_to_charge(version):
    m, sent = master_with({"FL-1": ("start", 80.0), "FL-2": ("rack_4_entry", 85.0),
                           "FL-3": ("shelf_2_entry", 12.0)}, version)
    task = m.submit([Leg("rack_3", [pick("x")])])
    m.tick(0.0)
    assert all(v.placed for v in m.vehicles.values())
    m.tick(0.1)
    assert task.vehicle == "FL-2" and task.status == "running"  # FL-3 is as near but at 12 %
    charge = [t for t in m.tasks.values() if t.kind == "charge"]
    assert [t.vehicle for t in charge] == ["FL-3"] and charge[0].legs[0].goal == "charger"
    orders = [(t, msg) for t, msg in sent if t.endswith("/order")]
    assert {t.split("/")[3] for t, _ in orders} == {"FL-2", "FL-3"}
    prefix = "vda5050/v3/" if version == "3.0.0" else "uagv/v2/"
    for t, msg in sent:
        assert t.startswith(prefix + "forklift-station/")
        assert schema.errors(version, t.rsplit("/", 1)[1], msg) == []
    fl2 = next(msg for t, msg in orders if "/FL-2/" in t)
    assert fl2["nodes"][-1]["nodeId"] == "rack_3"
    assert [a["actionType"] for a in fl2["nodes"][-1]["actions"]] == ["pick"]
    snap = m.snapshot()
    assert snap["vehicles"]["FL-2"]["task"] == task.id and snap["vehicles"]["FL-2"]["reserved"]
    assert snap["vehicles"]["FL-1"]["task"] is None  # idle: nobody needed it


def test_a_forklift_that_comes_back_without_its_order_releases_only_once_it_stands():
    m, _ = master_with({"FL-1": ("start", 80.0)})
    task = m.submit([Leg("bay_1")])
    for k in range(3):
        m.tick(0.1 * k)
    v = m.vehicles["FL-1"]
    assert task.status == "running" and v.order_id and m.traffic.held("FL-1")
    v.state = dict(v.state, orderId=v.order_id, driving=True)  # the vehicle took it
    m.tick(0.5)
    v.connection = "CONNECTION_BROKEN"  # the process died: the broker's last will
    m.tick(1.0)
    assert task.status == "running" and m.traffic.held_elements("FL-1")[1:]  # still holds its base
    v.connection = "ONLINE"
    v.state = dict(v.state, orderId="", driving=True)  # back, but still rolling: not yet
    m.tick(1.1)
    assert m.traffic.held_elements("FL-1")[1:]
    v.state = dict(v.state, driving=False)
    m.tick(1.2)
    assert task.status == "failed" and "lost order" in task.reason
    assert "FL-1" not in m.traffic.plans
    m.tick(1.3)
    assert m.vehicles["FL-1"].placed and m.traffic.held_elements("FL-1") == ["start"]
