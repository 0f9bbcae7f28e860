"""The station's view of every forklift on its VDA 5050 broker, and pause/resume/cancel per forklift.

A master-control-side MQTT client (paho, its own thread) subscribes to ``connection``, ``state``,
``visualization`` and ``factsheet`` of every vehicle of the station's manufacturer
(``<interface>/v<major>/<manufacturer>/+/<topic>``) and keeps, per serial number, what the console
shows: connection state, pose, velocity, a summary of the last state, the footprint from the
factsheet, and a colour. ``pause``/``resume``/``cancel`` send the standard's instant actions
(``startPause``, ``stopPause``, ``cancelOrder``) to one vehicle. Every message received is checked
against the official schema of the station's version before it is used (a bad one is counted and
ignored). ``snapshot`` is a dict per forklift, so other services add their own keys to it.
"""

from __future__ import annotations

import itertools
import json
import logging
import ssl
import threading
import time
from typing import Any

import paho.mqtt.client as mqtt

from robot.vda5050 import schema
from robot.vda5050.protocol import DEFAULT_INTERFACE, DIALECTS, SERIAL_RE, VdaConfig, parse_url, timestamp

log = logging.getLogger("forklift.fleet")
TOPICS = ("connection", "state", "visualization", "factsheet")
# one colour per forklift, by its number (FL-1 first); readable on the light map and in 3-D
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2")
ACTIONS = {"pause": "startPause", "resume": "stopPause", "cancel": "cancelOrder"}


class UnknownForklift(LookupError):
    """No vehicle with that serial number has been heard on the broker."""


class FleetUnavailable(RuntimeError):
    """No broker (VDA 5050 off), or the broker is not reachable now, or the vehicle is not online."""


def colour_of(serial: str, index: int) -> str:
    """``FL-N`` gets the N-th colour; other serials the colour of their order of appearance."""
    tail = serial.rsplit("-", 1)[-1]
    n = int(tail) - 1 if tail.isdigit() else index
    return PALETTE[n % len(PALETTE)]


