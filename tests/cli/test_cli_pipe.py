"""A reader that closes stdout early (``colonverify select POOL | head -2``) gets the Unix convention.

The process exits quietly with 128 + SIGPIPE = 141, as a process killed by SIGPIPE reports itself in the
shell: never a verdict code (0 safe, 1 "violated" / "none is safe", 3 unknown), no traceback and no
"Exception ignored" line at interpreter shutdown.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

fcntl = pytest.importorskip("fcntl")

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RUN = [sys.executable, "-m", "colonverify"]
ENV = {**os.environ, "COLUMNS": "200"}


def _small_pipe() -> tuple[int, int]:
    """A pipe that holds one page, so that a command writing more blocks until it is read."""
    r, w = os.pipe()
    if not hasattr(fcntl, "F_SETPIPE_SZ"):
        os.close(r)
        os.close(w)
        pytest.skip("needs Linux pipes (F_SETPIPE_SZ)")
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    return r, w


def _first_line_then_close(args: list[str]) -> tuple[bytes, int, str]:
    r, w = _small_pipe()
    proc = subprocess.Popen(args, stdout=w, stderr=subprocess.PIPE, cwd=ROOT, env=ENV)
    os.close(w)
    line = b""
    while not line.endswith(b"\n"):  # a byte at a time: what is not read stays in the full pipe
        byte = os.read(r, 1)
        if not byte:
            break
        line += byte
    os.close(r)
    _, err = proc.communicate(timeout=60)
    return line, proc.returncode, err.decode()


@pytest.mark.parametrize(
    "args",
    [
        ["select", "models/pool8", "--no-progress", "--workers", "0", "--store", "{tmp}/r.sqlite"],
        ["select", "--help"],
    ],
    ids=["select", "help"],
)
def test_a_pipe_closed_after_the_first_line_exits_141_quietly(args, tmp_path):
    """More than a pipe's worth of output: the write after the reader left fails (EPIPE) every time."""
    line, code, err = _first_line_then_close([*RUN, *(a.format(tmp=tmp_path) for a in args)])
    assert line  # the command did start writing
    assert code == 141, (code, err)  # not 1 ("none is safe": two models are) nor any verdict code
    assert err == ""


@pytest.mark.parametrize(
    "args",
    [
        ["check", "models/pool/lppo/lppo_colon3_s000.onnx", "properties/theta_down.vnnlib"],
        # the JSON printers: a process each (a third of a second or more), run with -m slow
        pytest.param(
            ["check", "models/pool/lppo/lppo_colon3_s000.onnx", "properties/theta_down.vnnlib", "--json"],
            marks=pytest.mark.slow,
        ),
        pytest.param(
            ["select", "models/pool8", "--json", "--workers", "0", "--store", "{tmp}/r.sqlite"],
            marks=pytest.mark.slow,
        ),
        pytest.param(
            ["sim", "run", "--episodes", "1"], marks=pytest.mark.slow
        ),  # a second of simulator start
        ["--version"],
        ["--help"],
    ],
    ids=["check", "check --json", "select --json", "sim run", "--version", "--help"],
)
def test_every_command_writing_to_a_closed_pipe_exits_141_quietly(args, tmp_path):
    r, w = os.pipe()
    os.close(r)  # no reader at all: the first write fails
    proc = subprocess.run(
        [*RUN, *(a.format(tmp=tmp_path) for a in args)],
        stdout=w,
        stderr=subprocess.PIPE,
        cwd=ROOT,
        env=ENV,
        timeout=60,
    )
    os.close(w)
    assert proc.returncode == 141, (proc.returncode, proc.stderr.decode())
    assert proc.stderr.decode().strip() == ""  # (sim run's progress bar ends with a bare newline on a pipe)
