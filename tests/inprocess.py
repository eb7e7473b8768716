"""``colonverify ARGS`` through the console entry point (``colonverify.cli.main``), in this process.

What ``python -m colonverify ARGS`` runs, less the interpreter start-up (about a quarter to a half second a
run on a 2-core machine, most of a test that only checks an exit code and an ``error:`` line). The result
is a ``subprocess.CompletedProcess`` (``returncode``, ``stdout``, ``stderr`` as text), so a test reads the
same either way. Tests about the process itself (signals, a closed pipe, interpreter shutdown, what a
fresh interpreter imports, output written straight to file descriptor 2 by a C library) keep a real one.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from click.testing import CliRunner


def run_main(
    args: Sequence[str | Path], cwd: Path | str | None = None, env: Mapping[str, str | None] | None = None
) -> subprocess.CompletedProcess:
    """Run ``colonverify ARGS`` in ``cwd`` with the environment overrides ``env`` (``None`` unsets)."""
    from colonverify.cli import main

    argv = [str(a) for a in args]
    old_argv, old_cwd = sys.argv, os.getcwd()
    with CliRunner().isolation(env=env) as (out, err, _):
        sys.argv = ["colonverify", *argv]
        try:
            if cwd is not None:
                os.chdir(cwd)
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            sys.argv = old_argv
            os.chdir(old_cwd)
            sys.stdout.flush()
            sys.stderr.flush()
        stdout, stderr = out.getvalue().decode(), err.getvalue().decode()
    return subprocess.CompletedProcess(["colonverify", *argv], code, stdout, stderr)
