"""The VNN-COMP harness scripts (``vnncomp_scripts/``) run as the competition runs them.

The competition calls ``prepare_instance.sh v1 CATEGORY ONNX VNNLIB`` (non-zero: skip the instance), then
``run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT`` and reads the first line of RESULTS only when
that exits 0. These tests run both on a real ACAS Xu instance and a shipped colon policy, and check that
every failure (bad input, a crash, a kill at the timeout, exit code and verdict disagreeing) still leaves
one result word, never an empty file or a stale verdict. A fake interpreter (``COLONVERIFY_PYTHON``)
stands in for colonverify where the test needs it to crash, disagree or hang.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "vnncomp_scripts"
ACASXU = ROOT.parent / "shared" / "benchmarks" / "acasxu"
ACAS_NET, ACAS_PROP = "onnx/ACASXU_run2a_2_1_batch_2000.onnx", "vnnlib/prop_2.vnnlib"
"""A quick ACAS Xu instance (a violation every published tool finds in 0.2 s)."""
COLON_NET, COLON_PROP = "pool/lppo/lppo_colon3_s000.onnx", "theta_up"
RESULT_WORDS = {"sat", "unsat", "timeout", "unknown", "error"}

FAKE_PYTHON = """#!/bin/sh
# Stands in for python: -m colonverify check ONNX VNNLIB --timeout B --result-file F ($9 is F).
echo "$@" >> "$FAKE_LOG"
case $FAKE in
    ok) exit 0 ;;
    hang) sleep 30 ;;
    disagree) echo unsat > "$9"; exit 1 ;;
    crash) kill -SEGV $$ ;;
    oom) kill -KILL $$ ;;
