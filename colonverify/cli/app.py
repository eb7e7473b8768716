"""The Typer ``app`` of the ``colonverify`` command line, its root options and the console-script ``main``.

The command modules register their commands on ``app``; ``colonverify.cli`` imports them all (exit codes:
its docstring).
"""

from __future__ import annotations

import errno
import os
import sys

from colonverify.threads import one_blas_thread_by_default

one_blas_thread_by_default()  # before anything below imports numpy

import typer  # noqa: E402

from colonverify.cli._common import debug_state, print_error  # noqa: E402
from colonverify.cli._help import CliTyper  # noqa: E402

app = CliTyper(
    name="colonverify",
    help="Train, formally verify and select neural-network policies for safe colonoscopy navigation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    if value:
        from colonverify.version import __version__

        typer.echo(f"colonverify {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks for errors."),
    version: bool = typer.Option(
        False, "--version", help="Print the version and exit.", callback=_print_version, is_eager=True
    ),
) -> None:
    debug_state["debug"] = debug


def main() -> None:
    """Console-script entry point: usage errors become one ``error:`` line on stderr and exit code 2."""
    try:
        code = app(standalone_mode=False)
    except SystemExit as exc:  # Rich and Typer turn a closed stdout into exit 1, the "violated" verdict
        _exit_if_broken_pipe(exc)
        raise
    except typer.Exit as exc:
        _exit_if_broken_pipe(exc)
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        sys.stderr.write("interrupted: finished results are kept; re-run the same command to resume\n")
        code = 130
    except Exception as exc:
        _exit_if_broken_pipe(exc)
        # Click's usage errors (vendored by recent Typer versions): one line instead of a help panel
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            message = exc.format_message()
            if message:
                print_error(message)
            code = exc.exit_code
        elif debug_state["debug"]:
            raise
        else:  # a bug, not a verdict: its own exit code, never 1 ("violated")
            detail = f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
            sys.stderr.write(f"internal error: {detail} (run with --debug for the traceback)\n")
            code = INTERNAL_ERROR
    try:
        sys.stdout.flush()  # here, where a closed pipe is caught, not at interpreter shutdown
    except OSError as exc:
        _exit_if_broken_pipe(exc)
        raise
    sys.exit(code if isinstance(code, int) else 0)


INTERNAL_ERROR = 4
"""Exit code of an unexpected exception (a bug in colonverify, reported as such)."""

BROKEN_PIPE = 128 + 13
"""Exit code when stdout is closed by its reader (``colonverify select POOL | head``): 128 + SIGPIPE, as
a process killed by SIGPIPE reports it in the shell, never a verdict code (0, 1, 3)."""


def _broken_pipe(exc: BaseException | None) -> bool:
    """Whether ``exc`` is, or was raised while handling, a write to a closed pipe (EPIPE)."""
    seen = 0
    while exc is not None and seen < 16:
        if isinstance(exc, BrokenPipeError) or (isinstance(exc, OSError) and exc.errno == errno.EPIPE):
            return True
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return False


def _exit_if_broken_pipe(exc: BaseException) -> None:
    """If ``exc`` comes from a closed pipe, exit quietly with BROKEN_PIPE: no traceback, no "Exception
    ignored" when the interpreter flushes stdout at shutdown (stdout now points at /dev/null)."""
    if not _broken_pipe(exc):
        return
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    sys.exit(BROKEN_PIPE)
