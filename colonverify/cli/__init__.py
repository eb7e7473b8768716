"""The ``colonverify`` command line: a thin Typer layer over the library.

Each sub-module registers its commands on ``app``; heavy dependencies are imported inside the
command bodies so that ``colonverify --help`` stays instant. Exit codes: 0 success / all properties
hold, 1 some property violated (or no safe model), 2 bad input or usage, 3 unknown or timeout,
4 internal error (a bug: one ``internal error:`` line, ``--debug`` shows the traceback).
"""

from __future__ import annotations

from colonverify.threads import one_blas_thread_by_default

one_blas_thread_by_default()  # before anything below imports numpy

import typer  # noqa: E402

from colonverify.cli._common import debug_state  # noqa: E402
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
        from colonverify import __version__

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
    import sys

    from colonverify.cli._common import print_error

    try:
        code = app(standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        sys.stderr.write("interrupted: finished results are kept; re-run the same command to resume\n")
        code = 130
    except Exception as exc:
        # Click's usage errors (vendored by recent Typer versions): one line instead of a help panel
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            message = exc.format_message()
            if message:
                print_error(message)
            code = exc.exit_code
        elif debug_state["debug"]:
            raise
        else:  # a bug, not a verdict: its own exit code, never 1 ("violated")
            detail = " ".join(str(exc).split())[:300]
            sys.stderr.write(
                f"internal error: {type(exc).__name__}: {detail} (run with --debug for the traceback)\n"
            )
            code = INTERNAL_ERROR
    sys.exit(code if isinstance(code, int) else 0)


INTERNAL_ERROR = 4
"""Exit code of an unexpected exception (a bug in colonverify, reported as such)."""


# Each module registers its commands on ``app`` when imported.
from colonverify.cli import check as _check  # noqa: E402,F401
from colonverify.cli import export as _export  # noqa: E402,F401
from colonverify.cli import proof as _proof  # noqa: E402,F401
from colonverify.cli import repair as _repair  # noqa: E402,F401
from colonverify.cli import select as _select  # noqa: E402,F401
from colonverify.cli import train as _train  # noqa: E402,F401
from colonverify.cli.sim import sim_app  # noqa: E402

app.add_typer(sim_app, name="sim")
