"""Verdicts -> Rich tables, JSON objects and VNN-COMP result files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from colonverify.env.features import ACTION_NAMES
from colonverify.verify.verdict import Status, Verdict

STATUS_STYLE = {
    Status.SAT: "bold red",
    Status.UNSAT: "bold green",
    Status.TIMEOUT: "yellow",
    Status.UNKNOWN: "yellow",
}
STATUS_WORD = {
    Status.SAT: "violated",
    Status.UNSAT: "holds",
    Status.TIMEOUT: "timeout",
    Status.UNKNOWN: "unknown",
}


def result_json(name: str, path: str | Path | None, verdict: Verdict) -> dict[str, Any]:
    """One ``results`` entry of ``check --json``: property, path, then the verdict's fields."""
    return {"property": name, "path": None if path is None else str(path), **verdict.to_json()}


def counterexample_summary(verdict: Verdict, n_outputs: int) -> str:
    """A short human description of a counterexample: the action chosen and the input."""
    cex = verdict.counterexample
    if cex is None:
        return verdict.reason
    chosen = int(np.argmax(cex.y))
    action = ACTION_NAMES[chosen] if n_outputs == len(ACTION_NAMES) else f"y{chosen}"
    xs = " ".join(f"{v:.2f}" for v in cex.x[:4]) + (" …" if len(cex.x) > 4 else "")
    return f"picks {action} at x=[{xs}]"


def format_margin(margin: float | None) -> str:
    """Margin as a short string ('' when unknown)."""
    if margin is None or not np.isfinite(margin):
        return ""
    return f"{margin:+.3g}"


def vnncomp_result(verdict: Verdict) -> str:
    """The VNN-COMP 2022+ result file: ``sat`` + ((X_i v) ... (Y_j v)), else ``unsat``, ``timeout``..."""
    if verdict.status is not Status.SAT or verdict.counterexample is None:
        return f"{verdict.status.value}\n"
    cex = verdict.counterexample
    lines = [f"(X_{i} {float(v)!r})" for i, v in enumerate(cex.x)]
    lines += [f"(Y_{j} {float(v)!r})" for j, v in enumerate(cex.y)]
    lines[0] = "(" + lines[0]
    lines[-1] = lines[-1] + ")"
    return "sat\n" + "\n".join(lines) + "\n"


def write_atomic(path: str | Path, text: str | bytes) -> None:
    """Write ``text`` to ``path`` whole or not at all (``colonverify.atomic.write_atomic``)."""
    from colonverify.atomic import write_atomic as _write

    _write(path, text)


def exit_code(statuses: list[Status]) -> int:
    """0 all hold, 1 some violated, 3 some unknown/timeout and none violated."""
    if any(s is Status.SAT for s in statuses):
        return 1
    if all(s is Status.UNSAT for s in statuses):
        return 0
    return 3