esac
"""


def _env(state: Path, **extra: str) -> dict[str, str]:
    return {
        **os.environ,
        "COLONVERIFY_PYTHON": sys.executable,
        "COLONVERIFY_VNNCOMP_STATE": str(state),
        "OPENBLAS_NUM_THREADS": "1",
        **extra,
    }


def _script(name: str, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPTS / name), *args], env=env, capture_output=True, text=True, timeout=120)


def _first_line(path: Path) -> str:
    lines = path.read_text().splitlines()
    assert lines and lines[0] in RESULT_WORDS, f"results file {path}: {lines[:3]}"
    return lines[0]


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie no parent has reaped yet counts as ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.fixture
def state(tmp_path: Path) -> Path:
    return tmp_path / "state"


@pytest.fixture
def fake_python(tmp_path: Path) -> Path:
    path = tmp_path / "fake_python"
    path.write_text(FAKE_PYTHON)
    path.chmod(0o755)
    return path


def _fake_env(state: Path, fake_python: Path, mode: str) -> dict[str, str]:
    log = fake_python.parent / "fake.log"
    return _env(state, COLONVERIFY_PYTHON=str(fake_python), FAKE=mode, FAKE_LOG=str(log))


def _expected(csv_path: Path, **match: str) -> dict[str, str]:
    with csv_path.open() as f:
        return next(row for row in csv.DictReader(f) if all(row[k] == v for k, v in match.items()))


@pytest.mark.slow
@pytest.mark.skipif(not ACASXU.is_dir(), reason="needs the VNN-COMP benchmarks in ../shared")
def test_acasxu_instance_end_to_end(tmp_path: Path, state: Path) -> None:
    row = _expected(ACASXU / "expected.csv", onnx=ACAS_NET, vnnlib=ACAS_PROP)
    net, prop = str(ACASXU / ACAS_NET), str(ACASXU / ACAS_PROP)
    prepared = _script("prepare_instance.sh", "v1", "acasxu", net, prop, env=_env(state))
    assert prepared.returncode == 0, prepared.stderr
    results = tmp_path / "out.txt"
    run = _script("run_instance.sh", "v1", "acasxu", net, prop, str(results), row["timeout"], env=_env(state))
    assert run.returncode == 0, run.stderr
    assert _first_line(results) == row["expected"] == "sat"
    assignment = results.read_text().replace("(", " ").replace(")", " ").split()[1:]
    names = assignment[::2]
    assert names == [f"X_{i}" for i in range(5)] + [f"Y_{j}" for j in range(5)]
    assert all(abs(float(v)) < 1e3 for v in assignment[1::2])
    assert not (state / "run.pid").exists()  # a finished run leaves nothing for the next prepare to end


def test_colon_policy_end_to_end(tmp_path: Path, state: Path) -> None:
    expected = _expected(ROOT / "models" / "expected.csv", model=COLON_NET, property=COLON_PROP)["expected"]
    net, prop = str(ROOT / "models" / COLON_NET), str(ROOT / "properties" / f"{COLON_PROP}.vnnlib")
    assert _script("prepare_instance.sh", "v1", "colon", net, prop, env=_env(state)).returncode == 0
    results = tmp_path / "out.txt"
    run = _script("run_instance.sh", "v1", "colon", net, prop, str(results), "60", env=_env(state))
    assert run.returncode == 0, run.stderr
    assert _first_line(results) == expected == "unsat"


@pytest.mark.slow
def test_bad_onnx_is_error_not_a_stale_verdict(tmp_path: Path, state: Path) -> None:
    prop = str(ROOT / "properties" / "theta_up.vnnlib")
    missing = str(tmp_path / "missing.onnx")
    prepared = _script("prepare_instance.sh", "v1", "colon", missing, prop, env=_env(state))
    assert prepared.returncode != 0
    assert "error:" in prepared.stderr and "Traceback" not in prepared.stderr
    results = tmp_path / "out.txt"
    results.write_text("sat\n")  # a previous instance's verdict
    run = _script("run_instance.sh", "v1", "colon", missing, prop, str(results), "60", env=_env(state))
    assert run.returncode == 0, run.stderr
    assert results.read_text() == "error\n"


def test_kill_at_the_timeout_is_timeout(tmp_path: Path, state: Path) -> None:
    """A 0.1 s timeout ends the run before Python has even loaded the model: ``timeout``, promptly."""
    net, prop = str(ROOT / "models" / COLON_NET), str(ROOT / "properties" / "theta_up.vnnlib")
    results = tmp_path / "out.txt"
    start = time.monotonic()
    run = _script("run_instance.sh", "v1", "colon", net, prop, str(results), "0.1", env=_env(state))
    assert run.returncode == 0, run.stderr
    assert results.read_text() == "timeout\n"
    assert time.monotonic() - start < 5


@pytest.mark.parametrize("mode", ["crash", "oom", "disagree"])
def test_crash_kill_or_disagreement_is_error(
    tmp_path: Path, state: Path, fake_python: Path, mode: str
) -> None:
    """A segfault, a SIGKILL before the timeout (out of memory), or exit 1 with ``unsat`` written."""
    results = tmp_path / "out.txt"
    env = _fake_env(state, fake_python, mode)
    run = _script("run_instance.sh", "v1", "colon", "net.onnx", "p.vnnlib", str(results), "60", env=env)
    assert run.returncode == 0, run.stderr
    assert results.read_text() == "error\n"


@pytest.mark.parametrize("timeout", ["abc", "0", "-5"])
def test_bad_timeout_is_error(tmp_path: Path, state: Path, fake_python: Path, timeout: str) -> None:
    results = tmp_path / "out.txt"
    env = _fake_env(state, fake_python, "ok")
    run = _script("run_instance.sh", "v1", "colon", "net.onnx", "p.vnnlib", str(results), timeout, env=env)
    assert run.returncode == 0
    assert results.read_text() == "error\n"
    assert not (tmp_path / "fake.log").exists()  # colonverify was never started


@pytest.mark.parametrize("script", ["install_tool.sh", "prepare_instance.sh", "run_instance.sh"])
def test_wrong_version_string_exits_1(state: Path, fake_python: Path, script: str) -> None:
    run = _script(script, "v2", "a", "b", "c", "d", "e", env=_fake_env(state, fake_python, "ok"))
    assert run.returncode == 1
    assert "Expected first argument (version string) 'v1', got 'v2'" in run.stderr
    assert not (fake_python.parent / "fake.log").exists()


def test_install_tool_installs_this_checkout(state: Path, fake_python: Path) -> None:
    run = _script("install_tool.sh", "v1", env=_fake_env(state, fake_python, "ok"))
    assert run.returncode == 0, run.stderr
    calls = (fake_python.parent / "fake.log").read_text().splitlines()
    assert f"-m pip install -e {ROOT}" in calls
    assert f"-m compileall -q {ROOT}/colonverify" in calls  # instances start without compiling
    assert calls[-1] == "-m colonverify --version"


@contextmanager
def _hanging_run(results: Path, state: Path, fake_python: Path) -> Iterator[tuple[subprocess.Popen, int]]:
    """run_instance.sh on a check that hangs: the script and the process group of its check, once started."""
    args = [str(SCRIPTS / "run_instance.sh"), "v1", "colon", "net.onnx", "p.vnnlib", str(results), "60"]
    run = subprocess.Popen(
        args, env=_fake_env(state, fake_python, "hang"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    pid_file = state / "run.pid"
    group = None
    try:
        deadline = time.monotonic() + 10
        while not (pid_file.exists() and pid_file.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        group = int(pid_file.read_text())
        yield run, group
    finally:
        run.kill()
        run.wait()
        if group is not None and _alive(group):
            os.killpg(group, signal.SIGKILL)


def _ends(pid: int, within_s: float = 5.0) -> bool:
    deadline = time.monotonic() + within_s
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return not _alive(pid)


def test_prepare_ends_what_a_killed_run_left(tmp_path: Path, state: Path, fake_python: Path) -> None:
    """The harness killed run_instance.sh itself; its check hangs on until the next prepare ends it."""
    with _hanging_run(tmp_path / "out.txt", state, fake_python) as (run, group):
        run.kill()
        run.wait()
        assert _alive(group)
        prepared = _script(
            "prepare_instance.sh", "v1", "colon", "n", "p", env=_fake_env(state, fake_python, "ok")
        )
        assert prepared.returncode == 0, prepared.stderr
        assert _ends(group)
        assert not (state / "run.pid").exists()


def test_run_stopped_by_sigterm_is_timeout(tmp_path: Path, state: Path, fake_python: Path) -> None:
    """The harness's own kill (SIGTERM at its hard limit): the check ends with it, the result is timeout."""
    results = tmp_path / "out.txt"
    with _hanging_run(results, state, fake_python) as (run, group):
        run.terminate()
        assert run.wait(timeout=10) == 0, run.stderr.read()
        assert results.read_text() == "timeout\n"
        assert _ends(group)


def test_prepare_leaves_a_reused_process_id_alone(state: Path, fake_python: Path) -> None:
    """A recorded id that now names something other than colonverify is not ended."""
    other = subprocess.Popen(["sleep", "30"], start_new_session=True)
    try:
        state.mkdir()
        (state / "run.pid").write_text(f"{other.pid}\n")
        prepared = _script(
            "prepare_instance.sh", "v1", "colon", "n", "p", env=_fake_env(state, fake_python, "ok")
        )
        assert prepared.returncode == 0, prepared.stderr
        assert other.poll() is None
    finally:
        other.kill()
        other.wait()


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck is not installed")
def test_scripts_are_shellcheck_clean() -> None:
    scripts = sorted(str(p.relative_to(ROOT)) for p in SCRIPTS.glob("*.sh"))
    run = subprocess.run(["shellcheck", "-x", *scripts], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout
