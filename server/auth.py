"""Bearer tokens with roles (viewer < operator < admin), stored only as SHA-256 hashes.

Tokens are 32 random bytes, so a plain SHA-256 is enough to keep a stolen database from
yielding usable tokens (no password stretching needed). The first admin token comes from
``FORKLIFT_ADMIN_TOKEN`` or is generated once, printed, and never shown again.
"""

from __future__ import annotations

import hashlib
import logging
import re
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass

from server.db import Store, utcnow

ROLES = ("viewer", "operator", "admin")
_RANK = {r: i for i, r in enumerate(ROLES)}
log = logging.getLogger("forklift.auth")


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's id, name and role."""

    token_id: int
    name: str
    role: str

    def has(self, role: str) -> bool:
        return _RANK[self.role] >= _RANK[role]


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return "fk_" + secrets.token_urlsafe(32)


# ``token=...`` in a query string (old WebSocket clients) and ``Bearer ...``: never in a log line
_SECRET = re.compile(r"(?i)((?:[?&]|\b)(?:access_)?token=|\bbearer\s+)[^&\s\"']+")
REDACTED_LOGGERS = ("uvicorn.access", "uvicorn.error")  # a logger's filter sees its own records only


def redact(text: str) -> str:
    return _SECRET.sub(r"\1<redacted>", text)


class RedactTokens(logging.Filter):
    """Rewrites a record's message and arguments with tokens replaced by ``<redacted>`` (uvicorn
    logs the request path with its query string, in the access log and for WebSockets)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


def install_log_redaction() -> None:
    """Add the redacting filter to uvicorn's and the station's loggers (once each)."""
    for name in REDACTED_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())


CACHE_S = 5.0  # how long a successful lookup is remembered (revoking clears the cache at once)


class TokenStore:
    def __init__(self, store: Store) -> None:
        self.store = store
        self._cache: dict[str, tuple[float, Principal]] = {}

    def create(self, name: str, role: str, created_by: str, token: str | None = None) -> tuple[int, str]:
        """A new token (returned once, in clear) with ``role``."""
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        name = name.strip()
        if not name:
            raise ValueError("token name must not be empty")
        token = token or new_token()
        if len(token) < 16:
            raise ValueError("a token must be at least 16 characters long")
        h = hash_token(token)
        if self.store.query("select id from tokens where token_hash = ?", [h]):
            raise ValueError("this token already exists")
        tid = self.store.insert(
            "tokens",
            {
                "name": name,
                "role": role,
                "token_hash": h,
                "created_at": utcnow(),
                "created_by": created_by,
                "revoked_at": None,
            },
        )
        return tid, token

    def authenticate(self, token: str) -> Principal | None:
        """The token's principal, or None if unknown or revoked (cached briefly: every request asks)."""
        if not token:
            return None
        h = hash_token(token)
        hit = self._cache.get(h)
        now = time.monotonic()
        if hit is not None and now - hit[0] < CACHE_S:
            return hit[1]
        rows = self.store.query(
            "select id, name, role from tokens where token_hash = ? and revoked_at is null",
            [h],
        )
        if not rows:
            return None
        r = rows[0]
        who = Principal(int(r["id"]), r["name"], r["role"])
        if len(self._cache) > 1000:
            self._cache.clear()
        self._cache[h] = (now, who)
        return who

    def list(self) -> list[dict]:
        return self.store.query(
            "select id, name, role, created_at, created_by, revoked_at from tokens order by id"
        )

    def revoke(self, token_id: int) -> bool:
        rows = self.store.query("select id from tokens where id = ? and revoked_at is null", [token_id])
        if not rows:
            return False
        self.store.update("tokens", token_id, {"revoked_at": utcnow()})
        self._cache.clear()
        return True

    def active_admins(self) -> int:
        return len(self.store.query("select id from tokens where role = 'admin' and revoked_at is null"))

    def bootstrap_admin(self, configured: str = "") -> str | None:
        """Make sure an admin can sign in. Returns a generated token to print, else None.

        A configured ``FORKLIFT_ADMIN_TOKEN`` is added (once) if its hash is not stored yet. A
        configured token that was revoked stays revoked (revoking must not be undone by a restart
        with a stale environment): it is ignored with a warning. A token is generated only when no
        admin token is active at all.
        """
        if configured:
            rows = self.store.query(
                "select id, revoked_at from tokens where token_hash = ?", [hash_token(configured)]
            )
            if not rows:
                self.create("admin (FORKLIFT_ADMIN_TOKEN)", "admin", "bootstrap", token=configured)
                return None
            if rows[0]["revoked_at"] is None:
                return None
            log.warning(
                "FORKLIFT_ADMIN_TOKEN is token %s, revoked at %s: ignored (remove it from the settings)",
                rows[0]["id"],
                rows[0]["revoked_at"],
            )
        if self.active_admins() == 0:
            _, token = self.create("admin (generated)", "admin", "bootstrap")
            return token
        return None


