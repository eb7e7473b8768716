"""The persistent results store: one SQLite row per verified (model, property, engine, options).

Key: ``StoreKey``; the timeout has its own column (reuse rule: ``Store.lookup``) and errors are never
stored. Violation rates live in the ``rates`` table (``Store.lookup_rate``). A damaged store, or one of
another schema, is moved aside to ``NAME.corrupt-<timestamp>`` with one warning; a file without the
SQLite header is refused unless it is the pool's own (``owned``). WAL mode and one transaction per result
keep every finished result of a killed run. The user's view: docs/selection.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sqlite3
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.proof.certificate import Certificate, CertificateError
from colonverify.verify.verdict import Status, Verdict
from colonverify.version import __version__

SCHEMA_VERSION = 2
"""2: ``results.certificate`` keeps each holds's checked proof, re-checked whenever the holds is reused."""
DECIDED = (Status.SAT.value, Status.UNSAT.value)
STORED = {s.value for s in Status if s is not Status.ERROR}
"""Statuses a stored verdict may have (errors are never stored)."""
SQLITE_HEADER = b"SQLite format 3\x00"
"""The first 16 bytes of every SQLite 3 database file."""
_CORRUPT = (11, 26)
"""SQLITE_CORRUPT, SQLITE_NOTADB: the file is damaged or is not a database (primary result codes)."""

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
    certificate BLOB,
    PRIMARY KEY (model_sha256, property_fingerprint, engine, engine_version, options_json)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS rates (
    model_sha256 TEXT NOT NULL,
    property_fingerprint TEXT NOT NULL,
    engine_version TEXT NOT NULL,
    options_json TEXT NOT NULL,
    budget REAL NOT NULL,
    complete INTEGER NOT NULL,
    rate_json TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (model_sha256, property_fingerprint, engine_version, options_json)
);
"""


def _columns(conn: sqlite3.Connection, table: str) -> tuple[str, ...]:
    return tuple(row[1] for row in conn.execute(f"PRAGMA table_info({table})"))


with contextlib.closing(sqlite3.connect(":memory:")) as _conn:
    _conn.executescript(_SCHEMA)
    TABLE_COLUMNS = {table: _columns(_conn, table) for table in ("results", "rates")}
"""The columns of ``results`` and ``rates``, in order; a store with other columns has another schema."""


@dataclass(frozen=True)
class StoreKey:
    """Everything that identifies one stored verdict, except the timeout: the SHA-256 of the bytes the
    worker verified, the property's fingerprint, the method, ``engine_version`` and ``options_key``."""

    model_sha256: str
    property_fingerprint: str
    engine: str
    engine_version: str
    options_json: str


def _key(key: StoreKey, engine: bool = True) -> tuple[str, ...]:
    """The key columns of a row of ``results``, or (without the engine) of ``rates``."""
    tail = (key.engine_version, key.options_json)
    return (key.model_sha256, key.property_fingerprint, *((key.engine,) if engine else ()), *tail)


def options_key(options: dict[str, Any]) -> str:
    """Canonical JSON of the answer-changing options (the timeout is removed: see the reuse rule)."""
    return json.dumps({k: v for k, v in options.items() if k not in ("timeout", "method")}, sort_keys=True)


RUNTIMES = ("onnxruntime", "torch")
"""The runtimes a verdict is about (ONNX files run on onnxruntime; TorchScript and SB3 files on torch)."""


@lru_cache(maxsize=1)
def runtime_versions() -> str:
    """``onnxruntime 1.x torch 2.y``, read from the installed distributions' metadata (no import)."""
    parts = []
    for name in RUNTIMES:
        try:
            parts.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{name} none")
    return " ".join(parts)


def engine_version(method: str) -> str:
    """``colonverify <version> <method> (<runtimes>)``: a new release, or another onnxruntime or torch (the
    arithmetic a verdict is about, and the replay that checks its translation), invalidates every stored
    verdict."""
    return f"colonverify {__version__} {method} ({runtime_versions()})"


def _is_corruption(exc: sqlite3.Error) -> bool:
    """The error says the file is damaged or no database (not: locked, read-only, missing folder)."""
    code = getattr(exc, "sqlite_errorcode", None)
    if code is not None:
        return code & 0xFF in _CORRUPT
    return type(exc) is sqlite3.DatabaseError


