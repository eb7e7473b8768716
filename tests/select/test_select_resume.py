"""A killed ``select`` run keeps its finished results and the re-run completes them, without duplicates."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import write_model

N_MODELS = 30


def _pool(tmp_path: Path, n_models: int = N_MODELS) -> Path:
    pool = tmp_path / "pool"
    for s in range(n_models):
        write_model(pool / "g", f"m{s:02d}", s, safe=s % 3 == 0)
    return pool


def _rows(store: Path) -> int:
    if not store.exists():
        return 0
    try:
        with sqlite3.connect(store, timeout=5) as conn:
            return conn.execute("SELECT COUNT(*) FROM results").fetchone()[0]
    except sqlite3.OperationalError:  # the table is being created
        return 0


def _start(pool: Path, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "colonverify",
        "select",
        str(pool),
        "--workers",
        "1",
        "--method",
        "milp",
        *extra,
    ]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def _kill_after_first_rows(proc: subprocess.Popen, store: Path, sig: int) -> int:
    deadline = time.monotonic() + 60
    while _rows(store) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(sig)
    proc.wait(timeout=30)
    return _rows(store)


def test_kill_then_resume(tmp_path: Path) -> None:
    pool = _pool(tmp_path)
    store = pool / ".colonverify" / "results.sqlite"
    kept = _kill_after_first_rows(_start(pool), store, signal.SIGKILL)
    total = N_MODELS * 4
    assert 3 <= kept < total, "the first run was not interrupted mid-way"
    proc = _start(pool, "--json")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["run"]["reused"] == kept and doc["run"]["verified"] == total - kept
    assert sum(len(m["results"]) for m in doc["models"]) == total
    assert all(r["status"] in ("sat", "unsat") for m in doc["models"] for r in m["results"])
    assert len(doc["selected"]) == 10
    with sqlite3.connect(store) as conn:
        assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == total
        distinct = conn.execute(
            "SELECT COUNT(*) FROM (SELECT DISTINCT model_sha256, property_fingerprint FROM results)"
        ).fetchone()[0]
        assert distinct == total


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "kill"])
def test_interrupt_prints_kept_count_and_exits_130(tmp_path: Path, sig: int) -> None:
    pool = _pool(tmp_path, n_models=4 * N_MODELS)  # long enough that the signal lands mid-run
    store = pool / ".colonverify" / "results.sqlite"
    proc = _start(pool)
    kept = _kill_after_first_rows(proc, store, sig)
    assert proc.returncode == 130
    assert f"interrupted: {kept} results kept; re-run to resume" in proc.stderr.read()
