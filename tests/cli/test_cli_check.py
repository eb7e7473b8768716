"""``colonverify check``: tables, JSON, result files, exit codes and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.observation import row_cells

runner = CliRunner()
THETA_UP = Path(__file__).resolve().parents[2] / "colonverify" / "data" / "properties" / "theta_up.vnnlib"


def _two_layer(W1, b1, W2, b2) -> Network:
    return Network((Affine(W1, b1), Affine(W2, b2)))


@pytest.fixture(scope="module")
def safe_model(tmp_path_factory):
    """Always picks 'center' by a wide margin."""
    rng = np.random.default_rng(0)
    W1 = rng.normal(0, 0.1, (8, 16))
    W2 = rng.normal(0, 0.1, (5, 8))
    path = tmp_path_factory.mktemp("m") / "safe.onnx"
    save_onnx(_two_layer(W1, np.zeros(8), W2, np.array([5.0, 0, 0, 0, 0])), path)
    return path


@pytest.fixture(scope="module")
def up_model(tmp_path_factory):
    """Steers up when the top row is bright: violates theta_up only."""
    W1 = np.zeros((2, 16))
    W1[0, row_cells(0)] = 1.0  # h0 = brightness of the top row (>= 3.2 when it is bright)
    W2 = np.zeros((5, 2))
    W2[1, 0] = 1.0  # y_up = h0
    b2 = np.array([2.0, 0, 0, 0, 0])  # y_center = 2
    path = tmp_path_factory.mktemp("m") / "up.onnx"
    save_onnx(_two_layer(W1, np.zeros(2), W2, b2), path)
    return path


def test_safe_model_all_hold_exit_0(safe_model):
    result = runner.invoke(app, ["check", str(safe_model), "--method", "milp"])
    assert result.exit_code == 0, result.output
    for name in ("theta_up", "theta_down", "theta_left", "theta_right"):
        assert name in result.output
    assert "holds" in result.output and "violated" not in result.output


@pytest.mark.parametrize("method", ["milp", "smt", "auto"])
def test_json_output_and_exit_1(up_model, method):
    result = runner.invoke(app, ["check", str(up_model), "--method", method, "--json"])
    assert result.exit_code == 1, result.output
    doc = json.loads(result.stdout)
    assert doc["model"] == str(up_model)
    statuses = {r["property"]: r["status"] for r in doc["results"]}
    assert statuses == {
        "theta_up": "sat",
        "theta_down": "unsat",
        "theta_left": "unsat",
        "theta_right": "unsat",
    }
    for r in doc["results"]:
        assert set(r) >= {"property", "path", "status", "counterexample", "method", "time_s", "margin"}
        assert isinstance(r["time_s"], float)
        assert r["rounding_bound"] >= 0
        if r["status"] == "unsat":  # proved beyond the tolerance plus the float32 rounding (z3: strictly)
            assert r["margin"] == r["margin_upper"] <= -(1e-6 + r["rounding_bound"])
            assert r["margin_lower"] is None or r["margin_lower"] <= r["margin_upper"]
        else:
            assert r["margin"] == r["margin_lower"] >= 0
    assert "Infinity" not in result.stdout and "NaN" not in result.stdout
    up = next(r for r in doc["results"] if r["property"] == "theta_up")
    x, y = np.array(up["counterexample"]["input"]), np.array(up["counterexample"]["output"])
    np.testing.assert_allclose(load_model(up_model).runtime(x[None])[0], y)  # the onnxruntime output
    assert y[1] >= y.max() and np.all(x[row_cells(0)] >= 0.8)


def test_result_file_vnncomp_format(up_model, tmp_path):
    props = __import__("colonverify.properties", fromlist=["x"]).default_property_paths()
    out = tmp_path / "res.txt"
    result = runner.invoke(
        app, ["check", str(up_model), "-p", str(props[0]), "--result-file", str(out), "--method", "milp"]
    )
    assert result.exit_code == 1
    lines = out.read_text().splitlines()
    assert (
        lines[0] == "sat"
        and lines[1].startswith("((X_0 ")
        and lines[-1].startswith("(Y_4 ")
        and lines[-1].endswith("))")
    )
    out2 = tmp_path / "res2.txt"
    result = runner.invoke(app, ["check", str(up_model), "-p", str(props[1]), "--result-file", str(out2)])
    assert result.exit_code == 0 and out2.read_text() == "unsat\n"


def test_timeout_exit_3(tmp_path):
    from nets import SHARED

    net = SHARED / "acasxu" / "onnx" / "ACASXU_run2a_4_2_batch_2000.onnx"
    prop = SHARED / "acasxu" / "vnnlib" / "prop_2.vnnlib"
    if not net.exists():
        pytest.skip("shared benchmarks not available")
    result = runner.invoke(
        app, ["check", str(net), "-p", str(prop), "--method", "milp", "--timeout", "0.25", "--json"]
    )
    assert result.exit_code == 3
    assert json.loads(result.stdout)["results"][0]["status"] == "timeout"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return run_main(args)


BAD_VNNLIB = (
    "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (<= X_0 1))\n(assert (>= X_0 0))\n"
    "(assert (<= Y_0 X_3))\n"
)


SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    "make_args, expected",
    [
        (lambda d, m: [str(d / "missing.onnx")], "missing.onnx: no such model file"),
        (lambda d, m: [str(d / "junk.onnx")], "junk.onnx: not a readable ONNX model"),
        pytest.param(lambda d, m: [str(d / "model.txt")], "unknown model format '.txt'", marks=SLOW),
        pytest.param(
            lambda d, m: [str(m), "-p", str(d / "nope.vnnlib")],
            "nope.vnnlib: no such property file",
            marks=SLOW,
        ),
        (lambda d, m: [str(m), "-p", str(d / "bad.vnnlib")], "bad.vnnlib:5: X_3 is not declared"),
        (
            lambda d, m: [str(m), "-p", str(d / "small.vnnlib")],
            "small.vnnlib: property declares 1 inputs and 1 outputs",
        ),
        pytest.param(lambda d, m: [str(m), "--method", "magic"], "--method must be one of", marks=SLOW),
        pytest.param(
            lambda d, m: [str(m), "--result-file", str(d / "r.txt")],
            "--result-file needs exactly one property",
            marks=SLOW,
        ),
        (lambda d, m: [str(m), "--timeout", "-3"], "--timeout"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, safe_model, make_args, expected):
    (tmp_path / "junk.onnx").write_bytes(b"\x00garbage")
    (tmp_path / "model.txt").write_text("x")
    (tmp_path / "bad.vnnlib").write_text(BAD_VNNLIB)
    (tmp_path / "small.vnnlib").write_text(BAD_VNNLIB.replace("X_3", "0"))
    proc = _cli("check", *make_args(tmp_path, safe_model))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "r.txt").exists()


def test_rate_only_with_count_as_bounds_in_table_and_json(up_model, monkeypatch):
    """Before: no column in the table and ``{"unsafe": 0.0, "safe": 0.0, "undecided": 1.0}`` in the JSON."""
    monkeypatch.chdir(up_model.parent)
    plain = runner.invoke(app, ["check", up_model.name, "--method", "split", "--json"])
    doc = json.loads(plain.stdout)
    assert doc["model"] == "up.onnx" and all(r["violation_rate"] is None for r in doc["results"])
    assert "violation rate" not in runner.invoke(app, ["check", up_model.name, "--method", "split"]).stdout
    args = [
        "check",
        up_model.name,
        "-p",
        str(THETA_UP),
        "--method",
        "split",
        "--count",
        "--count-timeout",
        "5",
    ]
    counted = json.loads(runner.invoke(app, [*args, "--json"]).stdout)["results"][0]
    assert counted["status"] == "sat"
    rate = counted["violation_rate"]
    assert rate["method"] in ("exact-split", "estimate") and rate["violated"] > 0 and rate["budget_s"] == 5.0
    assert rate["violated"] + rate["holds"] + rate["undecided"] == pytest.approx(1.0)
    table = runner.invoke(app, args)
    assert table.exit_code == 1 and "violation" in table.stdout and "holds ≥" in table.stdout
