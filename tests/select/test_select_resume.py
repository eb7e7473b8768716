"""A killed or interrupted ``select`` run keeps its finished results and the re-run completes them.

The signal must land while work is still pending, whatever the machine's load: the pool is a few tiny
models plus ``zz_hard.onnx`` (sorted last, so one worker takes it last), a 16-1024-1024-5 random network
whose MILP runs into the 600 s timeout. The test waits until every tiny model's results are in the store
(a deterministic state: the tiny results kept, the hard model still running) and only then signals.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from nets import random_network
from pools import write_model

from colonverify.loaders.onnx import save_onnx

N_EASY = 4
"""Tiny models verified before the hard one: their 4 x N_EASY results are what an interrupt keeps."""
KEPT = 4 * N_EASY
HARD = [16, 1024, 1024, 5]
"""Random and this wide, LP tightening alone outlasts any wait of the test (minutes per property)."""


def _pool(tmp_path: Path) -> Path:
    pool = tmp_path / "pool"
    for s in range(N_EASY):
        write_model(pool / "g", f"m{s:02d}", s, safe=s % 2 == 0)
    save_onnx(random_network(np.random.default_rng(0), HARD), pool / "g" / "zz_hard.onnx")
    return pool


def _rows(store: Path) -> int:
    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5) as conn:
            return conn.execute("SELECT COUNT(*) FROM results").fetchone()[0]
    except sqlite3.Error:  # not created yet
        return 0


def _start(pool: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "colonverify", "select", str(pool), "--workers", "1", "--method", "milp"]
    return subprocess.Popen(
        [*cmd, "--timeout", "600", "--no-progress", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def _signal_while_hard_model_runs(proc: subprocess.Popen, store: Path, sig: int) -> tuple[int, str]:
    """Wait until the tiny models' results are stored while the run goes on, signal; (exit code, stderr)."""
    try:
        deadline = time.monotonic() + 120
        while _rows(store) < KEPT and proc.poll() is None:
            assert time.monotonic() < deadline, "timed out waiting for the tiny models' results"
            time.sleep(0.02)
        assert proc.poll() is None, f"the run ended before the signal: {proc.communicate()[1]}"
        assert _rows(store) == KEPT  # the hard model's answers cannot be in yet: the signal lands mid-run
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


@pytest.mark.slow
def test_kill_then_resume(tmp_path: Path) -> None:
    pool = _pool(tmp_path)
    store = pool / ".colonverify" / "results.sqlite"
    code, _ = _signal_while_hard_model_runs(_start(pool), store, signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert _rows(store) == KEPT
    write_model(pool / "g", "zz_hard", 99)  # now a tiny model too: the re-run can finish
    proc = _start(pool, "--json")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    doc = json.loads(out)
    total = 4 * (N_EASY + 1)
    assert doc["run"]["reused"] == KEPT and doc["run"]["verified"] == total - KEPT
    assert sum(len(m["results"]) for m in doc["models"]) == total
    assert all(r["status"] in ("sat", "unsat") for m in doc["models"] for r in m["results"])
    assert len(doc["selected"]) == N_EASY // 2
    with sqlite3.connect(store) as conn:
        assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == total
        distinct = conn.execute(
            "SELECT COUNT(*) FROM (SELECT DISTINCT model_sha256, property_fingerprint FROM results)"
        ).fetchone()[0]
        assert distinct == total


@pytest.mark.parametrize(
    "sig",
    [
        pytest.param(signal.SIGINT, id="ctrl-c"),
        pytest.param(signal.SIGTERM, id="kill", marks=pytest.mark.slow),
    ],
)
def test_interrupt_prints_kept_count_and_exits_130(tmp_path: Path, sig: int) -> None:
    pool = _pool(tmp_path)
    store = pool / ".colonverify" / "results.sqlite"
    code, err = _signal_while_hard_model_runs(_start(pool), store, sig)
    assert code == 130, err
    assert "Traceback" not in err
    assert f"interrupted: {KEPT} results kept; re-run to resume" in err
    assert _rows(store) == KEPT
