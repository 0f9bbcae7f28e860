"""VDA 5050 ``order`` messages from a route on the route graph (the master control's side).

A route ``nodes[0..k]`` (``server.fleet.traffic.Plan``) becomes one order: node ``i`` has
``sequenceId`` 2i, the edge from node ``i`` to ``i+1`` has 2i+1, so a re-route (which keeps the
route up to the released base) and every update keep the same numbering. Nodes up to the traffic
control's released index are released (the *base*), the rest is the *horizon*. An update starts at
the decision point (the previous base end) as the standard asks, replacing the horizon.

Per node: its position on the map (``mapId``) and, for stations and docks, the heading to arrive with;
the allowed deviation is tight at a dock (the pick/drop place), looser at an aisle node (a place to
pass). Per edge: the graph's maximum speed when the vehicle can honour it (it refuses caps below its
navigation speed: the map's own speed zones cap it on board then) and, for 2.0.0, start and end
node ids. The graph's kinematics (forward / reverse / pivot) are the master's traffic knowledge;
the vehicle plans each edge itself, so they are not sent (the vehicle refuses ``orientation`` and
``direction``). Pure.
"""

from __future__ import annotations

import math
import time
from typing import Any

from robot.vda5050.protocol import timestamp
from server.fleet.graph import RouteGraph

DEVIATION_M = {"dock": 0.02, "station": 0.10, "aisle": 0.25}  # *assumed*
DEVIATION_RAD = {"dock": 0.035, "station": 0.10}
FIRST_NODE_DEVIATION_M = 0.5  # the node the forklift stands at when the order starts


def header(version: str, manufacturer: str, serial: str, header_id: int, now: float | None = None) -> dict:
    return {"headerId": header_id, "timestamp": timestamp(time.time() if now is None else now),
            "version": version, "manufacturer": manufacturer, "serialNumber": serial}


def _node(graph: RouteGraph, nodes: list[str], i: int, released: bool, version: str, map_id: str,
          actions: list[dict[str, Any]], first: bool) -> dict[str, Any]:
    n = graph.nodes[nodes[i]]
    dev = FIRST_NODE_DEVIATION_M if first else DEVIATION_M[n.kind]
    pos: dict[str, Any] = {"x": n.x, "y": n.y, "mapId": map_id}
    last = i == len(nodes) - 1
    docking_next = not last and graph.nodes[nodes[i + 1]].kind == "dock"
    if n.theta is not None and not first and (n.kind == "dock" or last or docking_next):
        pos["theta"] = max(-math.pi, min(math.pi, math.remainder(n.theta, 2 * math.pi)))
        pos["allowedDeviationTheta"] = DEVIATION_RAD[n.kind]
    pos["allowedDeviationXY"] = dev if version.startswith("2") else {"a": dev, "b": dev, "theta": 0.0}
    return {"nodeId": n.id, "sequenceId": 2 * i, "released": released, "nodePosition": pos,
            "actions": actions}


def _edge(graph: RouteGraph, nodes: list[str], i: int, released: bool, version: str,
          speed_floor: float) -> dict[str, Any]:
    e = graph.edge_between(nodes[i], nodes[i + 1])
    if e is None:
        raise ValueError(f"route has no edge {nodes[i]} -> {nodes[i + 1]}")
    out: dict[str, Any] = {"edgeId": e.id, "sequenceId": 2 * i + 1, "released": released, "actions": []}
    if e.max_speed_mps >= speed_floor:
        out["maximumSpeed" if version.startswith("3") else "maxSpeed"] = e.max_speed_mps
    if version.startswith("2"):
        out.update(startNodeId=e.start, endNodeId=e.end)
    return out


def build_order(
    graph: RouteGraph,
    nodes: list[str],
    *,
    order_id: str,
    update_id: int,
    start: int,
    released: int,
    version: str,
    manufacturer: str,
    serial: str,
    header_id: int,
    map_id: str,
    actions: dict[int, list[dict[str, Any]]] | None = None,
    speed_floor: float = 0.5,
    now: float | None = None,
) -> dict[str, Any]:
    """The order (``update_id`` 0) or update for ``nodes[start:]`` with ``nodes[:released+1]`` released.

    ``actions`` maps a route index to its node actions (e.g. a pick at the dock)."""
    if not 0 <= start <= released < len(nodes):
        raise ValueError(f"need 0 <= start ({start}) <= released ({released}) < {len(nodes)} nodes")
    actions = actions or {}
    out_nodes, out_edges = [], []
    for i in range(start, len(nodes)):
        if i > start:
            out_edges.append(_edge(graph, nodes, i - 1, i <= released, version, speed_floor))
        out_nodes.append(_node(graph, nodes, i, i <= released, version, map_id, actions.get(i, []),
                               first=(i == 0)))
    return {**header(version, manufacturer, serial, header_id, now), "orderId": order_id,
            "orderUpdateId": update_id, "nodes": out_nodes, "edges": out_edges}


def node_action(action_type: str, action_id: str, **params: float) -> dict[str, Any]:
    """A pick or drop at a node: HARD blocking (the forklift stands while the forks move)."""
    return {"actionId": action_id, "actionType": action_type, "blockingType": "HARD",
            "actionParameters": [{"key": k, "value": v} for k, v in params.items()]}


def instant_actions(version: str, manufacturer: str, serial: str, header_id: int,
                    actions: list[tuple[str, str]]) -> dict[str, Any]:
    """``instantActions`` with (actionId, actionType) pairs, no parameters (cancelOrder, startPause...)."""
    return {**header(version, manufacturer, serial, header_id),
            "actions": [{"actionId": aid, "actionType": kind, "blockingType": "NONE"}
                        for aid, kind in actions]}
