"""Bearer tokens with roles (viewer < operator < admin), stored only as SHA-256 hashes.

Tokens are 32 random bytes, so a plain SHA-256 is enough to keep a stolen database from
yielding usable tokens (no password stretching needed). The first admin token comes from
``FORKLIFT_ADMIN_TOKEN`` or is generated once, printed, and never shown again.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from dataclasses import dataclass

from server.db import Store, utcnow

ROLES = ("viewer", "operator", "admin")
_RANK = {r: i for i, r in enumerate(ROLES)}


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

        A configured ``FORKLIFT_ADMIN_TOKEN`` is added (once) if its hash is not stored yet. Without
        one, a token is generated only when no admin token exists at all.
        """
        if configured:
            if self.authenticate(configured) is None:
                self.create("admin (FORKLIFT_ADMIN_TOKEN)", "admin", "bootstrap", token=configured)
            return None
        if self.active_admins() == 0:
            _, token = self.create("admin (generated)", "admin", "bootstrap")
            return token
        return None
