"""``kill -9`` of ``select`` / ``train``: no worker outlives the driver, and a re-run loses nothing finished.

The driver is started with a unique tag in its environment, which every process it starts inherits
(the workers and multiprocessing's resource tracker); after the kill, ``/proc`` must hold no live process
with that tag within a few seconds. Kill points are reached by polling with a deadline, never by sleeping
a fixed time: "start-up" is the moment the driver has its first child (a worker that may not have run its
initializer yet: the case where the worker used to record the reaper as its parent and live on for good),
"mid-run" is after the first results are on disk.
"""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from contract_helpers import (
    children_of,
    cli,
    env_for,
    kill9_and_check_no_orphans,
    start_tagged,
    tagged_pids,
    tiny_model,
    wait_until,
)
from nets import random_network

from colonverify.loaders.onnx import save_onnx

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

N_MODELS = 30
HARD = [16, 1024, 1024, 5]
"""``zz_hard.onnx``, sorted last: a random net this wide takes minutes per property, so the run is
still going at any kill point, however loaded the machine; before the re-run it is replaced by a tiny one."""


def _rows(store: Path) -> int:
    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5) as conn:
            return conn.execute("SELECT COUNT(*) FROM results").fetchone()[0]
    except sqlite3.Error:  # not created yet
        return 0


@pytest.mark.slow  # seconds per case; the fast suite interrupts select in tests/select/test_select_resume.py
@pytest.mark.parametrize("point", ["start-up", "mid-run"])
def test_select_kill9_leaves_no_orphans_and_resumes(tmp_path: Path, point: str) -> None:
    pool = tmp_path / "pool"
    for s in range(N_MODELS):
        tiny_model(pool / "g" / f"m{s:02d}.onnx", s, safe=s % 3 == 0)
    save_onnx(random_network(np.random.default_rng(0), HARD), pool / "g" / "zz_hard.onnx")
    store = pool / ".colonverify" / "results.sqlite"
    args = ["select", str(pool), "--workers", "2", "--method", "milp", "--no-progress"]
    proc, tag = start_tagged(args, tmp_path / "home", tmp_path)
    if point == "start-up":
        wait_until(lambda: children_of(proc.pid) or proc.poll() is not None, 30, "the first worker")
    else:
        wait_until(lambda: _rows(store) >= 3 or proc.poll() is not None, 30, "the first stored results")
    assert proc.poll() is None, "the run ended before the kill point"
    kill9_and_check_no_orphans(proc, tag)
    kept = _rows(store)
    assert kept < N_MODELS * 4
    tiny_model(pool / "g" / "zz_hard.onnx", 99)  # an unsafe tiny net: the re-run can finish
    total = (N_MODELS + 1) * 4
    again = cli([*args, "--json"], tmp_path / "home", tmp_path)
    assert again.returncode == 0, again.stderr
    assert "warning" not in again.stderr  # the killed run's store is whole: not rebuilt
    doc = json.loads(again.stdout)
    assert doc["run"]["reused"] == kept and doc["run"]["verified"] == total - kept
    assert len(doc["selected"]) == 10 and _rows(store) == total


@pytest.mark.slow  # seconds per case; the fast suite interrupts select in tests/select/test_select_resume.py
@pytest.mark.parametrize("point", ["start-up", "mid-run"])
def test_train_kill9_leaves_no_orphans_and_resumes(tmp_path: Path, point: str) -> None:
    out = tmp_path / "pool"
    args = ["train", "--colon", "colon0", "--seeds", "0-1", "--workers", "2", "-o", str(out)]
    args += ["--total-timesteps", "64", "--eval-episodes", "1", "--no-progress"]
    proc, tag = start_tagged(args, tmp_path / "home", tmp_path)
    if point == "start-up":
        wait_until(lambda: children_of(proc.pid) or proc.poll() is not None, 30, "the first worker")
    else:  # both workers and the resource tracker are up: training is under way
        wait_until(lambda: len(tagged_pids(tag)) >= 4 or proc.poll() is not None, 30, "two workers")
    assert proc.poll() is None, "the run ended before the kill point"
    kill9_and_check_no_orphans(proc, tag)
    if point == "start-up":
        return  # the resume path is the same; one re-run (below) keeps the test short
    finished = {p.stem for p in out.glob("*.json")}
    again = cli([*args, "--json"], tmp_path / "home", tmp_path)
    assert again.returncode == 0, again.stderr
    summary = {row["name"]: row["status"] for row in json.loads(again.stdout)}
    assert set(summary) == {"lppo_colon0_s000", "lppo_colon0_s001"}
    assert all(summary[name] == "skipped" for name in finished)  # nothing finished is lost or redone
    assert all((out / f"{name}.onnx").is_file() and (out / f"{name}.json").is_file() for name in summary)


@pytest.mark.slow  # seconds per case; the fast suite interrupts select in tests/select/test_select_resume.py
@pytest.mark.parametrize(
    "workers, sig", [("1", signal.SIGTERM), ("2", signal.SIGINT)], ids=["inline-term", "processes-int"]
)
def test_train_interrupt_exits_130_keeps_finished_and_resumes(tmp_path: Path, workers: str, sig: int) -> None:
    """Ctrl-C or ``kill`` (SIGTERM) of ``train``, inline or in processes: the shared executor's semantics."""
    out = tmp_path / "pool"
    args = ["train", "--colon", "colon0", "--seeds", "0-7", "--workers", workers, "-o", str(out)]
    # one seed per job: the first finished policy leaves 7 still training (a population finishes together)
    args += ["--total-timesteps", "256", "--eval-episodes", "1", "--population", "1", "--no-progress"]
    tag = uuid.uuid4().hex
    (tmp_path / "home").mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "colonverify", *args],
        cwd=tmp_path,
        env=env_for(tmp_path / "home", tag),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(lambda: list(out.glob("*.json")) or proc.poll() is not None, 60, "the first policy")
        assert proc.poll() is None, "the run ended before the interrupt"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted: finished results are kept; re-run the same command to resume" in err
    assert "Traceback" not in err
    wait_until(lambda: not tagged_pids(tag), 5, "the workers to exit", poll=0.05)
    finished = {p.stem for p in out.glob("*.json")}
    assert finished and not list(out.glob("*.tmp"))
    again = cli([*args, "--json"], tmp_path / "home", tmp_path, timeout=120)
    assert again.returncode == 0, again.stderr
    summary = {row["name"]: row["status"] for row in json.loads(again.stdout)}
    assert all(summary[name] == "skipped" for name in finished) and len(summary) == 8
    assert sum(status == "trained" for status in summary.values()) == 8 - len(finished)


def test_a_worker_whose_parent_is_already_gone_exits_at_once(tmp_path: Path) -> None:
    """The initializer's check: the pid handed over by the driver is not this process's parent any more."""
    code = "import os; from colonverify.cluster import die_with_parent; die_with_parent(os.getppid() + 10**6)"
    proc = subprocess.run(
        [sys.executable, "-c", code + "; print('lingered')"], capture_output=True, text=True
    )
    assert proc.returncode == 1 and "lingered" not in proc.stdout
