"""The MQTT transport of the vehicle (paho-mqtt): connect, last will, reconnect, publish, receive.

Runs paho's network loop in its own thread (``loop_start``); messages received are put in a
thread-safe inbox that the robot's control loop drains, so all VDA 5050 logic runs in the control
loop's thread. Per the standard (3.0.0 4.1 and 6.5): QoS 0 for order, instantActions, state,
visualization and factsheet, QoS 1 and retained for connection; the last will is
``CONNECTION_BROKEN`` (2.0: ``CONNECTIONBROKEN``) on the connection topic, set at every connect,
then ``ONLINE`` is published. A broker that went away and came back has lost the vehicle's will
and its retained messages, so after an unexpected loss the vehicle itself publishes the broken
state (stamped when the loss was noticed) before ``ONLINE``: a master control sees
CONNECTION_BROKEN then ONLINE whichever side failed. A graceful ``close`` publishes ``OFFLINE``.

URL: ``mqtt://[user[:password]@]host[:port]`` (1883) or ``mqtts://...`` (TLS, 8883; the CA bundle
and ``tls_insecure`` come from ``VdaConfig``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import ssl
import threading
import time
from typing import Any

import paho.mqtt.client as mqtt

from robot.vda5050 import messages
from robot.vda5050.protocol import VdaConfig, parse_url, redact_url

log = logging.getLogger("forklift.vda5050")
SUBSCRIBED = ("order", "instantActions")


class MqttLink:
    def __init__(self, cfg: VdaConfig) -> None:
        self.cfg = cfg
        self.inbox: queue.Queue[tuple[str, bytes] | tuple[str]] = queue.Queue()
        self._url = parse_url(cfg.mqtt_url)
        self._conn_id = 0
        self._lock = threading.Lock()
        self._lost_at: float | None = None
        self._closing = False
        self.connected = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                                  client_id=f"{cfg.manufacturer}-{cfg.serial_number}", clean_session=True)
        if self._url["username"]:
            self.client.username_pw_set(self._url["username"], self._url["password"])
        if self._url["tls"]:
            insecure = cfg.tls_insecure  # testing only: any certificate, any host name
            self.client.tls_set(ca_certs=cfg.tls_ca_file or None,
                                cert_reqs=ssl.CERT_NONE if insecure else ssl.CERT_REQUIRED)
            self.client.tls_insecure_set(insecure)
        self.client.reconnect_delay_set(min_delay=0.2, max_delay=2.0)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message

    def _connection(self, value: str, now: float | None = None) -> bytes:
        with self._lock:
            self._conn_id += 1
            hid = self._conn_id
        stamp = time.time() if now is None else now
        return json.dumps(messages.connection(self.cfg, hid, stamp, value)).encode()

    def start(self) -> None:
        # the will goes with the CONNECT packet: set before connecting (it is kept for reconnects)
        self.client.will_set(self.cfg.topic("connection"), self._connection("broken"), qos=1, retain=True)
        self.client.connect_async(self._url["host"], self._url["port"], keepalive=self.cfg.keepalive_s)
        self.client.loop_start()

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        if reason.is_failure:
            log.warning("MQTT broker %s refused the vehicle: %s", redact_url(self.cfg.mqtt_url), reason)
            return
        for name in SUBSCRIBED:
            client.subscribe(self.cfg.topic(name), qos=0)
        topic = self.cfg.topic("connection")
        if self._lost_at is not None:
            client.publish(topic, self._connection("broken", self._lost_at), qos=1, retain=True)
            self._lost_at = None
        client.publish(topic, self._connection("ONLINE"), qos=1, retain=True)
        log.info("VDA 5050 %s vehicle %s online at %s", self.cfg.version, self.cfg.serial_number,
                 redact_url(self.cfg.mqtt_url))
        self.connected.set()
        self.inbox.put(("connected",))

    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        was = self.connected.is_set()
        self.connected.clear()
        if was and self._lost_at is None and not self._closing:
            self._lost_at = time.time()
            log.warning("VDA 5050 vehicle %s lost the broker (%s); reconnecting",
                        self.cfg.serial_number, reason)

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        name = msg.topic.rsplit("/", 1)[-1]
        if name in SUBSCRIBED:
            self.inbox.put((name, bytes(msg.payload)))

    def poll(self) -> list[tuple[str, bytes] | tuple[str]]:
        out = []
        while True:
            try:
                out.append(self.inbox.get_nowait())
            except queue.Empty:
                return out

    def publish(self, topic: str, payload: dict[str, Any], qos: int = 0, retain: bool = False) -> bool:
        """Publish when connected; False (dropped) while the broker is away: state is always whole,
        so the next state after the reconnection tells everything."""
        if not self.connected.is_set():
            return False
        info = self.client.publish(self.cfg.topic(topic), json.dumps(payload), qos=qos, retain=retain)
        return info.rc == mqtt.MQTT_ERR_SUCCESS

    def close(self, clean: bool = True, timeout_s: float = 2.0) -> None:
        """``OFFLINE`` (retained) after a clean stop, the broken state after a crash, then DISCONNECT
        (after which the broker does not send the will)."""
        self._closing = True
        if self.connected.is_set():
            info = self.client.publish(self.cfg.topic("connection"),
                                       self._connection("OFFLINE" if clean else "broken"), qos=1, retain=True)
            with contextlib.suppress(RuntimeError, ValueError):
                info.wait_for_publish(timeout=timeout_s)
        self.client.disconnect()
        self.client.loop_stop()
