"""A counterexample on an exact tie says so: the forbidden action's score equals the best other score.

``argmax`` names whichever tied action comes first, so "picks center" beside a violated theta_up read as a
contradiction; the note now says "tie" and names the tied actions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.verify.verdict import Counterexample, Status, Verdict
from colonverify.verify.verdict_text import counterexample_summary

THETA_UP = Path(__file__).resolve().parents[2] / "properties" / "theta_up.vnnlib"


def test_check_notes_a_tie(tmp_path):
    # center and up both score 1 everywhere (the others 0): theta_up is violated, by a margin of exactly 0
    model = tmp_path / "tie.onnx"
    save_onnx(Network((Affine(np.zeros((5, 16)), np.array([1.0, 1.0, 0.0, 0.0, 0.0])),)), model)
    res = CliRunner().invoke(app, ["check", str(model), "-p", str(THETA_UP), "--method", "split"])
    assert res.exit_code == 1, res.output
    assert "violated" in res.output and "tie of center and up at" in res.output, res.output
    doc = json.loads(
        CliRunner()
        .invoke(app, ["check", str(model), "-p", str(THETA_UP), "--method", "split", "--json"])
        .stdout
    )
    assert doc["results"][0]["margin"] == 0.0


def _verdict(x, y, margin: float) -> Verdict:
    cex = Counterexample(np.asarray(x, float), np.asarray(y, float), margin)
    return Verdict(Status.SAT, "split", 0.1, counterexample=cex, margin=margin)


def test_summary_says_tie_only_on_a_tie():
    x16 = np.zeros(16)
    assert counterexample_summary(_verdict(x16, [0.0, 2.0, 0.0, 0.0, 0.0], 2.0), 5).startswith("picks up at")
    assert counterexample_summary(_verdict(x16, [2.0, 2.0, 0.0, 0.0, 0.0], 0.0), 5).startswith(
        "tie of center and up at\n"
    )
    other = counterexample_summary(_verdict([0.5, 0.5], [1.0, 1.0], 0.0), 2)  # no action names
    assert other == "x=[0.5 0.5] -> y=[1 1] (a tie: margin 0)"
    assert "tie" not in counterexample_summary(_verdict([0.5, 0.5], [1.0, 0.5], 0.5), 2)
