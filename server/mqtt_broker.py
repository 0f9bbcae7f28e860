"""The embedded MQTT broker (amqtt) that ``forklift serve`` starts when no external one is set.

It runs in a thread of the server process with its own asyncio loop, bound to loopback only, so
the robot process (and a master control on the same machine) reach it at
``mqtt://127.0.0.1:<mqtt_port>``. For deployment point everything at a real broker instead
(Mosquitto: ``FORKLIFT_MQTT_URL``). Starting takes a few tens of milliseconds (``start_in_background``
overlaps it with the server's start); a port already in use is reported as ``BrokerPortBusy``
(the caller decides: the server then runs without VDA 5050 and says how to fix it).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import socket
import threading
from typing import Any

log = logging.getLogger("forklift.mqtt")


class BrokerPortBusy(RuntimeError):
    """The port is taken (another broker, or another station)."""


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # as the listener will (asyncio sets it): connections of an earlier run in TIME_WAIT
        # do not count, a live listener does
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return False
            raise
    return True


class EmbeddedBroker:
    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.host, self.port = host, port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._broker: Any = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    def start(self, timeout_s: float = 10.0) -> None:
        if not port_free(self.host, self.port):
            raise BrokerPortBusy(f"port {self.port} on {self.host} is already in use")
        from amqtt.broker import Broker

        config = {
            "listeners": {"default": {"type": "tcp", "bind": f"{self.host}:{self.port}"}},
            "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
        }
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            self._loop = loop
            try:
                self._broker = Broker(config, loop=loop)
                loop.run_until_complete(self._broker.start())
            except BaseException as exc:  # reported to start()'s caller
                failure.append(exc)
                ready.set()
                return
            ready.set()
            loop.run_forever()
            loop.close()

        self._thread = threading.Thread(target=run, name="mqtt-broker", daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            raise RuntimeError(f"the embedded MQTT broker did not start within {timeout_s} s")
        if failure:
            raise BrokerPortBusy(f"the embedded MQTT broker could not start on {self.host}:{self.port}: "
                                 f"{failure[0]}") from failure[0]
        log.info("embedded MQTT broker on %s", self.url)

    def start_in_background(self) -> None:
        """Check the port now, start the broker in a thread: amqtt's import and start (tens of ms
        to half a second on a loaded host) then overlap the server's own start. The robot's MQTT
        client retries until the broker listens. ``BrokerPortBusy`` at once for a taken port."""
        if not port_free(self.host, self.port):
            raise BrokerPortBusy(f"port {self.port} on {self.host} is already in use")

        def run() -> None:
            try:
                self.start()
            except Exception as exc:  # the port was taken in between, or amqtt failed
                log.error("embedded MQTT broker failed: %s; VDA 5050 is unreachable", exc)

        threading.Thread(target=run, name="mqtt-broker-start", daemon=True).start()

    def stop(self, timeout_s: float = 5.0) -> None:
        loop, broker = self._loop, self._broker
        if loop is None or broker is None or not loop.is_running():
            return
        fut = asyncio.run_coroutine_threadsafe(broker.shutdown(), loop)
        with contextlib.suppress(Exception):
            fut.result(timeout_s)
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._loop = self._broker = None
