"""Running the real ``colonverify`` entry point and checking the CLI contract on its result.

``cli`` runs the console entry point (``colonverify.cli.main``, what ``python -m colonverify`` runs) in this
process, which spares each probe an interpreter start-up; the probes of processes (a kill, an interrupt,
orphaned workers) start a real one with ``start_tagged``.

The contract: exit 0 / 1 / 2 (bad input: exactly one ``error:`` line on stderr, nothing written) / 3 / 4;
never a traceback; warnings are ``warning:`` lines; nothing lands outside the given paths (``$HOME`` is a
fresh folder in every probe) and no ``.NAME.tmp`` file is left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
from inprocess import run_main

from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network

ROOT = Path(__file__).resolve().parents[2]
THETA_UP = ROOT / "properties" / "theta_up.vnnlib"


def tiny_model(path: Path, seed: int, safe: bool = False) -> Path:
    """A random 16-12-5 ReLU policy at ``path``; ``safe`` never picks a forbidden action."""
    rng = np.random.default_rng(seed)  # the draws of tests/select/conftest.py: the same nets
    W1, b1 = rng.normal(0, 0.5, (12, 16)), rng.normal(0, 0.1, 12)
    W2, b2 = rng.normal(0, 0.5, (5, 12)), rng.normal(0, 0.1, 5)
    if safe:
        b2 = b2 + np.array([50.0, 0, 0, 0, 0])
    net = Network((Affine(W1, b1), Affine(W2, b2)))
    path.parent.mkdir(parents=True, exist_ok=True)
    save_onnx(net, path)
    return path


def env_for(home: Path, tag: str | None = None) -> dict[str, str]:
    """The test environment: a private ``$HOME`` (no XDG cache override), one thread, an optional tag."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("XDG_")}
    env.update(HOME=str(home), OMP_NUM_THREADS="1", COLUMNS="200")
    if tag is not None:
        env["COLONVERIFY_TEST_TAG"] = tag
    return env


def cli(args: list[str], home: Path, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    """``colonverify ARGS`` in ``cwd`` with the environment of ``env_for(home)``, in this process
    (``timeout`` bounds a real process only: an in-process run is bounded by the test's own)."""
    home.mkdir(parents=True, exist_ok=True)
    env = env_for(home)
    overrides: dict[str, str | None] = {k: None for k in os.environ if k not in env}
    overrides.update(env)
    return run_main(args, cwd=cwd, env=overrides)


def stderr_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.strip()]


def assert_usage_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit 2, exactly one ``error:`` line (containing every needle), no traceback; returns the line."""
    lines = stderr_lines(proc)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr and "warning" not in lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def assert_success(proc: subprocess.CompletedProcess, codes: tuple[int, ...] = (0, 1)) -> list[str]:
    """An exit code of ``codes``, no traceback, no ``error:`` line; returns the ``warning:`` lines."""
    assert proc.returncode in codes, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr
    lines = stderr_lines(proc)
    assert not [line for line in lines if line.startswith("error:")], proc.stderr
    return [line for line in lines if line.startswith("warning:")]


THIRD_PARTY_CACHES = (".cache/Microsoft/DeveloperTools", ".cache/matplotlib", ".config/matplotlib")
"""User caches that libraries keep whoever calls them (onnxruntime's device id, matplotlib's font list)."""


def assert_nothing_astray(*roots: Path, home: Path) -> None:
    """No temporary or probe files below ``roots`` and nothing of ours in ``home``."""
    for root in roots:
        stray = [p for p in root.rglob("*") if p.name.endswith((".tmp", ".probe"))]
        assert not stray, stray
    ours = [
        p
        for p in home.rglob("*")
        if p.is_file() and not p.relative_to(home).as_posix().startswith(THIRD_PARTY_CACHES)
    ]
    assert not ours, ours


# ---------------------------------------------------------------- processes, through /proc


def tagged_pids(tag: str) -> list[int]:
    """Live (not zombie) processes whose environment holds ``COLONVERIFY_TEST_TAG=tag``."""
    needle = f"COLONVERIFY_TEST_TAG={tag}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if needle not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if state not in ("Z", "X"):
            found.append(int(entry.name))
    return found


def start_tagged(args: list[str], home: Path, cwd: Path) -> tuple[subprocess.Popen, str]:
    """Start ``python -m colonverify ARGS`` with a unique tag that its children inherit."""
    tag = uuid.uuid4().hex
    home.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [sys.executable, "-m", "colonverify", *args],
        cwd=cwd,
        env=env_for(home, tag),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return proc, tag


def wait_until(condition, timeout: float, what: str, poll: float = 0.01) -> None:
    """Poll ``condition()`` until it is true; fail with ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout}s waiting for {what}"
        time.sleep(poll)


def kill9_and_check_no_orphans(proc: subprocess.Popen, tag: str, grace: float = 5.0) -> None:
    """``kill -9`` the driver, reap it, then require every process it started to be gone within ``grace``."""
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    try:
        wait_until(lambda: not tagged_pids(tag), grace, "the killed driver's workers to exit", poll=0.05)
    finally:
        for pid in tagged_pids(tag):  # never leave them to other tests
            os.kill(pid, signal.SIGKILL)


def children_of(pid: int) -> list[int]:
    """Live children of ``pid`` (from ``/proc/PID/task/*/children``)."""
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            continue
    return kids
