"""One simulated world shared by several robot processes: bodies and simulated time over MQTT.

Each robot process simulates only its own forklift. After every control period it publishes its
forklift's true body (``robot.sim.bodies``) on ``<root>/<world>/<serial>/truth`` (retained, so a
process that joins later sees everyone at once) and reads the others' from ``<root>/<world>/+/truth``.
Before it lets the next period pass it asks ``may_advance``: the ``StepBound`` of
``robot.runtime.pacing`` holds it while it is more than ``lag_periods`` ahead of any peer, and the
simulator then steps against the peers' bodies of exactly ``lag_periods`` earlier (``bodies_at``):
whatever the host's load, the same bodies at the same instants. Robot-robot contact is judged at
equal instants (``robot.sim.bodies.ContactJudge``, fed from ``received``), so the lag costs the
judge nothing. The root is not a VDA 5050 one, so the VDA topics carry only schema-valid
messages.

Presence on ``<root>/<world>/<serial>/presence`` (retained, QoS 1): ``alive`` at every connect,
``left`` at a clean stop (its body is taken out of the others' worlds), ``crashed`` as the MQTT last
will and when the process fails (its body stays where it stopped, as a stopped forklift would, and
nobody waits for it any more). A process that starts again under the same serial in a world that
still holds its body continues from that body's pose (``join``).

Times on the wire are world times: a process's own simulated clock starts at 0, and ``offset``
(the newest time heard when it joined) turns it into the world's. If the broker goes away, no
peer's time can be heard, so simulated time stands still everywhere until it is back: the
forklifts stand (nothing moves in a world that cannot be shared). paho's network loop runs in its
own thread; every message is handled in the control loop's thread (``poll``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import secrets
import ssl
import threading
import time
from collections import deque

import paho.mqtt.client as mqtt

from robot.runtime.config import WorldConfig
from robot.runtime.pacing import StepBound
from robot.sim.bodies import Body, from_message, to_message
from robot.vda5050.protocol import parse_url

log = logging.getLogger("forklift.world")
HISTORY = 400  # bodies kept per peer (20 s at 20 Hz: far more than any bound needs)
REPUBLISH_S = 0.5  # wall seconds between repeats of this forklift's body while it waits


class WorldLink:
    def __init__(self, cfg: WorldConfig, period_s: float) -> None:
        self.cfg = cfg
        self.lag_s = cfg.lag_periods * period_s
        self.bound = StepBound(self.lag_s + period_s, tuple(p for p in cfg.peers if p != cfg.serial))
        self.received: list[Body] = []  # bodies taken in by the last ``poll`` (for the contact judge)
        self.offset = 0.0
        self.bodies: dict[str, deque[Body]] = {}
        self.presence: dict[str, str] = {}
        self.own_last: Body | None = None  # this serial's body as the world held it at join
        self.warnings: list[str] = []
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self._wake = threading.Event()
        self.connected = threading.Event()
        self.subscribed = threading.Event()
        self._joined = False
        self._session = secrets.token_hex(4)
        self._left_sessions: set[str] = set()
        self._started = time.monotonic()
        self._last: dict | None = None  # the last body published
        self._last_pub = 0.0
        url = parse_url(cfg.mqtt_url)
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                                  client_id=f"{cfg.root}-{cfg.world}-{cfg.serial}", clean_session=True)
        if url["username"]:
            self.client.username_pw_set(url["username"], url["password"])
        if url["tls"]:
            self.client.tls_set(ca_certs=cfg.tls_ca_file or None,
                                cert_reqs=ssl.CERT_NONE if cfg.tls_insecure else ssl.CERT_REQUIRED)
            self.client.tls_insecure_set(cfg.tls_insecure)
        self._url = url
        self.client.reconnect_delay_set(min_delay=0.1, max_delay=1.0)
        self.client.will_set(cfg.topic(cfg.serial, "presence"), self._presence("crashed"), qos=1, retain=True)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = lambda *a: self.connected.clear()
        self.client.on_subscribe = lambda *a: self.subscribed.set()
        self.client.on_message = self._on_message

    def _presence(self, state: str) -> str:
        # the session tells a last will that comes after a clean ``left`` (amqtt sometimes sends it
        # although the client said DISCONNECT) from a real crash of a later process
        return json.dumps({"serial": self.cfg.serial, "state": state, "session": self._session})

    # --- connection (paho's thread) -----------------------------------------------------------
    def start(self) -> None:
        self.client.connect_async(self._url["host"], self._url["port"], keepalive=5)
        self.client.loop_start()

    def _on_connect(self, client, userdata, flags, reason, props) -> None:
        if reason.is_failure:
            log.warning("world broker refused %s: %s", self.cfg.serial, reason)
            return
        client.subscribe([(self.cfg.topic("+", "truth"), 0), (self.cfg.topic("+", "presence"), 1)])
        me = self.cfg.serial
        client.publish(self.cfg.topic(me, "presence"), self._presence("alive"), qos=1, retain=True)
        if self._last is not None:  # a restarted broker has lost the retained body
            client.publish(self.cfg.topic(self.cfg.serial, "truth"), json.dumps(self._last), retain=True)
        self.connected.set()

    def _on_message(self, client, userdata, msg) -> None:
        self._inbox.put((msg.topic, bytes(msg.payload)))
        self._wake.set()

    # --- the control loop's side -------------------------------------------------------------
    def join(self, timeout_s: float = 3.0) -> Body | None:
        """Wait (at most ``timeout_s``) for the broker's retained bodies; set the world time offset
        to the newest of them; return this serial's own last body if the world still holds it."""
        if self.subscribed.wait(timeout_s):
            time.sleep(0.3)  # retained messages follow the subscription's acknowledgement
        else:
            where = self.cfg.mqtt_url.split("@")[-1]
            self.warnings.append(f"no world broker at {where} within {timeout_s:g} s")
        self.poll()
        times = [h[-1].t for h in self.bodies.values() if h]
        if self.own_last is not None:
            times.append(self.own_last.t)
        self.offset = max(times, default=0.0)
        self._joined = True
        return self.own_last

    def poll(self) -> list[Body]:
        """Take in what arrived: bodies, presence; returns the other forklifts' new bodies."""
        self.received = []
        while True:
            try:
                topic, payload = self._inbox.get_nowait()
            except queue.Empty:
                break
            parts = topic.split("/")
            if len(parts) != 4 or parts[0] != self.cfg.root or parts[1] != self.cfg.world or not payload:
                continue  # a retained message being cleared (or not of this world)
            serial, kind = parts[-2], parts[-1]
            try:
                msg = json.loads(payload)
                if kind == "truth":
                    self._take_body(serial, from_message(msg))
                elif kind == "presence":
                    self._take_presence(serial, str(msg.get("state", "")), str(msg.get("session", "")))
            except (ValueError, AttributeError) as exc:
                log.warning("world message on %s refused: %s", topic, exc)
        if self.cfg.join_timeout_s and time.monotonic() - self._started > self.cfg.join_timeout_s:
            for serial, t in self.bound.peers.items():
                if t is None:
                    self.bound.gone(serial)
                    self.warnings.append(f"forklift {serial} never joined the world; not waited for")
        return self.received

    def _take_body(self, serial: str, body: Body) -> None:
        if serial == self.cfg.serial:
            if not self._joined:
                self.own_last = body
            return
        if self.presence.get(serial) == "left":
            return
        hist = self.bodies.setdefault(serial, deque(maxlen=HISTORY))
        if hist and body.t < hist[-1].t - StepBound.EPS:
            hist.clear()  # the peer started again earlier in world time (a new world on the broker)
        hist.append(body)
        self.received.append(body)
        if self.presence.get(serial) != "crashed":
            self.bound.heard(serial, body.t)

    def _take_presence(self, serial: str, state: str, session: str) -> None:
        if serial == self.cfg.serial:
            return
        if state == "left":
            self._left_sessions.add(session)
        elif state == "crashed" and session in self._left_sessions:
            return  # that process stopped cleanly: its will is no news
        self.presence[serial] = state
        if state in ("crashed", "left"):
            self.bound.gone(serial)
        if state == "left":
            self.bodies.pop(serial, None)
        if state == "alive" and self.bodies.get(serial):
            self.bound.heard(serial, self.bodies[serial][-1].t)

    def still_bodies(self) -> list[Body]:
        """The last bodies of forklifts whose process died: they stand where they stopped."""
        return [h[-1] for s, h in self.bodies.items() if h and self.presence.get(s) == "crashed"]

    def may_advance(self, now: float, dt: float) -> bool:
        return self.bound.may_advance(now + self.offset, dt)

    def waiting_for(self, now: float, dt: float) -> list[str]:
        return self.bound.waiting_for(now + self.offset, dt)

    def bodies_at(self, now: float) -> list[Body]:
        """Every other forklift as the sensors see it at ``now`` (own clock): its body of world time
        ``now + offset - lag_s``, exactly that instant once ``may_advance`` allowed the step (else
        its newest not later than that, or its oldest known)."""
        t = now + self.offset - self.lag_s + StepBound.EPS
        out = []
        for hist in self.bodies.values():
            if not hist:
                continue
            pick = hist[0]
            for body in reversed(hist):
                if body.t <= t:
                    pick = body
                    break
            out.append(pick)
        return out

    def world_time(self, now: float) -> float:
        return now + self.offset

    def publish(self, body: Body) -> None:
        """This forklift's body (its ``t`` a world time), retained."""
        self._last = to_message(body)
        self._send()

    def _send(self) -> None:
        if self._last is None:
            return
        self._last_pub = time.monotonic()
        self.client.publish(self.cfg.topic(self.cfg.serial, "truth"), json.dumps(self._last), qos=0,
                            retain=True)

    def wait(self, timeout_s: float) -> None:
        """Sleep until a message arrives (or ``timeout_s``); repeat this forklift's body now and
        then meanwhile (a peer that joined or reconnected needs it to move on)."""
        if time.monotonic() - self._last_pub > REPUBLISH_S:
            self._send()
        self._wake.wait(timeout_s)
        self._wake.clear()

    def close(self, clean: bool = True, timeout_s: float = 2.0) -> None:
        """Clean: ``left`` and the retained body cleared (it leaves the others' worlds). Otherwise
        ``crashed``: the body stays where it stopped."""
        with contextlib.suppress(Exception):
            if self.connected.is_set():
                state = "left" if clean else "crashed"
                topic = self.cfg.topic(self.cfg.serial, "presence")
                sent = [self.client.publish(topic, self._presence(state), qos=1, retain=True)]
                if clean:
                    sent.append(self.client.publish(self.cfg.topic(self.cfg.serial, "truth"), b"", qos=1,
                                                    retain=True))
                for info in sent:
                    info.wait_for_publish(timeout=timeout_s)
        with contextlib.suppress(Exception):
            # DISCONNECT must reach the broker before the socket closes, or it sends the last will
            gone = threading.Event()
            self.client.on_disconnect = lambda *a: gone.set()
            self.client.disconnect()
            gone.wait(timeout_s)
            self.client.loop_stop()
