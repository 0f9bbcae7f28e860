"""The master control: forklifts as VDA 5050 vehicles over MQTT, driven on the route graph.

It subscribes to every vehicle's ``state``, ``connection`` and ``factsheet`` under
``interfaceName/majorVersion/manufacturer/+/`` (the standard's topic levels), places each forklift
on the route graph where it stands, and runs *tasks*: a list of legs (a goal node and the node actions
there, e.g. ``pick`` at a bay's dock), one VDA 5050 order per leg. Traffic control
(``server.fleet.traffic``) decides how much of each route is released; the base in the order grows by
order updates as reservations allow, and what a forklift has passed (its ``lastNodeSequenceId``) is
released at once. Every order is checked against the official schema of the version before it is
sent (``sent_invalid`` counts any that would not be, and those are not sent).

Assignment (``choose_vehicle``): a queued task goes to the nearest (route time) idle forklift that is
online, on the graph, and has at least ``min_task_soc`` charge (a forklift that does not measure its
battery counts as charged: the vehicle says so with a ``BATTERY_NOT_MEASURED`` information). An idle
forklift below ``low_soc`` is sent to the charger node (when the graph has one) first.

Faults: a forklift whose connection breaks keeps its reservations (it drives on to the end of its
released base and stops there), and it gets nothing new until it is ONLINE again; its reservations go
only when it is known stopped (a state that says so, or ``forget``). The clock is the caller's:
``tick(now)`` runs one round; ``start()`` runs the MQTT client and a thread calling it.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from robot.vda5050 import schema
from robot.vda5050.protocol import DEFAULT_INTERFACE, DIALECTS, parse_url
from server.fleet.graph import RouteGraph
from server.fleet.orders import build_order, instant_actions, node_action
from server.fleet.traffic import Traffic, TrafficError

log = logging.getLogger("forklift.fleet")

PLACE_REACH_M = 0.5  # a forklift this close to a node stands on it
TASK_STATUSES = ("queued", "running", "succeeded", "failed", "canceled")


@dataclass
class MasterConfig:
    mqtt_url: str
    map_id: str
    version: str = "3.0.0"
    interface_name: str = ""  # "": the version's default (vda5050 / uagv)
    manufacturer: str = "forklift-station"
    low_soc: float = 30.0  # % : an idle forklift below this goes to charge *assumed*
    min_task_soc: float = 40.0  # % : needed to take a task *assumed*
    charge_node: str = "charger"
    lookahead: int = 3
    speed_floor: float = 0.5  # the vehicles' navigation speed: edge caps below it are not sent
    tick_s: float = 0.1

    @property
    def prefix(self) -> str:
        iface = self.interface_name or DEFAULT_INTERFACE[self.version]
        return f"{iface}/v{self.version.split('.')[0]}/{self.manufacturer}"


@dataclass
class Leg:
    goal: str
    actions: list[dict[str, Any]] = field(default_factory=list)  # node actions at the goal


@dataclass
class Task:
    id: str
    legs: list[Leg]
    kind: str = "transport"  # transport | swap | charge
    vehicle: str | None = None  # wanted (None: any) and then assigned
    status: str = "queued"
    leg: int = 0
    reason: str = ""
    created: float = 0.0
    ended: float | None = None
    on_leg_done: Callable[[Task, int], None] | None = None  # e.g. the inventory follows a pick

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "vehicle": self.vehicle, "status": self.status,
                "leg": self.leg, "legs": [{"goal": g.goal, "actions": [a["actionType"] for a in g.actions]}
                                          for g in self.legs], "reason": self.reason}


@dataclass
class Vehicle:
    serial: str
    connection: str = ""  # ONLINE | OFFLINE | CONNECTION_BROKEN (2.0: CONNECTIONBROKEN) | "" unknown
    state: dict[str, Any] | None = None
    factsheet: dict[str, Any] | None = None
    task: str | None = None
    order_id: str = ""  # the order of the current leg
    update_id: int = 0
    sent_nodes: list[str] = field(default_factory=list)
    sent_released: int = -1
    leg_actions: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    reason: str = ""  # why it stands (waiting for traffic, off the graph...)
    placed: bool = False
    arrived: bool = False  # the current leg's goal reached (its actions may still run)
    acked: bool = False  # the vehicle's state has shown the current order

    @property
    def online(self) -> bool:
        return self.connection == "ONLINE"

    def soc(self, version: str) -> float | None:
        """State of charge in %, None when the vehicle does not measure it."""
        s = self.state or {}
        if any(i.get("infoType") == "BATTERY_NOT_MEASURED" for i in s.get("information", [])):
            return None
        d = DIALECTS[version]
        return (s.get(d.power) or {}).get(d.charge)

    def xy(self, version: str) -> tuple[float, float] | None:
        p = (self.state or {}).get(DIALECTS[version].position)
        if not p or not p.get(DIALECTS[version].position_ok, True):
            return None
        return p["x"], p["y"]


def choose_vehicle(graph: RouteGraph, goal: str, candidates: dict[str, tuple[str, float | None]],
                   min_soc: float) -> tuple[str | None, str]:
    """The nearest candidate (route time from its node to ``goal``) with enough charge.

    ``candidates``: serial -> (node it stands at, state of charge or None = not measured)."""
    best, best_t, why = None, math.inf, "no idle forklift"
    for serial, (node, soc) in sorted(candidates.items()):
        if soc is not None and soc < min_soc:
            why = f"{serial} has {soc:.0f} % < {min_soc:.0f} %"
            continue
        route = graph.route(node, goal)
        if route is None:
            why = f"{serial} has no route to {goal}"
            continue
        t = sum(graph.digraph()[a][b]["cost"] for a, b in itertools.pairwise(route))
        if t < best_t:
            best, best_t = serial, t
    return best, ("" if best else why)


class MasterControl:
    def __init__(self, graph: RouteGraph, cfg: MasterConfig) -> None:
        self.graph = graph
        self.cfg = cfg
        self.dialect = DIALECTS[cfg.version]
        self.traffic = Traffic(graph, lookahead=cfg.lookahead)
        self.vehicles: dict[str, Vehicle] = {}
        self.tasks: dict[str, Task] = {}
        self.lock = threading.RLock()
        self.received_invalid: list[str] = []  # vehicle messages that break the schema
        self.sent_invalid: list[str] = []  # orders that would have broken it (not sent)
        self.sent: list[tuple[str, dict[str, Any]]] = []  # (topic, message), every message published
        self.deadlocks = 0
        self.deadlocks_unresolved = 0
        self.events: list[str] = []  # waits, re-routes, give-ways: the last 200
        self._ids = itertools.count(1)
        self._header = itertools.count(1)
        self._client = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.publish: Callable[[str, dict[str, Any]], None] = self._mqtt_publish

    # --- MQTT ------------------------------------------------------------------------------
    def start(self) -> None:
        import paho.mqtt.client as mqtt

        url = parse_url(self.cfg.mqtt_url)
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"master-{next(self._ids)}-{id(self)}")
        if url.get("username"):
            c.username_pw_set(url["username"], url.get("password"))
        if url.get("tls"):
            c.tls_set()
        c.reconnect_delay_set(0.2, 2.0)
        c.on_connect = lambda cl, *a: cl.subscribe([(f"{self.cfg.prefix}/+/{t}", 1)
                                                    for t in ("state", "connection", "factsheet")])
        c.on_message = lambda cl, ud, msg: self.receive(msg.topic, msg.payload)
        c.connect_async(url["host"], url["port"], keepalive=15)
        c.loop_start()
        self._client = c
        self._thread = threading.Thread(target=self._run, name="fleet-master", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._client is not None:
            self._client.disconnect()
            self._client.loop_stop()

    def _run(self) -> None:
        while not self._stop.wait(self.cfg.tick_s):
            try:
                self.tick(time.monotonic())
            except Exception:  # one bad round must not stop dispatch
                log.exception("fleet master tick failed")

    def _mqtt_publish(self, topic: str, msg: dict[str, Any]) -> None:
        if self._client is not None:
            self._client.publish(topic, json.dumps(msg), qos=0)

    def _send(self, serial: str, topic: str, msg: dict[str, Any]) -> bool:
        errs = schema.errors(self.cfg.version, topic, msg)
        if errs:
            self.sent_invalid.append(f"{serial} {topic}: {errs[0]}")
            log.error("not sending an invalid %s to %s: %s", topic, serial, errs[0])
            return False
        full = f"{self.cfg.prefix}/{serial}/{topic}"
        self.sent.append((full, msg))
        self.publish(full, msg)
        return True

    def receive(self, topic: str, payload: bytes) -> None:
        """One message of a vehicle (any thread)."""
        parts = topic.split("/")
        if len(parts) != 5:
            return
        serial, name = parts[3], parts[4]
        try:
            msg = json.loads(payload)
        except ValueError:
            self.received_invalid.append(f"{serial} {name}: not JSON")
            return
        if not payload:
            return  # a cleared retained message
        errs = schema.errors(self.cfg.version, name, msg)
        if errs:
            self.received_invalid.append(f"{serial} {name}: {errs[0]}")
            return
        with self.lock:
            v = self.vehicles.setdefault(serial, Vehicle(serial))
            if name == "state":
                v.state = msg
            elif name == "connection":
                v.connection = msg["connectionState"]
            elif name == "factsheet":
                v.factsheet = msg

    # --- tasks -----------------------------------------------------------------------------
    def submit(self, legs: list[Leg], kind: str = "transport", vehicle: str | None = None,
               on_leg_done: Callable[[Task, int], None] | None = None, now: float = 0.0) -> Task:
        for leg in legs:
            if leg.goal not in self.graph.nodes:
                raise TrafficError(f"no node {leg.goal!r} in the route graph")
        if not legs:
            raise TrafficError("a task needs at least one leg")
        with self.lock:
            t = Task(f"t{next(self._ids)}", legs, kind, vehicle, created=now, on_leg_done=on_leg_done)
            self.tasks[t.id] = t
            return t

    def cancel_task(self, task_id: str) -> Task:
        with self.lock:
            t = self.tasks[task_id]
            if t.status == "running" and t.vehicle:
                self.instant(t.vehicle, "cancelOrder")
            if t.status in ("queued", "running"):
                self._end(t, "canceled", "canceled by the operator")
            return t

    def instant(self, serial: str, action_type: str) -> str:
        aid = f"m-{action_type}-{next(self._ids)}"
        msg = instant_actions(self.cfg.version, self.cfg.manufacturer, serial, next(self._header),
                              [(aid, action_type)])
        self._send(serial, "instantActions", msg)
        return aid

    def forget(self, serial: str) -> None:
        """The operator says the forklift is gone and stands still: release what it holds."""
        with self.lock:
            self.traffic.remove(serial)
            v = self.vehicles.get(serial)
            if v is not None:
                v.placed = False

    # --- one round -----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        with self.lock:
            for v in self.vehicles.values():
                self._follow(v, now)
            self._assign(now)
            for v in self.vehicles.values():
                self._start_leg(v)
            r = self.traffic.step()
            self.deadlocks += len(r.deadlocks)
            self.deadlocks_unresolved += len(r.unresolved)
            for who, how in r.resolved:
                self._event(f"{who} {how}")
            for v in self.vehicles.values():
                w = self.traffic.waits.get(v.serial)
                v.reason = w.reason if w is not None else ("" if v.placed else v.reason)
                self._dispatch(v)

    def _event(self, text: str) -> None:
        self.events = [*self.events[-199:], text]
        log.info("fleet: %s", text)

    def _follow(self, v: Vehicle, now: float) -> None:
        """Place the forklift on the graph; follow its progress along the current order."""
        s = v.state
        if s is None:
            return
        if not v.placed:
            if not v.online:
                return
            xy = v.xy(self.cfg.version)
            if xy is None:
                v.reason = "not localized"
                return
            node, d = self.graph.nearest_node(*xy)
            if d > PLACE_REACH_M:
                v.reason = f"off the route graph: {d:.2f} m from the nearest node {node.id}"
                return
            try:
                self.traffic.place(v.serial, node.id)
            except TrafficError as exc:
                v.reason = str(exc)
                return
            v.placed, v.reason = True, ""
            self._event(f"{v.serial} placed at {node.id}")
            return
        p = self.traffic.plans.get(v.serial)
        if not v.order_id:
            return
        if s.get("orderId") == v.order_id:
            v.acked = True
        elif v.acked and s.get("orderId") == "" and v.online and not s.get("driving"):
            # the vehicle came back without its order book (its process restarted): it is known to
            # stand, so what it held is released and it is placed again where it stands
            task = self.tasks.get(v.task or "")
            if task is not None and task.status == "running":
                self._end(task, "failed", f"{v.serial} lost order {v.order_id} (restarted)")
            self._event(f"{v.serial} lost order {v.order_id}: reservations released")
            self.traffic.remove(v.serial)
            v.placed, v.order_id, v.sent_nodes, v.sent_released, v.arrived = False, "", [], -1, False
            v.acked = False
            return
        if s.get("orderId") != v.order_id:
            ref = {"referenceKey": "orderId", "referenceValue": v.order_id}
            refused = [e for e in s.get("errors", []) if ref in e.get("errorReferences", [])]
            task = self.tasks.get(v.task or "")
            if refused and task is not None and task.status == "running":
                e = refused[0]
                self._end(task, "failed", f"{v.serial} refused order {v.order_id}: {e['errorType']}: "
                                          f"{e.get('errorDescription', '')}")
            return
        idx = s.get("lastNodeSequenceId", 0) // 2
        if p is not None and p.at < idx <= p.released and s.get("lastNodeId") == p.nodes[idx]:
            self.traffic.reached(v.serial, idx)
        if v.sent_nodes and idx == len(v.sent_nodes) - 1 and s.get("lastNodeId") == v.sent_nodes[-1]:
            v.arrived = True
        task = self.tasks.get(v.task or "")
        if task is None or task.status != "running":
            if v.arrived and not s.get("nodeStates"):
                v.order_id = ""  # an evasion or a canceled task's order is over
            return
        states = {a["actionId"]: a["actionStatus"] for a in s.get("actionStates", [])}
        mine = [a["actionId"] for acts in v.leg_actions.values() for a in acts]
        if any(states.get(a) == "FAILED" for a in mine):
            self._end(task, "failed", f"{v.serial}: action failed at {task.legs[task.leg].goal}")
            return
        errors = [e for e in s.get("errors", []) if e.get("errorLevel") in ("FATAL", "CRITICAL")
                  or e.get("errorType") in (self.dialect.node_unreachable, self.dialect.validation)]
        if errors:
            self._end(task, "failed", f"{v.serial}: {errors[0]['errorType']}: "
                                      f"{errors[0].get('errorDescription', '')}")
            return
        if v.arrived and not s.get("nodeStates") and all(states.get(a) == "FINISHED" for a in mine):
            done = task.leg
            task.leg += 1
            v.order_id, v.sent_nodes, v.sent_released, v.arrived = "", [], -1, False
            if task.on_leg_done is not None:
                task.on_leg_done(task, done)
            if task.leg == len(task.legs):
                self._end(task, "succeeded", "", now)

    def _end(self, task: Task, status: str, reason: str, now: float | None = None) -> None:
        task.status, task.reason, task.ended = status, reason, now
        v = self.vehicles.get(task.vehicle or "")
        if v is not None and v.task == task.id:
            v.task = None
        if reason:
            self._event(f"task {task.id} {status}: {reason}")

    def _idle(self, v: Vehicle) -> bool:
        s = v.state or {}
        return (v.placed and v.online and v.task is None and not v.order_id
                and v.serial not in self.traffic.plans and not s.get("nodeStates"))

    def _assign(self, now: float) -> None:
        idle = {v.serial: v for v in self.vehicles.values() if self._idle(v)}
        for serial, v in sorted(idle.items()):  # low battery first: to the charger
            soc = v.soc(self.cfg.version)
            if soc is not None and soc < self.cfg.low_soc and self.cfg.charge_node in self.graph.nodes \
                    and self.traffic.where(serial) != self.cfg.charge_node:
                t = self.submit([Leg(self.cfg.charge_node)], kind="charge", vehicle=serial, now=now)
                self._event(f"{serial} at {soc:.0f} %: to {self.cfg.charge_node} ({t.id})")
        for t in sorted((t for t in self.tasks.values() if t.status == "queued"), key=lambda t: t.created):
            cands = {s: (self.traffic.where(s), v.soc(self.cfg.version)) for s, v in idle.items()
                     if v.task is None and (t.vehicle is None or t.vehicle == s)}
            min_soc = 0.0 if t.kind == "charge" else self.cfg.min_task_soc
            serial, why = choose_vehicle(self.graph, t.legs[0].goal, cands, min_soc)
            if serial is None:
                t.reason = why
                continue
            t.vehicle, t.status, t.reason = serial, "running", ""
            self.vehicles[serial].task = t.id
            self._event(f"task {t.id} ({t.kind}) to {serial}")

    def _start_leg(self, v: Vehicle) -> None:
        task = self.tasks.get(v.task or "")
        if task is None or task.status != "running" or v.order_id or v.serial in self.traffic.plans:
            return
        if not v.online:
            return
        leg = task.legs[task.leg]
        try:
            p = self.traffic.plan(v.serial, leg.goal)
        except TrafficError as exc:
            task.reason = str(exc)
            return
        acts = [dict(a, actionId=f"{task.id}-{task.leg}-{k}-{a['actionType']}")
                for k, a in enumerate(leg.actions)]
        v.leg_actions = {len(p.nodes) - 1: acts} if acts else {}
        if p.done:  # already at the goal: a one-node order runs the actions here
            self._new_order(v, [leg.goal], 0)

    def _new_order(self, v: Vehicle, nodes: list[str], released: int) -> None:
        order_id = f"{v.serial}-{next(self._ids)}"
        msg = build_order(self.graph, nodes, order_id=order_id, update_id=0, start=0, released=released,
                          version=self.cfg.version, manufacturer=self.cfg.manufacturer, serial=v.serial,
                          header_id=next(self._header), map_id=self.cfg.map_id, actions=v.leg_actions,
                          speed_floor=self.cfg.speed_floor)
        if self._send(v.serial, "order", msg):
            v.order_id, v.update_id, v.acked = order_id, 0, False
            v.sent_nodes, v.sent_released, v.arrived = list(nodes), released, False
            return
        task = self.tasks.get(v.task or "")
        if task is not None:  # a bug of ours, not the vehicle's: say so, stop the task
            self._end(task, "failed", f"order for {v.serial} not valid: {self.sent_invalid[-1]}")
        self.traffic.cancel(v.serial)

    def _dispatch(self, v: Vehicle) -> None:
        """Send the order of a fresh plan, or an update when the base grew or the horizon changed."""
        p = self.traffic.plans.get(v.serial)
        if p is None or not v.online:
            return
        if not v.order_id:
            if v.task is None:
                v.leg_actions = {}  # a plan traffic control made (moving out of someone's way)
            s = v.state or {}
            if s.get("nodeStates") or p.released == p.at:
                return  # the vehicle is still busy, or nothing released yet
            self._new_order(v, p.nodes, p.released)
            return
        if p.released > v.sent_released or p.nodes[v.sent_released:] != v.sent_nodes[v.sent_released:]:
            start = v.sent_released
            v.update_id += 1
            msg = build_order(self.graph, p.nodes, order_id=v.order_id, update_id=v.update_id, start=start,
                              released=p.released, version=self.cfg.version,
                              manufacturer=self.cfg.manufacturer, serial=v.serial,
                              header_id=next(self._header), map_id=self.cfg.map_id,
                              actions=v.leg_actions, speed_floor=self.cfg.speed_floor)
            if self._send(v.serial, "order", msg):
                v.sent_nodes, v.sent_released = list(p.nodes), p.released

    # --- what the API shows -----------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            vehicles = {}
            for s, v in sorted(self.vehicles.items()):
                p = self.traffic.plans.get(s)
                vehicles[s] = {
                    "connection": v.connection, "placed": v.placed, "node": self.traffic.where(s),
                    "task": v.task, "order_id": v.order_id, "order_update_id": v.update_id,
                    "route": p.nodes if p else [], "released_to": p.released if p else None,
                    "reserved": self.traffic.held_elements(s), "waiting": v.reason,
                    "state_of_charge": v.soc(self.cfg.version), "position": v.xy(self.cfg.version),
                }
            return {
                "vehicles": vehicles,
                "tasks": [t.as_dict() for t in self.tasks.values()],
                "deadlocks": self.deadlocks, "deadlocks_unresolved": self.deadlocks_unresolved,
                "events": self.events[-50:], "received_invalid": self.received_invalid[-20:],
                "sent_invalid": self.sent_invalid[-20:],
            }


def pick(action_id: str, height: float | None = None) -> dict[str, Any]:
    return node_action("pick", action_id, **({"height": height} if height is not None else {}))


def drop(action_id: str, height: float | None = None) -> dict[str, Any]:
    return node_action("drop", action_id, **({"height": height} if height is not None else {}))
