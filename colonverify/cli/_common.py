"""Helpers shared by the CLI commands: the stderr console and the user-error boundary."""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from colonverify.engines import METHODS, method_help
from colonverify.errors import ColonverifyError

if TYPE_CHECKING:
    from colonverify.verify.count import CountOptions

debug_state = {"debug": False}

MAX_PROCESSES = max(256, 4 * (os.cpu_count() or 1))
"""The most worker processes ``--workers`` / ``--jobs`` accept: more is a typo, not a plan (``--jobs``
splits a query into pieces per process, so 10**20 of them would never finish even splitting)."""


def print_error(message: str) -> None:
    """Write one ``error: ...`` line on stderr (no markup, no wrapping)."""
    import sys

    sys.stderr.write(f"error: {' '.join(message.split())}\n")
    sys.stderr.flush()


def plain(text: object) -> str:
    """``text`` escaped for Rich markup, so a name or path such as ``a[/b].onnx`` is shown, not parsed."""
    from rich.markup import escape

    return escape(str(text))


def print_warning(message: str) -> None:
    """Write one ``warning: ...`` line on stderr: something the user should know; the command goes on."""
    import sys

    sys.stderr.write(f"warning: {' '.join(message.split())}\n")
    sys.stderr.flush()


@contextlib.contextmanager
def quiet_numpy() -> Iterator[None]:
    """No numpy RuntimeWarnings (overflow in a forward pass, mean of an empty slice) on stderr.

    A command's stderr carries ``error:`` / ``warning:`` lines only; a floating-point warning from inside a
    computation tells the user nothing they can act on (the results say what went wrong).
    """
    import warnings

    import numpy as np

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def check_output_dir(path: Path, option: str, create: bool = False) -> Path:
    """Raise UsageError unless ``path`` is, or can be made, a writable folder (before the work starts).

    A missing folder is created when ``create``; otherwise its nearest existing ancestor must be a
    writable folder (checked by creating and removing a probe file, which is what holds for root and on
    read-only mounts), and the folder is made only when the results are written.
    """
    import tempfile

    from colonverify.errors import UsageError

    if path.exists() and not path.is_dir():
        what = "a file" if path.is_file() else "not a folder"
        raise UsageError(f"{option} {path} is {what}, expected a folder")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{option} {path}: cannot create the folder ({exc.strerror or exc})") from None
    probe_in = path
    while not probe_in.exists():
        probe_in = probe_in.parent
    if not probe_in.is_dir():
        raise UsageError(f"{option} {path}: {probe_in} is a file, so the folder cannot be created")
    try:
        fd, probe = tempfile.mkstemp(prefix=".colonverify-", suffix=".probe", dir=probe_in)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option} {path}: not writable ({exc.strerror or exc})") from None
    return path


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


PropertyOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--property",
        "-p",
        metavar="PROPERTY",
        help="Property file (.vnnlib/.vnnlib.gz/.toml) or folder; repeatable. "
        "Default: the four colon properties.",
    ),
]
"""``-p/--property``, shared by every command that reads properties."""

MethodOption = Annotated[str, typer.Option(metavar="NAME", help=method_help())]
"""``--method``, shared by ``check`` and ``select``."""

METRIC_LABELS = {
    "success_rate": "success",
    "mean_steps": "steps",
    "mean_contacts": "contacts",
    "mean_cost": "cost",
    "mean_return": "return",
    "normalized_distance": "normalised distance",
    "mean_path_ratio": "path ratio",
}
"""How tables label the navigation metrics: one key (JSON, CSV), one label (tables): docs/training.md."""

_COLON_HELP = "colon0..colon3 (increasing difficulty) or random:SEED."

ColonOption = Annotated[str, typer.Option("--colon", metavar="COLON", help=_COLON_HELP)]
"""``--colon NAME`` of the commands that run in one colon (``sim``, ``train``, ``repair``)."""

ColonsOption = Annotated[
    list[str] | None,
    typer.Option(
        "--colon",
        metavar="COLON",
        help=f"{_COLON_HELP[:-1]}; repeatable and comma-separated (--colon colon0,colon1).",
        show_default=False,
    ),
]
"""``--colon`` of the commands that run in several colons (``eval``); read it with ``colon_list``."""

ColonsAliasOption = Annotated[list[str] | None, typer.Option("--colons", hidden=True)]
"""The old spelling ``--colons colon0,colon1``, still accepted next to ``--colon``."""


def colon_list(*values: list[str] | None, default: tuple[str, ...] = ()) -> list[str]:
    """The colons named by repeated, comma-separated ``--colon`` values (``default`` when none), in order.

    Raises:
        UsageError: an unknown colon name.
    """
    from colonverify.env.geometry import make_colon

    names = [c.strip() for group in values for value in group or [] for c in value.split(",") if c.strip()]
    names = list(dict.fromkeys(names)) or list(default)
    for name in names:
        make_colon(name)
    return names


def one_colon(name: str) -> str:
    """``name`` checked as the one colon a command runs in.

    Raises:
        UsageError: a comma-separated list (this command runs in one colon) or an unknown colon.
    """
    from colonverify.env.geometry import make_colon
    from colonverify.errors import UsageError

    if "," in name:
        raise UsageError(f"--colon takes one colon here, got {name!r} (eval runs several)")
    make_colon(name)
    return name


def model_or_alias(model: str | None, alias: str | None, default: str) -> str:
    """The positional MODEL, or the old ``--policy`` spelling of it (``default`` when neither is given).

    Raises:
        UsageError: both are given and differ.
    """
    from colonverify.errors import UsageError

    if model is not None and alias is not None and model != alias:
        raise UsageError(f"give the model once: positional {model!r} or --policy {alias!r}, not both")
    return model if model is not None else alias if alias is not None else default


PolicyAliasOption = Annotated[str | None, typer.Option("--policy", hidden=True)]
"""The old spelling ``--policy MODEL`` of the positional model argument, still accepted."""

OutAliasOption = Annotated[Path | None, typer.Option("--out", hidden=True)]
"""The old spelling ``--out PATH`` of ``-o/--output`` (``train``, ``sim render``), still accepted."""


def output_or_alias(output: Path | None, alias: Path | None, default: Path) -> Path:
    """``-o/--output``, or its old spelling ``--out``, or ``default`` when neither is given (both options
    default to None, so a value typed equal to the default still counts as given).

    Raises:
        UsageError: both are given and differ.
    """
    from colonverify.errors import UsageError

    if output is not None and alias is not None and output != alias:
        raise UsageError(f"give the output once: -o/--output {output} or --out {alias}, not both")
    return output if output is not None else alias if alias is not None else default


def check_method(method: str) -> None:
    """Raise UsageError unless ``method`` names an engine."""
    from colonverify.errors import UsageError

    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")


def count_options(
    count: bool, method: str, seconds: float | None, timeout: float, seed: int
) -> CountOptions | None:
    """The ``--count`` options of a command (None without ``--count``); ``seconds`` defaults to ``timeout``.

    Raises:
        UsageError: an unknown ``--count-method`` or a budget that is not a positive number of seconds.
    """
    from colonverify.errors import UsageError
    from colonverify.verify.count import COUNT_METHODS, CountOptions

    if method not in COUNT_METHODS:
        raise UsageError(f"--count-method must be one of {', '.join(COUNT_METHODS)}, got {method!r}")
    budget = timeout if seconds is None else seconds
    if not math.isfinite(budget) or budget <= 0:
        raise UsageError(f"--count-timeout must be a positive number of seconds, got {budget}")
    return CountOptions(method=method, timeout=budget, seed=seed) if count else None
