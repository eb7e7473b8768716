"""The one registry of verification engines: name, entry point, whether it is exact, one line of help.

Everything that lists engines (dispatch, the ``Method`` enum, the command line, the benchmarks) derives
from this table. It imports nothing heavy, so help is built without loading numpy or onnx.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EngineInfo:
    """One engine: ``entry`` is ``module:function``; ``exact`` engines run in a killable child process."""

    name: str
    entry: str
    exact: bool
    summary: str


ENGINES: dict[str, EngineInfo] = {
    e.name: e
    for e in (
        EngineInfo("split", "colonverify.verify.split:verify_split", False, "complete input splitting"),
        EngineInfo(
            "relu-split",
            "colonverify.verify.relu_split:verify_relu_split",
            False,
            "complete ReLU splitting, beta-CROWN bounds",
        ),  # fmt: skip
        EngineInfo("milp", "colonverify.verify.milp:verify_milp", True, "exact big-M MILP, HiGHS"),
        EngineInfo("smt", "colonverify.verify.smt:verify_smt", True, "exact z3 encoding over the reals"),
    )
}
"""Engines by name, in the order help lists them."""

AUTO = "auto"
AUTO_SUMMARY = "split (80% of the timeout) or relu-split, picked from the inputs and root bounds; then milp"

METHODS: tuple[str, ...] = (AUTO, *ENGINES)
"""Every method: ``auto`` followed by the engines."""


def method_help() -> str:
    """The help line of the method choice, from the registry."""
    parts = [f"{AUTO} ({AUTO_SUMMARY})"] + [f"{e.name} ({e.summary})" for e in ENGINES.values()]
    return "Engine: " + "; ".join(parts) + "."
