"""The station's SQLite file: opened in WAL mode, schema brought up to date from ``migrations/``.

Each ``migrations/NNNN_name.sql`` file is one sqlite-utils migration (applied once, inside a
transaction, recorded in ``_sqlite_migrations``). The server's threads (request handlers, the
mission loop, the run recorder) share one connection behind a lock: SQLite serialises writers
anyway, and every write commits at once so a crash loses at most the sample being written.
"""

from __future__ import annotations

import datetime as _dt
import json
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import sqlite_utils
from sqlite_utils.migrations import Migrations

from server.settings import REPO_ROOT

MIGRATIONS_DIR = REPO_ROOT / "migrations"
MIGRATION_SET = "forklift-station"


def utcnow() -> str:
    """ISO-8601 UTC timestamp with milliseconds, the one time format in the database."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _split_sql(text: str) -> list[str]:
    """Statements of a migration file (comments dropped; statements end with ';' at line end)."""
    lines = [ln.split("--", 1)[0].rstrip() for ln in text.splitlines()]
    body = "\n".join(lines)
    return [s.strip() for s in body.split(";\n") if s.strip().rstrip(";").strip()]


def build_migrations(directory: Path = MIGRATIONS_DIR) -> Migrations:
    """One sqlite-utils migration per ``*.sql`` file, in file-name order."""
    if not directory.is_dir():
        raise ValueError(f"migrations directory {directory} does not exist")
    migrations = Migrations(MIGRATION_SET)
    for path in sorted(directory.glob("*.sql")):
        statements = _split_sql(path.read_text())

        def apply(db: sqlite_utils.Database, statements: list[str] = statements) -> None:
            for stmt in statements:
                db.execute(stmt.rstrip(";"))

        apply.__name__ = path.stem
        migrations(name=path.stem)(apply)
    return migrations


class Store:
    """The opened database plus a lock; small helpers that the feature modules build on."""

    def __init__(self, path: Path | str, migrations_dir: Path = MIGRATIONS_DIR) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(str(self.path), check_same_thread=False, timeout=10.0)
        self.db = sqlite_utils.Database(conn)
        self.db.enable_wal()
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self.lock = threading.RLock()
        with self.lock:
            build_migrations(migrations_dir).apply(self.db)

    # --- primitives -------------------------------------------------------------------
    @contextmanager
    def tx(self) -> Iterator[sqlite_utils.Database]:
        """All writes inside are one transaction (all or nothing)."""
        with self.lock, self.db.atomic():
            yield self.db

    def insert(self, table: str, row: dict[str, Any]) -> int:
        with self.lock:
            return int(self.db[table].insert(row).last_pk)

    def update(self, table: str, pk: int, changes: dict[str, Any]) -> None:
        with self.lock:
            self.db[table].update(pk, changes)

    def get(self, table: str, pk: int) -> dict[str, Any] | None:
        with self.lock:
            rows = list(self.db.query(f"select * from [{table}] where id = ?", [pk]))
        return rows[0] if rows else None

    def query(self, sql: str, params: list[Any] | tuple[Any, ...] = ()) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.db.query(sql, list(params)))

    def kv_get(self, key: str, default: str | None = None) -> str | None:
        rows = self.query("select value from kv where key = ?", [key])
        return rows[0]["value"] if rows else default

    def kv_set(self, key: str, value: str) -> None:
        with self.lock:
            self.db["kv"].upsert({"key": key, "value": value}, pk="key")

    def audit(self, who: str, role: str, action: str, target: str = "", detail: Any = None) -> None:
        """Record who changed what (every mutating endpoint calls this)."""
        self.insert(
            "audit",
            {
                "at": utcnow(),
                "who": who,
                "role": role,
                "action": action,
                "target": target,
                "detail_json": json.dumps(detail or {}),
            },
        )

    def applied_migrations(self) -> list[str]:
        return [m.name for m in build_migrations().applied(self.db)]

    def close(self) -> None:
        with self.lock:
            self.db.conn.close()
