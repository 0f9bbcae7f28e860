"""Sign-in for the 3-D view: one-time, short-lived tickets the console hands out.

The viser page has no login of its own and must never see a bearer token. A signed-in console
user asks ``POST /api/view3d/link``; the server keeps a random ticket in memory, bound to that
user's principal, and answers with a link to the viser port whose WebSocket URL carries the ticket
(``?websocket=ws://HOST:VPORT/ticket/<ticket>``: viser's page connects to the URL given there).
The 3-D view redeems the ticket once, when that browser connects: the ticket is gone afterwards
(a reconnecting page is a new, view-only client) and unused tickets expire after ``TICKET_TTL_S``.
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import quote

from server.auth import Principal

TICKET_TTL_S = 60.0
MAX_OUTSTANDING = 256  # unredeemed tickets kept; the oldest go first (a flood cannot grow memory)
PATH_PREFIX = "/ticket/"


def _key(ticket: str) -> str:
    return hashlib.sha256(ticket.encode()).hexdigest()


class TicketBook:
    """Tickets in memory (a restart voids them all), each redeemable once within ``ttl_s``."""

    def __init__(self, ttl_s: float = TICKET_TTL_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._tickets: dict[str, tuple[float, Principal]] = {}  # sha256(ticket) -> (expiry, who)

    def issue(self, who: Principal) -> str:
        ticket = secrets.token_urlsafe(32)
        now = self._clock()
        with self._lock:
            self._purge(now)
            while len(self._tickets) >= MAX_OUTSTANDING:
                self._tickets.pop(next(iter(self._tickets)))
            self._tickets[_key(ticket)] = (now + self.ttl_s, who)
        return ticket

    def redeem(self, ticket: str) -> Principal | None:
        """The ticket's principal, once; None if it is unknown, spent or expired."""
        if not ticket:
            return None
        with self._lock:
            hit = self._tickets.pop(_key(ticket), None)
        if hit is None or self._clock() > hit[0]:
            return None
        return hit[1]

    def _purge(self, now: float) -> None:
        for k in [k for k, (exp, _) in self._tickets.items() if exp < now]:
            del self._tickets[k]


def ticket_from_path(path: str | None) -> str:
    """The ticket in a WebSocket request path ``/ticket/<ticket>`` ('' when there is none)."""
    if not path:
        return ""
    path = path.partition("?")[0]
    if not path.startswith(PATH_PREFIX):
        return ""
    return path[len(PATH_PREFIX) :].strip("/")


def link_url(scheme: str, host: str, port: int, ticket: str) -> str:
    """The page URL that makes viser's client connect with ``ticket`` in its WebSocket path."""
    ws = "wss" if scheme == "https" else "ws"
    hostport = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    socket_url = f"{ws}://{hostport}{PATH_PREFIX}{ticket}"
    return f"{scheme}://{hostport}/?websocket={quote(socket_url, safe='')}"


def client_request_path(server: Any, client_id: int) -> str | None:
    """The path the client's WebSocket asked for.

    viser 1.x offers no public accessor for it; its websocket server keeps the live
    ``websockets`` connection per client id. If that ever changes this returns None and the client
    is simply view-only (fails closed); tests/test_viser_view.py signs in through it.
    """
    ws_server = getattr(server, "_websock_server", None)
    conn = getattr(ws_server, "_live_connections", {}).get(client_id)
    request = getattr(conn, "request", None)
    return getattr(request, "path", None)