class AuthFailures:
    """Failed authentications per client address, to slow down token guessing and to audit it.

    After ``limit`` unknown or revoked tokens from one address within ``window_s``, that address is
    refused (429, ``Retry-After``) for ``block_s``. A valid token is never refused: guessing a
    256-bit token is hopeless anyway, and an e-stop from a shared address must always get through.
    Failures go to the audit table, but at most ``limit`` rows per address per window plus one
    ``auth_blocked`` row per block, and at most ``audit_cap`` rows per window overall, so a flood
    of bad tokens cannot flood the table. Memory is bounded the same way (``max_clients``).
    Thread-safe (requests run on a thread pool as well as on the event loop).
    """

    def __init__(
        self,
        store: Store,
        limit: int = 10,
        window_s: float = 60.0,
        block_s: float = 60.0,
        audit_cap: int = 100,
        max_clients: int = 10000,
        clock=time.monotonic,
    ) -> None:
        self.store = store
        self.limit, self.window_s, self.block_s = limit, window_s, block_s
        self.audit_cap, self.max_clients = audit_cap, max_clients
        self._clock = clock
        self._lock = threading.Lock()
        self._fails: dict[str, deque[float]] = {}
        self._blocked: dict[str, float] = {}  # address -> monotonic time the block ends
        self._audited: deque[float] = deque()  # times of the audit rows written lately

    def retry_after(self, client: str) -> float | None:
        """Seconds until ``client`` may try again, or None if it is not blocked."""
        with self._lock:
            until = self._blocked.get(client)
            if until is None:
                return None
            left = until - self._clock()
            if left <= 0:
                del self._blocked[client]
                return None
            return left

    def failed(self, client: str, where: str, reason: str) -> None:
        """Count one failed authentication of ``client`` at ``where`` (a path), audit it if allowed."""
        now = self._clock()
        rows: list[tuple[str, dict]] = []
        with self._lock:
            if client not in self._fails and len(self._fails) >= self.max_clients:
                self._forget_old(now)
            fails = self._fails.setdefault(client, deque())
            while fails and now - fails[0] > self.window_s:
                fails.popleft()
            fails.append(now)
            detail = {"client": client, "path": where, "reason": reason, "failures": len(fails)}
            if len(fails) <= self.limit:
                rows.append(("auth_failed", detail))
            if len(fails) >= self.limit and client not in self._blocked:
                self._blocked[client] = now + self.block_s
                rows.append(("auth_blocked", {**detail, "blocked_s": self.block_s}))
            while self._audited and now - self._audited[0] > self.window_s:
                self._audited.popleft()
            rows = rows[: max(0, self.audit_cap - len(self._audited))]
            self._audited.extend(now for _ in rows)
        for action, d in rows:
            self.store.audit("?", "", action, where, d)

    def _forget_old(self, now: float) -> None:
        """Drop addresses without recent failures; if all are recent, the oldest half (bounded memory)."""
        for c in [c for c, f in self._fails.items() if not f or now - f[-1] > self.window_s]:
            del self._fails[c]
        if len(self._fails) >= self.max_clients:
            for c in sorted(self._fails, key=lambda c: self._fails[c][-1])[: len(self._fails) // 2]:
                del self._fails[c]
        for c in [c for c, t in self._blocked.items() if t <= now]:
            del self._blocked[c]
