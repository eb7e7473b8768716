"""The ``colonverify`` command line: a thin Typer layer over the library.

Each command module registers its commands on ``colonverify.cli.app.app`` when imported; heavy
dependencies are imported inside the command bodies, so ``colonverify --help`` stays instant. Exit codes:
0 success / all properties hold, 1 some property violated (or no safe model), 2 bad input or usage,
3 unknown or timeout, 4 internal error (a bug: one ``internal error:`` line; ``--debug`` shows it).
"""

from __future__ import annotations

# isort: off
# The app first: it sets the thread default before anything imports numpy. Then each command module,
# which registers its commands on ``app`` when imported, in the order help lists them.
from colonverify.cli.app import app, main
from colonverify.cli import check as _check  # noqa: F401
from colonverify.cli import export as _export  # noqa: F401
from colonverify.cli import proof as _proof  # noqa: F401
from colonverify.cli import repair as _repair  # noqa: F401
from colonverify.cli import select as _select  # noqa: F401
from colonverify.cli import train as _train  # noqa: F401
from colonverify.cli import sim as _sim  # noqa: F401

# isort: on

__all__ = ["app", "main"]
