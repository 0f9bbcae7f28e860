"""Test helpers for VDA 5050: a master-control client (real paho) that records and validates every
message of a vehicle, order builders, and a robot process running the vehicle side."""

from __future__ import annotations

import copy
import itertools
import json
import multiprocessing as mp
import queue
import threading
import time
from typing import Any

import paho.mqtt.client as mqtt

from robot.runtime.config import RuntimeConfig
from robot.runtime.process import Shutdown, run_robot_process
from robot.vda5050 import schema
from robot.vda5050.protocol import VdaConfig, timestamp
from tests.server_support import wait_until

_ids = itertools.count(1)


class Master:
    """Subscribes to everything under the vehicle's topic prefix; checks every message it gets
    against the official schema of the vehicle's version (``invalid`` collects the failures)."""

    def __init__(self, cfg: VdaConfig, port: int) -> None:
        self.cfg, self.port = cfg, port
        self.messages: list[tuple[str, dict[str, Any], bool]] = []  # (topic, payload, retained)
        self.invalid: list[str] = []
        self._lock = threading.Lock()
        self._header = itertools.count(0)
        self.subscribed = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"master-{next(_ids)}")
        self.client.reconnect_delay_set(0.05, 0.2)
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self.client.on_subscribe = lambda *a: self.subscribed.set()
        self.client.connect_async("127.0.0.1", port, keepalive=5)
        self.client.loop_start()
        wait_until(self.subscribed.is_set, 10.0, what="master subscribed")

    def _on_connect(self, client, userdata, flags, reason, props) -> None:
        client.subscribe(self.cfg.topic_prefix + "/#", qos=1)

    def _on_message(self, client, userdata, msg) -> None:
        name = msg.topic.rsplit("/", 1)[-1]
        try:
            payload = json.loads(msg.payload)
        except ValueError:
            payload = {"_raw": msg.payload.decode(errors="replace")}
        if name not in ("order", "instantActions"):  # what the vehicle sends
            for err in schema.errors(self.cfg.version, name, payload):
                self.invalid.append(f"{name}: {err}")
        with self._lock:
            self.messages.append((name, payload, bool(msg.retain)))

    def of(self, topic: str) -> list[dict[str, Any]]:
        with self._lock:
            return [p for t, p, _ in self.messages if t == topic]

    def last_state(self) -> dict[str, Any] | None:
        states = self.of("state")
        return states[-1] if states else None

    def wait_state(self, pred, timeout: float = 30.0, what: str = "state") -> dict[str, Any]:
        def ok():
            s = self.last_state()
            return s if s is not None and pred(s) else None
        return wait_until(ok, timeout, what=what)

    def send(self, topic: str, body: dict[str, Any]) -> dict[str, Any]:
        msg = {"headerId": next(self._header), "timestamp": timestamp(time.time()),
               "version": self.cfg.version, "manufacturer": self.cfg.manufacturer,
               "serialNumber": self.cfg.serial_number, **body}
        self.client.publish(self.cfg.topic(topic), json.dumps(msg), qos=0)
        return msg

    def instant(self, action_type: str, **params: Any) -> str:
        aid = f"ia-{next(_ids)}"
        action = {"actionId": aid, "actionType": action_type, "blockingType": "NONE",
                  "actionParameters": [{"key": k, "value": v} for k, v in params.items()]}
        self.send("instantActions", {"actions": [action]})
        return aid

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def node(cfg: VdaConfig, node_id: str, seq: int, x: float, y: float, released: bool = True,
         dev: float = 0.25, theta: float | None = None, actions: list | None = None,
         map_id: str = "room") -> dict[str, Any]:
    pos: dict[str, Any] = {"x": x, "y": y, "mapId": map_id}
    if cfg.version.startswith("3"):
        pos["allowedDeviationXY"] = {"a": dev, "b": dev, "theta": 0.0}
    else:
        pos["allowedDeviationXY"] = dev
    if theta is not None:
        pos["theta"] = theta
        pos["allowedDeviationTheta"] = 0.2
    return {"nodeId": node_id, "sequenceId": seq, "released": released, "nodePosition": pos,
            "actions": actions or []}


def edge(cfg: VdaConfig, a: dict[str, Any], b: dict[str, Any], released: bool = True) -> dict[str, Any]:
    e = {"edgeId": f"{a['nodeId']}-{b['nodeId']}", "sequenceId": a["sequenceId"] + 1, "released": released,
         "actions": []}
    if cfg.version.startswith("2"):
        e.update(startNodeId=a["nodeId"], endNodeId=b["nodeId"])
    return e


def order(cfg: VdaConfig, order_id: str, update_id: int, nodes: list[dict[str, Any]],
          horizon_from: int | None = None) -> dict[str, Any]:
    """Nodes chained by edges; nodes from index ``horizon_from`` on (and their edges) unreleased."""
    nodes = copy.deepcopy(nodes)
    if horizon_from is not None:
        nodes = [dict(n, released=i < horizon_from) for i, n in enumerate(nodes)]
    edges = [edge(cfg, a, b, released=b["released"]) for a, b in itertools.pairwise(nodes)]
    return {"orderId": order_id, "orderUpdateId": update_id, "nodes": nodes, "edges": edges}


class RobotProc:
    """The robot process (spawned, real stack, simulated forklift) with the vehicle side on."""

    def __init__(self, cfg: RuntimeConfig) -> None:
        ctx = mp.get_context("spawn")
        self.commands, self.states = ctx.Queue(), ctx.Queue(maxsize=4)
        self.proc = ctx.Process(target=run_robot_process, args=(cfg, self.commands, self.states), daemon=True)
        self.proc.start()
        self.latest = self.states.get(timeout=60.0)

    def state(self):
        """The newest robot state (ground truth in ``sim_truth``)."""
        while True:
            try:
                self.latest = self.states.get_nowait()
            except queue.Empty:
                return self.latest

    def wait(self, pred, timeout: float = 30.0, what: str = "robot state"):
        return wait_until(lambda: (s := self.state()) is not None and pred(s) and s, timeout, what=what)

    def stop(self) -> None:
        if self.proc.is_alive():
            self.commands.put(Shutdown())
            self.proc.join(15.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
