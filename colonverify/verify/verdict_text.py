"""Verdicts -> Rich tables, JSON objects and VNN-COMP result files."""

from __future__ import annotations

import numpy as np

from colonverify.observation import ACTION_NAMES, grid_side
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


COLON_GRIDS = (4, 8)
"""Image sides of the colon policies: their counterexamples are shown as images."""


def counterexample_summary(verdict: Verdict, n_outputs: int) -> str:
    """A short human description of a counterexample: for the colon task's shape (16 or 64 grid cells -> 5
    actions) the chosen action by name and the input as its 4x4 or 8x8 image (two decimals), for any other
    network the input and output values (shortened past 8). An exact tie (margin 0) says "tie", naming the
    tied actions where there are names."""
    cex = verdict.counterexample
    if cex is None:
        return verdict.reason
    x, y = np.asarray(cex.x), np.asarray(cex.y)
    tie = cex.margin == 0  # on the boundary: the forbidden score equals the best other one, to the bit
    side = grid_side(x.size)
    if side in COLON_GRIDS and n_outputs == len(ACTION_NAMES):  # a colon policy's image, 4x4 or 8x8
        # two decimals on 8x8 too: 0.79 must not read as 0.8, the edge of a precondition
        grid = "\n".join(" ".join(f"{v:.2f}" for v in row) for row in x.reshape(side, side))
        top = np.flatnonzero(y == np.max(y))
        if len(top) > 1:  # argmax would name whichever comes first: say which scores tie
            return f"tie of {' and '.join(ACTION_NAMES[int(a)] for a in top)} at\n{grid}"
        pick = f"picks {ACTION_NAMES[int(top[0])]}" + (" (a tie: margin 0)" if tie else "")
        return f"{pick} at\n{grid}"

    def short(v: np.ndarray) -> str:
        shown = " ".join(f"{e:.3g}" for e in v[:8])
        return f"[{shown} … {v.size} values]" if v.size > 8 else f"[{shown}]"

    return f"x={short(x)} -> y={short(y)}" + (" (a tie: margin 0)" if tie else "")


def vnncomp_result(verdict: Verdict) -> str:
    """The VNN-COMP 2022+ result file: ``sat`` + ((X_i v) ... (Y_j v)), else ``unsat``, ``timeout``..."""
    if verdict.status is not Status.SAT or verdict.counterexample is None:
        return f"{verdict.status.value}\n"
    cex = verdict.counterexample
    lines = [f"(X_{i} {float(v)!r})" for i, v in enumerate(cex.x)]
    lines += [f"(Y_{j} {float(v)!r})" for j, v in enumerate(cex.y)]
    return "sat\n(" + "\n".join(lines) + ")\n"


def exit_code(statuses: list[Status]) -> int:
    """0 all hold, 1 some violated, 3 some unknown/timeout and none violated."""
    if any(s is Status.SAT for s in statuses):
        return 1
    if all(s is Status.UNSAT for s in statuses):
        return 0
    return 3
