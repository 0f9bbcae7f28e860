"""Two forklifts sent head-on into one narrow aisle by the master control (end to end): a real MQTT
broker, two robot processes in one simulated world, VDA 5050 orders on the derived route graph.
One waits while the other holds the aisle, both finish, judged by the simulator's truth: each beside
the other's start when its task ends (afterwards one may be moved out of the other's way), no
simulator step with the two touching or touching a wall. Every order and
instant action the master sent is valid against the official schema, and every vehicle message
it took in was too."""

from __future__ import annotations

import math

import pytest

from robot.mapfile import load_map, save_map
from robot.vda5050 import schema
from server.fleet.graph import derive
from server.fleet.master import Leg, MasterConfig, MasterControl
from tests.fleet_maps import twin_rooms
from tests.fleet_support import fleet_world
from tests.server_support import wait_until

pytestmark = pytest.mark.integration


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_two_forklifts_head_on_into_one_narrow_aisle_one_waits_both_finish(tmp_path):
    bundle = twin_rooms(1.3, room_m=4.5, aisle_m=4.0)
    path = save_map(bundle, tmp_path / "twin.yaml")
    graph = derive(load_map(str(path)))
    aisle = {g for e in graph.edges.values() for g in e.groups if g.startswith("aisle:")}
    assert len(aisle) == 1
    west, east = bundle.stations["west"], bundle.stations["east"]
    with fleet_world(path, [west, east], seed=5) as fleet:
        master = MasterControl(graph, MasterConfig(mqtt_url=fleet.url, map_id="twin"))
        master.start()
        try:
            wait_until(lambda: all(v.placed for v in master.vehicles.values()) and len(master.vehicles) == 2,
                       120.0, what="both forklifts on the route graph")  # two process starts on a busy host
            waited_in_aisle = []
            at_end: dict[str, object] = {}  # the true pose when its task succeeded (it may move
            # out of the other's way afterwards)

            def watch():
                for t in master.tasks.values():
                    if t.status == "succeeded" and t.vehicle not in at_end:
                        at_end[t.vehicle] = fleet.truth(t.vehicle)
                snap = master.snapshot()["vehicles"]
                for s, v in snap.items():
                    other = next(o for o in snap if o != s)
                    if v["waiting"] and any(master.graph.edges[e].groups for e in snap[other]["reserved"]
                                            if e in master.graph.edges):
                        waited_in_aisle.append((s, v["waiting"]))
                return all(t.status in ("succeeded", "failed", "canceled") for t in master.tasks.values())

            t1 = master.submit([Leg("east_n")], vehicle="FL-1")
            t2 = master.submit([Leg("west_n")], vehicle="FL-2")
            wait_until(watch, 600.0, period=0.1, what="both tasks over")
            assert (t1.status, t2.status) == ("succeeded", "succeeded"), (t1.reason, t2.reason, master.events)
            assert waited_in_aisle, "neither forklift ever waited for the other in the aisle"
            assert master.deadlocks_unresolved == 0
            for serial, goal in (("FL-1", bundle.stations["east_n"]), ("FL-2", bundle.stations["west_n"])):
                truth = at_end[serial]
                assert math.hypot(truth.x - goal.x, truth.y - goal.y) < 0.3, (serial, truth)
                c = fleet.collisions(serial)
                assert c["robots"] == 0 and c["walls"] == 0, (serial, c)
            assert master.sent_invalid == [] and master.received_invalid == []
            orders = [m for t, m in master.sent if t.endswith("/order")]
            assert len(orders) >= 4  # an order each and updates as the base grew
            for topic, msg in master.sent:
                assert schema.errors("3.0.0", topic.rsplit("/", 1)[1], msg) == []
        finally:
            master.stop()