def _looks_like_sqlite(path: Path) -> bool:
    """True if ``path`` is missing, empty or starts with the SQLite header (or cannot be read here)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(SQLITE_HEADER))
    except OSError:  # missing (a new store), or unreadable: opening it says why
        return True
    return head == b"" or head == SQLITE_HEADER


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


class Store:
    """An open results database (a context manager, or call ``close``). ``warn`` receives one-line messages
    (a store rebuilt, unreadable rows, a store that broke during the run; default: ``warnings.warn``).
    ``owned``: the pool's own store, rebuilt even when it is no SQLite file."""

    def __init__(
        self, path: str | Path, warn: Callable[[str], None] | None = None, owned: bool = False
    ) -> None:
        self.path = Path(path)
        self.warn = warn or _warn
        self.broken = False
        """Set when the store failed during the run: nothing more is looked up or written."""
        self._warned: set[str] = set()
        if self.path.is_dir():
            raise UsageError(f"{self.path}: the results store is a directory, expected a file")
        if self.path.exists() and not self.path.is_file():
            raise UsageError(f"{self.path}: the results store is not a regular file")
        if not owned and not _looks_like_sqlite(self.path):
            raise UsageError(f"{self.path}: not an SQLite database, so not a results store (left as it is)")
        problem = self._open()
        if problem is None:
            return
        aside = self._move_aside()
        self.warn(f"{self.path}: {problem}; moved it to {aside.name} and started a fresh store")
        problem = self._open()  # closes the connection when it reports a problem
        if problem is not None:
            raise UsageError(f"{self.path}: cannot start a fresh results store ({problem})")

    def _open(self) -> str | None:
        """Connect and create the tables; returns why the file is unusable (None: ready) or raises."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.conn = sqlite3.connect(str(self.path), timeout=60.0, isolation_level=None)
        except (OSError, sqlite3.Error) as exc:
            raise UsageError(f"{self.path}: cannot open the results store ({exc})") from None
        try:
            self.conn.execute("PRAGMA busy_timeout=60000")
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable against process kills
            check = "; ".join(str(row[0]) for row in self.conn.execute("PRAGMA quick_check").fetchmany(2))
            damaged = f"the results store is damaged (SQLite quick_check: {check})"
            problem = damaged if check != "ok" else self._schema_problem()
            if problem is not None:
                self.conn.close()
                return problem
            self.conn.executescript(_SCHEMA)
            self.conn.execute(
                "INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
            )
        except sqlite3.Error as exc:
            self.conn.close()
            if _is_corruption(exc):
                return f"not a readable results store ({exc})"
            raise UsageError(f"{self.path}: cannot open the results store ({exc})") from None
        return None

    def _schema_problem(self) -> str | None:
        tables = {row[0] for row in self.conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        for table, expected in TABLE_COLUMNS.items():
            columns = _columns(self.conn, table)
            if table in tables and columns != expected:
                return f"the {table} table has another schema (columns {', '.join(columns) or 'none'})"
        if "meta" in tables:
            try:
                row = self.conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            except sqlite3.OperationalError as exc:  # a meta table without those columns
                return f"the meta table has another schema ({exc})"
            if row is not None and str(row[0]) != str(SCHEMA_VERSION):
                return f"schema version {row[0]}, this colonverify reads version {SCHEMA_VERSION}"
        return None

    def _move_aside(self) -> Path:
        """Rename the unusable file (and its WAL/SHM files) to ``NAME.corrupt-<timestamp>``."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        aside = self.path.with_name(f"{self.path.name}.corrupt-{stamp}")
        n = 1
        while aside.exists():
            aside = self.path.with_name(f"{self.path.name}.corrupt-{stamp}-{n}")
            n += 1
        try:
            os.replace(self.path, aside)
            for suffix in ("-wal", "-shm"):
                side = self.path.with_name(self.path.name + suffix)
                if side.exists():
                    os.replace(side, aside.with_name(aside.name + suffix))
        except OSError as exc:
            raise UsageError(
                f"{self.path}: the results store is unreadable and cannot be moved aside "
                f"({exc.strerror or exc}); remove it"
            ) from None
        return aside

    def _warn_once(self, kind: str, message: str) -> None:
        if kind not in self._warned:
            self._warned.add(kind)
            self.warn(message)

    def _fail(self, exc: sqlite3.Error, doing: str) -> None:
        self.broken = True
        self._warn_once(
            "broken",
            f"{self.path}: the results store failed while {doing} ({exc}); results of this run "
            "are not stored from here on",
        )

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection (finished results are already committed)."""
        self.conn.close()

    def _one(self, sql: str, params: tuple) -> tuple | None:
        """The first row of a read, or None: no row, a broken store, or a read that failed (then broken)."""
        if self.broken:
            return None
        try:
            return self.conn.execute(sql, params).fetchone()
        except sqlite3.Error as exc:
            self._fail(exc, "reading")
            return None

    def lookup(self, key: StoreKey, timeout: float) -> Verdict | None:
        """The stored verdict for ``key`` if it may be reused at ``timeout``: a decided one (sat / unsat) at
        any timeout, an undecided one only if it had a timeout at least as large. Invalid JSON is a miss."""
        row = self._one(
            "SELECT status, timeout, verdict_json, certificate FROM results WHERE model_sha256=?"
            " AND property_fingerprint=? AND engine=? AND engine_version=? AND options_json=?",
            _key(key),
        )
        if row is None:
            return None
        status, stored_timeout, verdict_json, certificate = row
        try:
            doc = json.loads(verdict_json)
            valid = isinstance(doc, dict) and doc.get("status") in STORED
            valid = valid and doc["status"] == status and isinstance(stored_timeout, (int, float))
            verdict = Verdict.from_json(doc) if valid else None
        except (TypeError, ValueError, KeyError, AttributeError):
            valid = False
        if not valid:
            self._warn_once(
                "row",
                f"{self.path}: unreadable stored verdicts (invalid JSON) are verified again and replaced",
            )
            return None
        if status not in DECIDED and stored_timeout < timeout:
            return None
        assert verdict is not None
        if verdict.status is Status.UNSAT:
            cert = None
            if verdict.checked is not None and verdict.checked.accepted and isinstance(certificate, bytes):
                with contextlib.suppress(CertificateError):
                    cert = Certificate.from_bytes(certificate)
            if cert is None:
                why = f"{self.path}: a stored holds without its certificate is verified again"
                self._warn_once("unchecked", why)
                return None  # a holds stands only with a checked proof (an edited or foreign row)
            # the caller re-checks it on the model before the holds is reused (``select.run``)
            verdict = dataclasses.replace(verdict, certificate=cert)
        return verdict

    def put(
        self, key: StoreKey, timeout: float, verdict: Verdict, model_path: str = "", property_name: str = ""
    ) -> bool:
        """Insert or replace one verdict, in its own transaction; False when not stored (errors never are)."""
        if verdict.status.value not in STORED or self.broken:
            return False
        doc = verdict.detached().to_json()
        cert = verdict.certificate.to_bytes() if verdict.certificate is not None else None
        return self._write(
            "results",
            (*_key(key), float(timeout), verdict.status.value, json.dumps(doc), doc["margin"],
             None,  # the engine's volume bookkeeping is no measured rate (those: ``rates``)
             float(verdict.time_s), model_path, property_name, time.time(), cert),
        )  # fmt: skip

    def lookup_rate(self, key: StoreKey, budget: float) -> dict[str, Any] | None:
        """The stored violation rate for ``key`` (its ``engine`` unused) if it may be reused at ``budget``: a
        complete one at any budget, one cut short by its budget only at a budget no larger than the one it
        had (the rule of undecided verdicts)."""
        row = self._one(
            "SELECT budget, complete, rate_json FROM rates WHERE model_sha256=?"
            " AND property_fingerprint=? AND engine_version=? AND options_json=?",
            _key(key, engine=False),
        )
        if row is None:
            return None
        stored_budget, complete, rate_json = row
        try:
            rate = json.loads(rate_json)
            valid = isinstance(rate, dict) and {"violated", "holds", "method"} <= rate.keys()
        except (TypeError, ValueError):
            valid = False
        if not valid:
            self._warn_once("rate", f"{self.path}: unreadable stored violation rates are measured again")
            return None
        if not complete and stored_budget < budget:
            return None
        return rate

    def put_rate(self, key: StoreKey, budget: float, rate: dict[str, Any]) -> bool:
        """Insert or replace one violation rate, in its own transaction; False when not stored."""
        row = (*_key(key, engine=False), float(budget), int(bool(rate.get("complete"))), json.dumps(rate))
        return self._write("rates", (*row, time.time()))

    def _write(self, table: str, row: tuple[Any, ...]) -> bool:
        """``INSERT OR REPLACE`` one row in its own transaction; False when not stored (a broken store)."""
        if self.broken:
            return False
        marks = ",".join("?" * len(row))
        try:
            with self.conn:
                self.conn.execute("BEGIN IMMEDIATE")
                self.conn.execute(f"INSERT OR REPLACE INTO {table} VALUES ({marks})", row)
        except sqlite3.Error as exc:
            self._fail(exc, "writing")
            return False
        return True

    def count(self) -> int:
        """Number of stored rows (0 when the store is unreadable)."""
        try:
            return int(self.conn.execute("SELECT COUNT(*) FROM results").fetchone()[0])
        except sqlite3.Error:
            return 0


def default_store_path(pool: Path) -> Path:
    """``POOL/.colonverify/results.sqlite`` (the folder of a single-model pool)."""
    root = pool if pool.is_dir() else pool.parent
    return root / ".colonverify" / "results.sqlite"
