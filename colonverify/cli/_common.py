"""Helpers shared by the CLI commands: the stderr console and the user-error boundary."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from colonverify.errors import ColonverifyError

debug_state = {"debug": False}


def print_error(message: str) -> None:
    """Write one ``error: ...`` line on stderr (no markup, no wrapping)."""
    import sys

    sys.stderr.write(f"error: {' '.join(message.split())}\n")
    sys.stderr.flush()


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Turn a ColonverifyError raised inside into one stderr line and exit code 2 (``--debug`` re-raises)."""
    try:
        yield
    except ColonverifyError as exc:
        if debug_state["debug"]:
            raise
        print_error(str(exc))
        raise typer.Exit(code=2) from None


METHODS = ("auto", "split", "milp", "smt")

PropertyOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--property",
        "-p",
        help="Property file (.vnnlib/.toml) or folder; repeatable. Default: the four colon properties.",
    ),
]
"""``-p/--property``, shared by ``check`` and ``select``."""

MethodOption = Annotated[str, typer.Option(help="Engine: auto (split, then exact MILP), split, milp or smt.")]
"""``--method``, shared by ``check`` and ``select``."""


def check_method(method: str) -> None:
    """Raise UsageError unless ``method`` names an engine."""
    from colonverify.errors import UsageError

    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
