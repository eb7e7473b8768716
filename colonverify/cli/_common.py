"""Helpers shared by the CLI commands: stderr lines, the user-error boundary and the shared options."""

from __future__ import annotations

import contextlib
import math
import os
import sys
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from colonverify.atomic import probe_writable
from colonverify.engines import METHODS, method_help
from colonverify.errors import ColonverifyError, SolverUnavailable, UsageError

if TYPE_CHECKING:
    from colonverify.verify.common import VerifyOptions
    from colonverify.verify.count import CountOptions

debug_state = {"debug": False}

MAX_PROCESSES = max(256, 4 * (os.cpu_count() or 1))
"""The most worker processes ``--workers`` / ``--jobs`` accept: more is a typo, not a plan."""


def _stderr_line(kind: str, message: str) -> None:
    sys.stderr.write(f"{kind}: {' '.join(message.split())}\n")
    sys.stderr.flush()


def print_error(message: str) -> None:
    """Write one ``error: ...`` line on stderr (no markup, no wrapping)."""
    _stderr_line("error", message)


def print_warning(message: str) -> None:
    """Write one ``warning: ...`` line on stderr: something the user should know; the command goes on."""
    _stderr_line("warning", message)


def plain(text: object) -> str:
    """``text`` escaped for Rich markup, so a name or path such as ``a[/b].onnx`` is shown, not parsed."""
    from rich.markup import escape

    return escape(str(text))


@contextlib.contextmanager
def quiet_numpy() -> Iterator[None]:
    """No numpy RuntimeWarnings on stderr: it carries ``error:`` / ``warning:`` lines only."""
    import numpy as np

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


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


@contextlib.contextmanager
def about_option(prefix: str = "", suffix: str = "") -> Iterator[None]:
    """A UsageError or SolverUnavailable raised inside, reworded as ``prefix + message + suffix``: the
    library names the file or value, the CLI adds the option it came from or the way out."""
    try:
        yield
    except (UsageError, SolverUnavailable) as exc:
        raise type(exc)(f"{prefix}{exc}{suffix}") from None


def check_output_dir(path: Path, option: str, create: bool = False) -> Path:
    """Raise UsageError unless ``path`` is, or can be made (now when ``create``), a writable folder."""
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
    probe_writable(probe_in, f"{option} {path}")
    return path


PropertyOption = Annotated[list[Path] | None, typer.Option(
    "--property", "-p", metavar="PROPERTY",
    help="Property file (.vnnlib/.vnnlib.gz/.toml) or folder; repeatable. Default: the four colon "
    "properties.",
)]  # fmt: skip

MethodOption = Annotated[str, typer.Option(metavar="NAME", help=method_help())]

SeedOption = Annotated[int, typer.Option(metavar="N", help="Seed for the engines' random choices.", min=0)]

CountTimeoutOption = Annotated[float | None, typer.Option(
    metavar="SECONDS", min=0.0,
    help="Seconds per violation rate of --count, besides --timeout (default: --timeout).",
)]  # fmt: skip
CountMethodOption = Annotated[str, typer.Option(
    metavar="NAME",
    help="--count: auto (exact bookkeeping if it settles quickly, else the estimate), exact (the split "
    "engine's bisection bookkeeping, certain bounds) or estimate (CountingProVe sampling, bounds at a "
    "stated confidence).",
)]  # fmt: skip
"""``--count-timeout`` and ``--count-method`` of ``check`` and ``select`` (read by ``count_options``)."""

NoProgressOption = Annotated[bool, typer.Option("--no-progress", help="No progress bar on stderr.")]

ExecutorOption = Annotated[str, typer.Option(
    metavar="NAME", help="local (worker processes) or ray (colonverify\\[cluster]).",
)]  # fmt: skip
AddressOption = Annotated[str | None, typer.Option(
    metavar="HOST:PORT", help="Ray cluster address (default: start a local Ray).",
)]  # fmt: skip
"""``--executor`` and ``--address`` of ``select`` and ``train`` (checked by ``check_executor``)."""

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
"""``--colon NAME`` of the commands that run in one colon (``sim``)."""

ColonsOption = Annotated[list[str] | None, typer.Option(
    "--colon", metavar="COLON", show_default=False,
    help=f"{_COLON_HELP[:-1]}; repeatable and comma-separated (--colon colon0,colon1).",
)]  # fmt: skip
"""``--colon`` of the commands that run in several colons (``eval``); read it with ``colon_list``."""


def colon_list(values: list[str] | None, default: tuple[str, ...] = ()) -> list[str]:
    """The colons named by repeated, comma-separated ``--colon`` values (``default`` when none), in order;
    UsageError for an unknown one."""
    from colonverify.env.geometry import make_colon

    names = [c.strip() for value in values or [] for c in value.split(",") if c.strip()]
    names = list(dict.fromkeys(names)) or list(default)
    for name in names:
        make_colon(name)
    return names


def one_colon(name: str) -> str:
    """``name`` checked as the one colon a command runs in (UsageError: a list or an unknown colon)."""
    from colonverify.env.geometry import make_colon

    if "," in name:
        raise UsageError(f"--colon takes one colon here, got {name!r} (eval runs several)")
    make_colon(name)
    return name


def check_choice(option: str, value: str, choices: Sequence[str]) -> str:
    """``value``, unless it is not one of ``choices`` (UsageError naming ``option``)."""
    if value not in choices:
        raise UsageError(f"{option} must be one of {', '.join(choices)}, got {value!r}")
    return value


def check_seconds(option: str, seconds: float) -> float:
    """``seconds``, unless it is not a positive finite number of seconds (UsageError naming ``option``)."""
    if not math.isfinite(seconds) or seconds <= 0:
        raise UsageError(f"{option} must be a positive number of seconds, got {seconds}")
    return seconds


def verify_options(method: str, timeout: float, seed: int) -> VerifyOptions:
    """The engine options of ``--method``, ``--timeout`` and ``--seed`` (UsageError for a bad one)."""
    from colonverify.verify import VerifyOptions

    check_choice("--method", method, METHODS)
    return VerifyOptions(method=method, timeout=check_seconds("--timeout", timeout), seed=seed)


def count_options(
    count: bool, method: str, seconds: float | None, timeout: float, seed: int
) -> CountOptions | None:
    """The ``--count`` options (None without ``--count``; ``seconds`` defaults to ``timeout``), checked."""
    from colonverify.verify.count import COUNT_METHODS, CountOptions

    check_choice("--count-method", method, COUNT_METHODS)
    budget = check_seconds("--count-timeout", timeout if seconds is None else seconds)
    return CountOptions(method=method, timeout=budget, seed=seed) if count else None


def check_executor(executor: str, address: str | None) -> None:
    """``--executor`` names a backend; with ray, Ray is importable and ``--address`` reachable (now, not
    after Ray's minute of retries)."""
    from colonverify.cluster import check_reachable, import_ray
    from colonverify.executor import BACKENDS

    if check_choice("--executor", executor, BACKENDS) != "ray":
        if address is not None:
            raise UsageError("--address needs --executor ray")
        return
    with about_option("--executor ray: "):
        import_ray()
    if address is not None:
        with about_option("--address "):
            check_reachable(address)
