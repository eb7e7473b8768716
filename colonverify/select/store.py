"""The persistent results store: one SQLite row per verified (model, property, engine, options).

The key is ``(model_sha256, property_fingerprint, engine, engine_version, options_json)``: the hash of the
bytes the worker actually verified (so editing or retraining a model invalidates its rows, and a file that
changed under a running ``select`` files its verdict under its new hash), the property's content hash
(its name and file path do not matter), the requested method (``auto``, ``milp``, ...), the package version,
and the options that change an answer other than the timeout (tolerance, seed, count, split budget,
exact margin), as sorted JSON.

The timeout is kept out of the key and stored in its own column. Reuse rule (``Store.lookup``):

- a decided row (``sat`` / ``unsat``) is reused whatever the new timeout;
- an undecided row (``timeout`` / ``unknown``) is reused only if it was computed with a timeout at least as
  large as the new one; a larger timeout re-runs it and replaces the row;
- load errors are never stored (a re-run retries them; they cost milliseconds).

Durability: WAL journal mode and one transaction per finished result, so a killed run (Ctrl-C, ``kill``,
``kill -9``) keeps every result it finished, and ``INSERT OR REPLACE`` on the primary key means a re-run
never creates duplicates. Only the driver process writes; several drivers on the same file are serialised
by SQLite's locking (``busy_timeout``).
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError

SCHEMA_VERSION = 1
DECIDED = ("sat", "unsat")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS results (
    model_sha256 TEXT NOT NULL,
    property_fingerprint TEXT NOT NULL,
    engine TEXT NOT NULL,
    engine_version TEXT NOT NULL,
    options_json TEXT NOT NULL,
    timeout REAL NOT NULL,
    status TEXT NOT NULL,
    verdict_json TEXT NOT NULL,
    margin REAL,
    violation_rate REAL,
    time_s REAL NOT NULL,
    model_path TEXT,
    property_name TEXT,
    created_at REAL NOT NULL,
    PRIMARY KEY (model_sha256, property_fingerprint, engine, engine_version, options_json)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


@dataclass(frozen=True)
class StoreKey:
    """Everything that identifies one stored verdict, except the timeout."""

    model_sha256: str
    property_fingerprint: str
    engine: str
    engine_version: str
    options_json: str


def options_key(options: dict[str, Any]) -> str:
    """Canonical JSON of the answer-changing options (the timeout is removed: see the reuse rule)."""
    return json.dumps({k: v for k, v in options.items() if k not in ("timeout", "method")}, sort_keys=True)


def engine_version(method: str) -> str:
    """``colonverify <version> <method>``: a new release invalidates every stored verdict."""
    from colonverify import __version__

    return f"colonverify {__version__} {method}"


class Store:
    """An open results database (use as a context manager, or call ``close``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.conn = sqlite3.connect(str(self.path), timeout=60.0, isolation_level=None)
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable against process kills
            self.conn.execute("PRAGMA busy_timeout=60000")
            self.conn.executescript(_SCHEMA)
            self.conn.execute(
                "INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
            )
        except (OSError, sqlite3.Error) as exc:
            raise UsageError(
                f"{self.path}: cannot open the results store ({exc}); pass --store PATH"
            ) from None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection (finished results are already committed)."""
        self.conn.close()

    def lookup(self, key: StoreKey, timeout: float) -> dict[str, Any] | None:
        """The stored verdict JSON for ``key`` if it may be reused at ``timeout`` (module docstring)."""
        row = self.conn.execute(
            "SELECT status, timeout, verdict_json FROM results WHERE model_sha256=?"
            " AND property_fingerprint=?"
            " AND engine=? AND engine_version=? AND options_json=?",
            (key.model_sha256, key.property_fingerprint, key.engine, key.engine_version, key.options_json),
        ).fetchone()
        if row is None:
            return None
        status, stored_timeout, verdict = row
        if status not in DECIDED and stored_timeout < timeout:
            return None
        return json.loads(verdict)

    def put(
        self,
        key: StoreKey,
        timeout: float,
        verdict: dict[str, Any],
        model_path: str = "",
        property_name: str = "",
    ) -> None:
        """Insert or replace one verdict, in its own transaction (errors are not stored)."""
        if verdict["status"] == "error":
            return
        rate = (verdict.get("violation_rate") or {}).get("unsafe")
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            self.conn.execute(
                "INSERT OR REPLACE INTO results VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    key.model_sha256,
                    key.property_fingerprint,
                    key.engine,
                    key.engine_version,
                    key.options_json,
                    float(timeout),
                    verdict["status"],
                    json.dumps(verdict),
                    verdict.get("margin"),
                    rate,
                    float(verdict.get("time_s") or 0.0),
                    model_path,
                    property_name,
                    time.time(),
                ),
            )

    def count(self) -> int:
        """Number of stored rows."""
        return int(self.conn.execute("SELECT COUNT(*) FROM results").fetchone()[0])


def default_store_path(pool: Path) -> Path:
    """``POOL/.colonverify/results.sqlite`` (the folder of a single-model pool)."""
    root = pool if pool.is_dir() else pool.parent
    return root / ".colonverify" / "results.sqlite"
