"""The ``colonverify`` command line: a thin Typer layer over the library.

Each sub-module registers its commands on ``app``; heavy dependencies are imported inside the
command bodies so that ``colonverify --help`` stays instant. Exit codes: 0 success / all properties
hold, 1 some property violated (or no safe model), 2 bad input or usage, 3 unknown or timeout.
"""

from __future__ import annotations

import typer

from colonverify.cli._common import debug_state

app = typer.Typer(
    name="colonverify",
    help="Train, formally verify and select neural-network policies for safe colonoscopy navigation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks for errors."),
) -> None:
    debug_state["debug"] = debug


def main() -> None:
    """Console-script entry point."""
    app()


from colonverify.cli import check as _check  # noqa: E402,F401  (registers commands)
from colonverify.cli.sim import sim_app  # noqa: E402
app.add_typer(sim_app, name="sim")
