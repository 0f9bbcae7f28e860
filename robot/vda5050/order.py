"""The vehicle's order book: accept, reject, update and stitch VDA 5050 orders; track the base.

Pure: the caller passes in the message (already checked against the official schema) and where
the robot is; nothing here moves the robot. The rules are the standard's (3.0.0 6.1, 2.0.0 6.6):

- An order is a chain node, edge, node, ... with one shared ``sequenceId`` running up by one;
  released nodes and edges (the *base*) come first, then the unreleased *horizon*. The first
  node is released and must be where the robot already is (within its ``allowedDeviationXY``).
- A new ``orderId`` is taken only when the vehicle is idle (no node or edge left, every action
  finished or failed); else ``OTHER_ORDER_ACTIVE`` (2.0: ``orderError``).
- An update (same ``orderId``, higher ``orderUpdateId``) must start at the decision point, the
  last released node known so far (``nodeId`` and ``sequenceId``): the old horizon is dropped and
  the new nodes and edges are appended (*stitching*); the decision point's contents are not
  changed. A lower ``orderUpdateId`` is ``OUTDATED_ORDER_UPDATE`` (2.0: ``orderUpdateError``); the
  same one with the same content is ignored, with other content ``SAME_ORDER_UPDATE_ID`` (2.0
  ignores it); an update after ``cancelOrder`` is ``ORDER_UPDATE_FOLLOWING_CANCEL``.
- A rejected order changes nothing (the previous order runs on) and its error is reported until
  an order is accepted.

The vehicle is freely navigating: every node needs a ``nodePosition`` on the robot's map; edges
are planned by the robot's own planner, so an edge ``trajectory`` or ``corridor`` (and the other
edge constraints it cannot honour) is refused as an unsupported parameter, never ignored. Node
actions ``pick`` and ``drop`` are supported; edge actions are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from robot.vda5050.protocol import Dialect

NODE_ACTIONS = frozenset({"pick", "drop"})
START_NODE_MIN_RANGE_M = 0.10  # the start node counts as reached within this, whatever its deviation
# edge fields this vehicle cannot honour (3.0 and 2.0 names): refused, never silently ignored
UNSUPPORTED_EDGE_FIELDS = ("trajectory", "corridor", "orientation", "direction", "maximumMobileRobotHeight",
                           "minimumLoadHandlingDeviceHeight", "maxHeight", "minHeight",
                           "reachOrientationBeforeEntering", "maxRotationSpeed", "maximumRotationSpeed")
FINAL = frozenset({"FINISHED", "FAILED"})


@dataclass
class Problem:
    """Why an order was refused, as a VDA 5050 error."""

    error_type: str
    description: str
    level: str = "WARNING"
    references: list[tuple[str, str]] = field(default_factory=list)

    def as_error(self, dialect: Dialect) -> dict[str, Any]:
        return {
            "errorType": self.error_type,
            "errorLevel": dialect.level(self.level),
            "errorDescription": self.description,
            "errorReferences": [{"referenceKey": k, "referenceValue": v} for k, v in self.references],
        }


def xy_deviation(node: dict[str, Any]) -> float:
    """A node's allowed position deviation as one radius (2.0: a number; 3.0: the ellipse's smaller
    half-axis, so a point within it is inside the ellipse). 0 when not given."""
    dev = (node.get("nodePosition") or {}).get("allowedDeviationXY", 0.0)
    if isinstance(dev, dict):
        return float(min(dev.get("a", 0.0), dev.get("b", 0.0)))
    return float(dev or 0.0)


def _content(order: dict[str, Any]) -> tuple[Any, Any]:
    return order.get("nodes"), order.get("edges")


class OrderBook:
    """The order the vehicle holds: what is left of it, the last node passed, its action states."""

    def __init__(self, dialect: Dialect, map_id: str, max_edge_speed_floor: float = 0.0) -> None:
        self.dialect = dialect
        self.map_id = map_id
        # an edge maximumSpeed below this cannot be honoured (the navigator has no per-edge cap)
        self.max_edge_speed_floor = max_edge_speed_floor
        self.order_id = ""
        self.order_update_id = 0
        self.last_node_id = ""
        self.last_node_sequence_id = 0
        self.nodes: list[dict[str, Any]] = []  # not yet traversed, base then horizon
        self.edges: list[dict[str, Any]] = []  # not yet left
        self.action_states: dict[str, dict[str, Any]] = {}  # actionId -> actionState, order actions
        self.actions: dict[str, dict[str, Any]] = {}  # actionId -> the action as ordered
        self.canceled = False
        self.errors: list[Problem] = []  # rejections, reported until an order is accepted
        self._accepted: dict[int, tuple[Any, Any]] = {}  # orderUpdateId -> content, for resends

    # --- what the state reports ------------------------------------------------------------
    @property
    def idle(self) -> bool:
        """The standard's idle: no node or edge left and every action finished or failed."""
        return not self.nodes and not self.edges and all(
            a["actionStatus"] in FINAL for a in self.action_states.values())

    @property
    def has_horizon(self) -> bool:
        return any(not n["released"] for n in self.nodes)

    @property
    def decision_point(self) -> tuple[str, int]:
        """The last released node known: where an update must start."""
        released = [n for n in self.nodes if n["released"]]
        if released:
            return released[-1]["nodeId"], released[-1]["sequenceId"]
        return self.last_node_id, self.last_node_sequence_id

    def next_node(self) -> dict[str, Any] | None:
        """The next node to drive to, when it and the edge to it are released; None otherwise."""
        if not self.nodes or not self.nodes[0]["released"]:
            return None
        if self.edges and self.edges[0]["sequenceId"] < self.nodes[0]["sequenceId"] \
                and not self.edges[0]["released"]:
            return None
        return self.nodes[0]

    def released_left(self) -> int:
        return sum(1 for n in self.nodes if n["released"])

    # --- progress ----------------------------------------------------------------------------
    def traverse(self) -> list[dict[str, Any]]:
        """The next node is reached: drop it and the edge leading to it; its actions, to run."""
        node = self.nodes.pop(0)
        if self.edges and self.edges[0]["sequenceId"] < node["sequenceId"]:
            self.edges.pop(0)
        self.last_node_id, self.last_node_sequence_id = node["nodeId"], node["sequenceId"]
        return list(node.get("actions", []))

    def set_action_status(self, action_id: str, status: str, result: str = "") -> None:
        st = self.action_states.get(action_id)
        if st is not None:
            st["actionStatus"] = status
            if result:
                st["resultDescription"] = result

    def cancel(self) -> list[str]:
        """cancelOrder: nodes and edges cleared, waiting actions failed; ids and last node kept.
        Returns the ids of actions that were running (the caller stops them)."""
        running = []
        for aid, st in self.action_states.items():
            if st["actionStatus"] == "WAITING":
                st["actionStatus"] = "FAILED"
                st["resultDescription"] = "order canceled"
            elif st["actionStatus"] not in FINAL:
                running.append(aid)
        self.nodes, self.edges = [], []
        self.canceled = True
        return running

    # --- receiving an order --------------------------------------------------------------------
    def receive(self, order: dict[str, Any], x: float, y: float) -> tuple[str, list[dict[str, Any]]]:
        """Take an order message checked against the schema. Returns ``("accepted", actions of the
        first node to run now)``, ``("ignored", [])`` (a resend) or ``("rejected", [])`` (then
        ``errors`` says why). A rejected order changes nothing else."""
        problem = self._check(order)
        if problem is None:
            problem, verdict = self._identity(order, x, y)
            if verdict == "ignored":
                return "ignored", []
        if problem is not None:
            problem.references = [("orderId", str(order.get("orderId", ""))),
                                  ("orderUpdateId", str(order.get("orderUpdateId", ""))),
                                  *problem.references]
            self.errors = [problem]
            return "rejected", []
        return "accepted", self._take(order)

    def _identity(self, order: dict[str, Any], x: float, y: float) -> tuple[Problem | None, str]:
        d = self.dialect
        oid, uid = order["orderId"], order["orderUpdateId"]
        first = order["nodes"][0]
        if oid == self.order_id and self.order_id:
            if self.canceled:
                return Problem(d.update_after_cancel, f"order {oid} was canceled; no update is taken"), ""
            if uid < self.order_update_id:
                return Problem(d.outdated_update, f"orderUpdateId {uid} is older than the current "
                                                  f"{self.order_update_id}"), ""
            if uid == self.order_update_id:
                if self._accepted.get(uid) == _content(order) or not d.same_update:
                    return None, "ignored"
                return Problem(d.same_update, f"orderUpdateId {uid} was already taken with other "
                                              "content"), ""
            node_id, seq = self.decision_point
            if (first["nodeId"], first["sequenceId"]) != (node_id, seq):
                return Problem(d.not_continuation,
                               f"update does not start at the decision point {node_id!r} (sequenceId "
                               f"{seq}): got {first['nodeId']!r} ({first['sequenceId']})",
                               references=[("nodeId", first["nodeId"])]), ""
            return None, "update"
        if not self.idle:
            return Problem(d.other_order, f"order {self.order_id!r} is still active"), ""
        pos = first["nodePosition"]
        reach = max(xy_deviation(first), START_NODE_MIN_RANGE_M)
        dist = math.hypot(pos["x"] - x, pos["y"] - y)
        if not dist <= reach:  # also when the robot's position is not known (nan)
            return Problem(d.start_out_of_range, f"first node {first['nodeId']!r} is {dist:.2f} m away "
                                                 f"(allowed {reach:.2f} m)",
                           references=[("nodeId", first["nodeId"])]), ""
        return None, "new"

    def _take(self, order: dict[str, Any]) -> list[dict[str, Any]]:
        nodes, edges = order["nodes"], order["edges"]
        is_update = order["orderId"] == self.order_id and bool(self.order_id)
        if is_update:
            # drop the old horizon (and its actions' states), append the new part after the
            # decision point; the decision point itself is kept as it was
            dropped = [n for n in self.nodes if not n["released"]]
            dropped += [e for e in self.edges if not e["released"]]
            for item in dropped:
                for a in item.get("actions", []):
                    self.action_states.pop(a["actionId"], None)
                    self.actions.pop(a["actionId"], None)
            self.nodes = [n for n in self.nodes if n["released"]]
            self.edges = [e for e in self.edges if e["released"]]
            new_nodes, to_run = nodes[1:], []
        else:
            self.action_states, self.actions = {}, {}
            self.nodes, self.edges = [], []
            self.canceled = False
            new_nodes = nodes[1:]
            first = nodes[0]
            self.last_node_id, self.last_node_sequence_id = first["nodeId"], first["sequenceId"]
            to_run = list(first.get("actions", []))
            self._accepted = {}
            for a in to_run:
                self._add_action(a)
        for item in (*new_nodes, *edges):
            for a in item.get("actions", []):
                self._add_action(a)
        self.nodes += [dict(n) for n in new_nodes]
        self.edges += [dict(e) for e in edges]
        self.nodes.sort(key=lambda n: n["sequenceId"])
        self.edges.sort(key=lambda e: e["sequenceId"])
        self.order_id, self.order_update_id = order["orderId"], order["orderUpdateId"]
        self._accepted[self.order_update_id] = _content(order)
        self.errors = []
        return to_run

    def _add_action(self, a: dict[str, Any]) -> None:
        self.actions[a["actionId"]] = a
        self.action_states[a["actionId"]] = {"actionId": a["actionId"], "actionType": a["actionType"],
                                             "actionStatus": "WAITING"}

    # --- checks beyond the schema ---------------------------------------------------------------
    def _check(self, order: dict[str, Any]) -> Problem | None:
        d = self.dialect
        nodes, edges = order["nodes"], order["edges"]
        if not nodes:
            return Problem(d.validation, "an order needs at least one node")
        if len(edges) != len(nodes) - 1:
            return Problem(d.validation, f"{len(nodes)} nodes need {len(nodes) - 1} edges, got {len(edges)}")
        s0 = nodes[0]["sequenceId"]
        for i, n in enumerate(nodes):
            if n["sequenceId"] != s0 + 2 * i:
                return Problem(d.validation, f"node {n['nodeId']!r}: sequenceId {n['sequenceId']}, expected "
                                             f"{s0 + 2 * i} (node and edge sequenceIds run up by one)",
                               references=[("nodeId", n["nodeId"])])
        for i, e in enumerate(edges):
            if e["sequenceId"] != s0 + 2 * i + 1:
                return Problem(d.validation, f"edge {e['edgeId']!r}: sequenceId {e['sequenceId']}, expected "
                                             f"{s0 + 2 * i + 1}", references=[("edgeId", e["edgeId"])])
            for key, node in (("startNodeId", nodes[i]), ("endNodeId", nodes[i + 1])):
                if key in e and e[key] != node["nodeId"]:
                    return Problem(d.validation, f"edge {e['edgeId']!r}: {key} {e[key]!r} is not node "
                                                 f"{node['nodeId']!r}", references=[("edgeId", e["edgeId"])])
        if not nodes[0]["released"]:
            return Problem(d.validation, "the first node must be released")
        horizon = False
        for i, n in enumerate(nodes):
            edge = edges[i - 1] if i > 0 else None
            if edge is not None:
                if edge["released"] and (horizon or not n["released"]):
                    return Problem(d.validation, f"edge {edge['edgeId']!r} is released but a node it joins "
                                                 "is not", references=[("edgeId", edge["edgeId"])])
                horizon = horizon or not edge["released"]
            if n["released"] and horizon:
                return Problem(d.validation, f"node {n['nodeId']!r} is released after the horizon began",
                               references=[("nodeId", n["nodeId"])])
            horizon = horizon or not n["released"]
        for n in nodes:
            pos = n.get("nodePosition")
            if pos is None:
                return Problem(d.validation, f"node {n['nodeId']!r} has no nodePosition (this vehicle "
                                             "navigates freely and needs one)",
                               references=[("nodeId", n["nodeId"])])
            if pos["mapId"] != self.map_id:
                return Problem(d.unknown_map, f"node {n['nodeId']!r} is on map {pos['mapId']!r}; the "
                                              f"vehicle runs on {self.map_id!r}",
                               references=[("nodeId", n["nodeId"])])
            for a in n.get("actions", []):
                if a["actionType"] not in NODE_ACTIONS:
                    return Problem(d.invalid_action, f"node action {a['actionType']!r} is not supported "
                                                     f"(node actions: {', '.join(sorted(NODE_ACTIONS))})",
                                   references=[("actionId", a["actionId"])])
        for e in edges:
            for key in UNSUPPORTED_EDGE_FIELDS:
                if key in e:
                    return Problem(d.unsupported, f"edge {e['edgeId']!r}: {key} is not supported (the "
                                                  "vehicle plans each edge itself)", level="CRITICAL",
                                   references=[("edgeId", e["edgeId"]), ("parameter", key)])
            if e.get("rotationAllowed") is False:
                return Problem(d.unsupported, f"edge {e['edgeId']!r}: rotationAllowed false is not supported",
                               level="CRITICAL", references=[("edgeId", e["edgeId"]),
                                                             ("parameter", "rotationAllowed")])
            speed = e.get("maximumSpeed", e.get("maxSpeed"))
            if speed is not None and speed < self.max_edge_speed_floor:
                return Problem(d.unsupported, f"edge {e['edgeId']!r}: maximum speed {speed} m/s is below the "
                                              f"vehicle's navigation speed {self.max_edge_speed_floor} m/s "
                                              "(no per-edge speed cap)", level="CRITICAL",
                               references=[("edgeId", e["edgeId"]), ("parameter", "maximumSpeed")])
            if e.get("actions"):
                a = e["actions"][0]
                return Problem(d.invalid_action, f"edge action {a['actionType']!r} is not supported (no "
                                                 "edge actions)", references=[("actionId", a["actionId"])])
        return None
