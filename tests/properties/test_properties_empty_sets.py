"""Formulas that state no unsafe input are errors of the file, never properties that hold trivially.

An empty ``(or)`` is false: as the whole formula (``(assert (or))``) it made every model "hold", and inside
a case it silently removed that case. A case whose input box is empty (``X_i >= 1``, ``X_i <= 0``) is no
region at all. Both are reported with the file and the line, and the CLI exits 2 with one ``error:`` line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main

from colonverify.errors import PropertyParseError
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.properties.vnnlib import parse_vnnlib

HEADER = "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
BOX = "(assert (>= X_0 0.0))\n(assert (<= X_0 1.0))\n"  # lines 4 and 5
THETA_UP = Path(__file__).resolve().parents[2] / "properties" / "theta_up.vnnlib"


def _error(text: str) -> PropertyParseError:
    with pytest.raises(PropertyParseError) as err:
        parse_vnnlib(text, source="p.vnnlib")
    assert "\n" not in str(err.value)
    return err.value


@pytest.mark.parametrize(
    "formula",
    [
        "(assert (or))",
        "(assert (<= Y_0 Y_1))\n(assert (or))",
        "(assert (and (<= Y_0 Y_1) (or)))",
        "(assert (or (<= Y_0 Y_1) (or)))",
        "(assert (or (and (<= Y_0 Y_1)) (and (>= Y_0 2.0) (or))))",
    ],
)
def test_an_empty_disjunction_is_a_parse_error_with_its_line(formula):
    text = HEADER + BOX + formula + "\n"
    line = text.splitlines().index(formula.splitlines()[-1]) + 1
    err = _error(text)
    assert str(err).startswith(f"p.vnnlib:{line}: empty (or)"), str(err)


def test_true_and_an_empty_and_still_mean_every_output():
    for formula in ("(assert true)", "(assert (and))"):
        prop = parse_vnnlib(HEADER + BOX + formula, source="p.vnnlib")
        assert prop.regions[0].unsafe[0].n_constraints == 0


@pytest.mark.parametrize(
    ("body", "line"),
    [
        ("(assert (>= X_0 1.0))\n(assert (<= X_0 0.0))\n(assert (<= Y_0 Y_1))", 5),
        # one empty case beside a good one: the file is refused, the case is not dropped
        (
            "(assert (or\n  (and (>= X_0 0.0) (<= X_0 1.0) (<= Y_0 Y_1))\n"
            "  (and (>= X_0 0.6) (<= X_0 0.4) (<= Y_1 Y_0))))",
            6,
        ),
    ],
)
def test_an_empty_input_box_is_an_error_of_the_file(body, line):
    err = _error(HEADER + body)
    assert str(err).startswith(f"p.vnnlib:{line}: X_0 has lower bound"), str(err)
    assert "> upper bound" in str(err)


@pytest.mark.parametrize(
    ("replace", "expected"),
    [
        (("(assert (<= Y_0 Y_1))", "(assert (or))"), "empty (or)"),
        (("(assert (>= X_0 0.8))", "(assert (>= X_0 1.5))"), "X_0 has lower bound 1.5 > upper bound 1.0"),
    ],
    ids=["empty-or", "empty-box"],
)
def test_the_cli_exits_2_with_one_error_line(tmp_path, replace, expected):
    text = THETA_UP.read_text()
    assert replace[0] in text
    bad = tmp_path / "bad.vnnlib"
    bad.write_text(text.replace(replace[0], replace[1]))
    line = bad.read_text().splitlines().index(replace[1]) + 1
    model = tmp_path / "m.onnx"
    rng = np.random.default_rng(0)
    save_onnx(
        Network(
            (Affine(rng.normal(size=(4, 16)), np.zeros(4)), Affine(rng.normal(size=(5, 4)), np.zeros(5)))
        ),
        model,
    )
    load_property(THETA_UP)  # the unedited file is fine
    proc = run_main(["check", str(model), "-p", str(bad)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert f"bad.vnnlib:{line}:" in lines[0] and expected in lines[0], lines[0]
    assert proc.stdout == ""
