"""Orders the master control builds (server/fleet/orders.py): valid against the official schema of
each version, and taken by the vehicle's own order book (robot/vda5050/order.py) as order, update
and stitch: the two sides agree without a broker in between."""

from __future__ import annotations

import pytest

from robot.vda5050 import schema
from robot.vda5050.order import OrderBook
from robot.vda5050.protocol import DIALECTS
from server.fleet.orders import build_order, instant_actions, node_action
from server.fleet.traffic import Traffic
from tests.fleet_maps import station_graph

GRAPH = station_graph()


@pytest.mark.parametrize("version", ["3.0.0", "2.0.0"])
def test_route_orders_are_valid_and_accepted_as_order_update_and_stitch(version):
    t = Traffic(GRAPH, lookahead=2)
    t.place("FL-1", "start")
    plan = t.plan("FL-1", "bay_2_dock")
    t.step()
    assert 0 < plan.released < len(plan.nodes) - 1  # a base and a horizon
    last = len(plan.nodes) - 1
    acts = {last: [node_action("pick", "pick-1", height=0.1)]}
    common = dict(version=version, manufacturer="forklift-station", serial="FL-1", map_id="service_station",
                  actions=acts)
    first = build_order(GRAPH, plan.nodes, order_id="o1", update_id=0, start=0, released=plan.released,
                        header_id=1, **common)
    assert schema.errors(version, "order", first) == []
    seqs = [x["sequenceId"] for x in sorted(first["nodes"] + first["edges"], key=lambda x: x["sequenceId"])]
    assert seqs == list(range(2 * last + 1))
    assert [n["released"] for n in first["nodes"]] == [i <= plan.released for i in range(last + 1)]
    dock = first["nodes"][-1]
    assert dock["nodeId"] == "bay_2_dock" and dock["actions"][0]["actionType"] == "pick"
    assert dock["nodePosition"]["theta"] == pytest.approx(1.570796)
    speeds = [e.get("maximumSpeed", e.get("maxSpeed")) for e in first["edges"]]
    assert all(s is None or s >= 0.5 for s in speeds)  # the apron's 0.3 m/s is left to the map's zone
    book = OrderBook(DIALECTS[version], "service_station", max_edge_speed_floor=0.5)
    start = GRAPH.nodes["start"]
    verdict, _ = book.receive(first, start.x + 0.03, start.y)
    assert verdict == "accepted", book.errors and book.errors[0].description
    assert book.decision_point == (plan.nodes[plan.released], 2 * plan.released)
    # the forklift drives the base; traffic releases more; the update starts at the decision point
    prev = plan.released
    while book.next_node() is not None:
        book.traverse()
    t.reached("FL-1", prev)
    t.step()
    assert plan.released > prev
    upd = build_order(GRAPH, plan.nodes, order_id="o1", update_id=1, start=prev, released=plan.released,
                      header_id=2, **common)
    assert schema.errors(version, "order", upd) == []
    verdict, _ = book.receive(upd, float("nan"), float("nan"))
    assert verdict == "accepted", book.errors and book.errors[0].description
    assert [n["nodeId"] for n in book.nodes] == plan.nodes[prev + 1:]
    assert book.decision_point == (plan.nodes[plan.released], 2 * plan.released)
    cancel = instant_actions(version, "forklift-station", "FL-1", 3, [("c1", "cancelOrder")])
    assert schema.errors(version, "instantActions", cancel) == []
