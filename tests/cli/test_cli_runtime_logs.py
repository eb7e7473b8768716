"""onnxruntime's own log lines never reach stderr: a failing ``check`` writes its one ``error:`` line only.

Both models below load (the translation and onnxruntime agree), yet make onnxruntime log: one lists an
initializer among the graph inputs and keeps an unused one (warnings at session creation); the other fixes
its batch to 1 in a Reshape under a dynamic ``N`` input, so the batched run that replay tries first fails
(an ERROR line, printed even at log severity 3) before it falls back to one row at a time.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

THETA_UP = Path(__file__).resolve().parents[2] / "properties" / "theta_up.vnnlib"


def _save(path: Path, nodes, inputs, inits) -> Path:
    import onnx
    from onnx import TensorProto, helper

    out = [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 5])]
    graph = helper.make_graph(nodes, "g", inputs, out, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 7
    onnx.save(model, path)
    return path


def _shadowed_initializer(path: Path) -> Path:
    from onnx import TensorProto, helper, numpy_helper

    W = numpy_helper.from_array(np.random.default_rng(0).normal(size=(16, 5)).astype(np.float32), "W")
    b = numpy_helper.from_array(np.zeros(5, np.float32), "b")
    unused = numpy_helper.from_array(np.zeros(3, np.float32), "unused")
    nodes = [helper.make_node("MatMul", ["x", "W"], ["xw"]), helper.make_node("Add", ["xw", "b"], ["y"])]
    inputs = [
        helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 16]),
        helper.make_tensor_value_info("b", TensorProto.FLOAT, [5]),  # an input an initializer shadows
    ]
    return _save(path, nodes, inputs, [W, b, unused])


def _batch_fixed_by_reshape(path: Path) -> Path:
    from onnx import TensorProto, helper, numpy_helper

    W = numpy_helper.from_array(np.random.default_rng(0).normal(size=(5, 16)).astype(np.float32), "W")
    b = numpy_helper.from_array(np.zeros(5, np.float32), "b")
    shape = numpy_helper.from_array(np.array([1, 16], np.int64), "shape")
    nodes = [
        helper.make_node("Reshape", ["x", "shape"], ["r"]),
        helper.make_node("Gemm", ["r", "W", "b"], ["y"], transB=1),
    ]
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 16])]
    return _save(path, nodes, inputs, [W, b, shape])


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "colonverify", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    "make", [pytest.param(_shadowed_initializer, marks=pytest.mark.slow), _batch_fixed_by_reshape]
)
def test_one_error_line_and_no_runtime_log(tmp_path, make):
    model = make(tmp_path / "model.onnx")
    four = tmp_path / "four.vnnlib"  # fits the inputs, not the outputs: refused after the model loaded
    text = THETA_UP.read_text().replace("(declare-const Y_4 Real)\n", "").replace("(assert (<= Y_4 Y_1))", "")
    four.write_text(text)
    proc = _cli("check", str(model), "-p", str(four), "--method", "split")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "4 outputs" in lines[0]
    ok = _cli("check", str(model), "-p", str(THETA_UP), "--method", "split")
    assert ok.returncode in (0, 1) and ok.stderr == "", ok.stderr  # a verdict, and nothing on stderr