class FleetService:
    def __init__(self, cfg: VdaConfig) -> None:
        self.cfg = cfg
        self.dialect = DIALECTS[cfg.version]
        interface = cfg.interface_name or DEFAULT_INTERFACE[cfg.version]
        self.base = f"{interface}/v{cfg.version.split('.')[0]}/{cfg.manufacturer}"
        self._lock = threading.Lock()
        self._forklifts: dict[str, dict[str, Any]] = {}
        self._header = itertools.count(1)
        self._ids = itertools.count(1)
        self.invalid = 0  # messages refused by the schema
        self.connected = threading.Event()
        self._url = parse_url(cfg.mqtt_url)
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                                  client_id=f"{cfg.manufacturer}-station-{id(self):x}")
        if self._url["username"]:
            self.client.username_pw_set(self._url["username"], self._url["password"])
        if self._url["tls"]:
            self.client.tls_set(ca_certs=cfg.tls_ca_file or None,
                                cert_reqs=ssl.CERT_NONE if cfg.tls_insecure else ssl.CERT_REQUIRED)
            self.client.tls_insecure_set(cfg.tls_insecure)
        self.client.reconnect_delay_set(0.2, 2.0)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = lambda *a: self.connected.clear()
        self.client.on_message = self._on_message

    # --- connection ------------------------------------------------------------------------
    def start(self) -> None:
        self.client.connect_async(self._url["host"], self._url["port"], keepalive=15)
        self.client.loop_start()

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()

    def _on_connect(self, client, userdata, flags, reason, props) -> None:
        if reason.is_failure:
            log.warning("the broker refused the station's fleet client: %s", reason)
            return
        client.subscribe([(f"{self.base}/+/{t}", 1 if t == "connection" else 0) for t in TOPICS])
        self.connected.set()

    def _on_message(self, client, userdata, msg) -> None:
        parts = msg.topic.split("/")
        if len(parts) != 5 or not SERIAL_RE.match(parts[3]):
            return
        serial, topic = parts[3], parts[4]
        try:
            payload = json.loads(msg.payload)
        except ValueError:
            self.invalid += 1
            return
        if not isinstance(payload, dict) or schema.errors(self.cfg.version, topic, payload):
            self.invalid += 1
            return
        with self._lock:
            f = self._forklifts.get(serial)
            if f is None:
                colour = colour_of(serial, len(self._forklifts))
                f = self._forklifts[serial] = {"serial": serial, "colour": colour, "connection": None,
                                               "pose": None, "velocity": None, "state": None,
                                               "footprint": None, "last_seen": None}
            f["last_seen"] = time.time()
            if topic == "connection":
                f["connection"] = payload.get("connectionState")
            elif topic == "visualization":
                self._take_pose(f, payload)
            elif topic == "state":
                self._take_pose(f, payload)
                f["state"] = self._summary(payload)
            elif topic == "factsheet":
                f["footprint"] = self._footprint(payload)

    def _take_pose(self, f: dict[str, Any], msg: dict[str, Any]) -> None:
        pos = msg.get(self.dialect.position)
        if pos:
            f["pose"] = {"x": pos["x"], "y": pos["y"], "yaw": pos["theta"], "map_id": pos.get("mapId", ""),
                         "localized": pos.get(self.dialect.position_ok)}
        vel = msg.get("velocity")
        if vel:
            f["velocity"] = {"vx": vel.get("vx", 0.0), "omega": vel.get("omega", 0.0)}

    def _summary(self, s: dict[str, Any]) -> dict[str, Any]:
        d = self.dialect
        power = s.get(d.power) or {}
        instant = s.get(d.instant_states, s.get("actionStates", []))
        return {
            "order_id": s.get("orderId", ""), "order_update_id": s.get("orderUpdateId", 0),
            "last_node_id": s.get("lastNodeId", ""), "driving": s.get("driving", False),
            "paused": bool(s.get("paused", False)), "operating_mode": s.get("operatingMode", ""),
            "new_base_request": bool(s.get("newBaseRequest", False)),
            "nodes_left": len(s.get("nodeStates", [])), "edges_left": len(s.get("edgeStates", [])),
            "battery": power.get(d.charge), "loaded": bool(s.get("loads")),
            "estop": (s.get("safetyState") or {}).get(d.estop_key, "NONE"),
            "errors": [{"type": e.get("errorType", ""), "level": e.get("errorLevel", ""),
                        "description": e.get("errorDescription", "")} for e in s.get("errors", [])],
            "actions": [{"id": a.get("actionId", ""), "type": a.get("actionType", ""),
                         "status": a.get("actionStatus", "")} for a in (instant or [])][-5:],
            "timestamp": s.get("timestamp", ""),
        }

    def _footprint(self, fs: dict[str, Any]) -> list[list[float]] | None:
        geometry = fs.get("mobileRobotGeometry") or fs.get("agvGeometry") or {}
        for env in geometry.get("envelopes2d", []):
            points = env.get("vertices") or env.get("polygonPoints") or []
            if points:
                return [[float(p["x"]), float(p["y"])] for p in points]
        return None

    # --- what the API gives ---------------------------------------------------------------
    def snapshot(self) -> dict[str, dict[str, Any]]:
        """Every forklift heard on the broker, by serial number (a copy)."""
        with self._lock:
            return {s: json.loads(json.dumps(f)) for s, f in sorted(self._forklifts.items())}

    def instant(self, serial: str, what: str) -> str:
        """Send ``pause`` | ``resume`` | ``cancel`` to one forklift; returns the actionId."""
        if what not in ACTIONS:
            raise ValueError(f"unknown fleet action {what!r}; expected one of {', '.join(ACTIONS)}")
        with self._lock:
            f = self._forklifts.get(serial)
            online = f is not None and f["connection"] == "ONLINE"
        if f is None:
            raise UnknownForklift(f"no forklift {serial!r} on the broker (known: "
                                  f"{', '.join(self.snapshot()) or 'none'})")
        if not self.connected.is_set():
            raise FleetUnavailable("the station is not connected to the MQTT broker")
        if not online:
            why = f["connection"] or "no connection state"
            raise FleetUnavailable(f"forklift {serial} is not online ({why})")
        action_id = f"station-{what}-{next(self._ids)}"
        msg = {"headerId": next(self._header), "timestamp": timestamp(time.time()),
               "version": self.cfg.version, "manufacturer": self.cfg.manufacturer, "serialNumber": serial,
               "actions": [{"actionId": action_id, "actionType": ACTIONS[what], "blockingType": "NONE",
                            "actionParameters": []}]}
        problems = schema.errors(self.cfg.version, "instantActions", msg)
        if problems:  # a bug here, never the operator's input: say so rather than send it
            raise RuntimeError(f"instantActions would not validate: {problems[0]}")
        info = self.client.publish(f"{self.base}/{serial}/instantActions", json.dumps(msg), qos=0)
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            raise FleetUnavailable(f"the broker did not take the message (rc {info.rc})")
        return action_id
