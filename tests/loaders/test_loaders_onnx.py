"""ONNX loader == onnxruntime on random inputs, for every supported construct; clear errors otherwise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from nets import SHARED, export_torch_onnx, random_network, torch_mlp
from onnx import TensorProto, helper, numpy_helper

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx


def _save(tmp_path: Path, nodes, inits, in_shape, out_shape, name="m.onnx", opset=13) -> Path:
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_shape)],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
        initializer=[numpy_helper.from_array(np.asarray(v, dtype=np.float32), k) for k, v in inits.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    path = tmp_path / name
    onnx.save(model, str(path))
    return path


def _assert_matches_runtime(path: Path, n_in: int, seed: int = 0) -> None:
    model = load_model(path)
    x = np.random.default_rng(seed).uniform(-1, 1, (32, n_in))
    ours = model.network.forward(x)
    ref = model.runtime(x)
    np.testing.assert_allclose(ours, ref, atol=1e-5, rtol=1e-5)


def test_gemm_all_attributes(tmp_path, rng):
    W1 = rng.normal(size=(6, 4))  # transB=1: B is (out, in)
    A2 = rng.normal(size=(6, 3))  # transB=0: B is (in, out)
    nodes = [
        helper.make_node("Gemm", ["x", "W1", "b1"], ["z1"], transB=1, alpha=0.5, beta=2.0, name="g1"),
        helper.make_node("Relu", ["z1"], ["h1"]),
        helper.make_node("Gemm", ["h1", "A2", "b2"], ["y"], alpha=1.5, name="g2"),
    ]
    path = _save(
        tmp_path,
        nodes,
        {"W1": W1, "b1": rng.normal(size=6), "A2": A2, "b2": rng.normal(size=3)},
        ["N", 4],
        ["N", 3],
    )
    _assert_matches_runtime(path, 4)
    assert load_model(path).network.describe() == "4-6-3"


def test_gemm_trans_a(tmp_path, rng):
    nodes = [
        helper.make_node("Transpose", ["x"], ["xt"], perm=[1, 0]),
        helper.make_node("Gemm", ["xt", "W", "b"], ["y"], transA=1, transB=1),
    ]
    path = _save(tmp_path, nodes, {"W": rng.normal(size=(3, 4)), "b": rng.normal(size=3)}, [1, 4], [1, 3])
    _assert_matches_runtime(path, 4)


def test_matmul_add_sub_mul_div_chain_is_folded(tmp_path, rng):
    nodes = [
        helper.make_node("Sub", ["x", "mean"], ["c"]),
        helper.make_node("Div", ["c", "std"], ["n"]),
        helper.make_node("MatMul", ["n", "W1"], ["m1"]),
        helper.make_node("Add", ["m1", "b1"], ["z1"]),
        helper.make_node("Mul", ["z1", "s"], ["z1s"]),
        helper.make_node("Relu", ["z1s"], ["h1"]),
        helper.make_node("Identity", ["h1"], ["h1i"]),
        helper.make_node("MatMul", ["h1i", "W2"], ["m2"]),
        helper.make_node("Add", ["b2", "m2"], ["y"]),
    ]
    inits = {
        "mean": rng.normal(size=16),
        "std": rng.uniform(0.5, 2, 16),
        "W1": rng.normal(size=(16, 8)),
        "b1": rng.normal(size=8),
        "s": np.float32(1.7),
        "W2": rng.normal(size=(8, 5)),
        "b2": rng.normal(size=5),
    }
    path = _save(tmp_path, nodes, inits, ["N", 16], ["N", 5])
    _assert_matches_runtime(path, 16)
    assert load_model(path).network.describe() == "16-8-5"  # Sub/Div/MatMul/Add/Mul folded into one layer


@pytest.mark.parametrize("in_shape", [[16], [1, 16], ["batch", 16], [1, 1, 1, 16]])
def test_input_shapes(tmp_path, rng, in_shape):
    nodes = [
        helper.make_node("Flatten", ["x"], ["f"], axis=0 if len(in_shape) == 1 else 1),
        helper.make_node("Gemm", ["f", "W", "b"], ["z"], transB=1),
        helper.make_node("Relu", ["z"], ["h"]),
        helper.make_node(
            "Constant", [], ["shape"], value=numpy_helper.from_array(np.array([-1, 5], dtype=np.int64))
        ),
        helper.make_node("Gemm", ["h", "W2", "b2"], ["o"], transB=1),
        helper.make_node("Reshape", ["o", "shape"], ["y"]),
    ]
    inits = {
        "W": rng.normal(size=(7, 16)),
        "b": rng.normal(size=7),
        "W2": rng.normal(size=(5, 7)),
        "b2": rng.normal(size=5),
    }
    path = _save(tmp_path, nodes, inits, in_shape, [1, 5])
    _assert_matches_runtime(path, 16)


def test_torch_exported_mlp_dynamic_batch(tmp_path):
    path = export_torch_onnx(torch_mlp([16, 64, 64, 5], seed=1), tmp_path / "t.onnx", 16)
    _assert_matches_runtime(path, 16)


def test_save_onnx_round_trip(tmp_path, rng):
    net = random_network(rng, [16, 12, 9, 5])
    path = tmp_path / "net.onnx"
    save_onnx(net, path)
    model = load_model(path)
    x = rng.uniform(0, 1, (20, 16))
    np.testing.assert_allclose(model.runtime(x), net.forward(x), atol=1e-5)
    np.testing.assert_allclose(model.network.forward(x), net.forward(x), atol=1e-5)


def test_network_ending_in_relu(tmp_path, rng):
    nodes = [helper.make_node("MatMul", ["x", "W"], ["z"]), helper.make_node("Relu", ["z"], ["y"])]
    path = _save(tmp_path, nodes, {"W": rng.normal(size=(3, 2))}, [1, 3], [1, 2])
    _assert_matches_runtime(path, 3)


def test_all_unsupported_ops_listed_at_once(tmp_path, rng):
    nodes = [
        helper.make_node("Gemm", ["x", "W", "b"], ["z"], transB=1),
        helper.make_node("Sigmoid", ["z"], ["s"], name="act1"),
        helper.make_node("Tanh", ["s"], ["y"], name="act2"),
    ]
    path = _save(tmp_path, nodes, {"W": rng.normal(size=(3, 4)), "b": np.zeros(3)}, [1, 4], [1, 3])
    with pytest.raises(UnsupportedLayerError) as err:
        load_model(path)
    msg = str(err.value)
    assert "Sigmoid (act1)" in msg and "Tanh (act2)" in msg and str(path) in msg


def test_skip_connection_is_carried_through_the_relu(tmp_path, rng):
    nodes = [
        helper.make_node("Gemm", ["x", "W", "b"], ["z"], transB=1),
        helper.make_node("Relu", ["z"], ["h"]),
        helper.make_node("Add", ["h", "z"], ["y"], name="skip"),
    ]
    path = _save(tmp_path, nodes, {"W": rng.normal(size=(4, 4)), "b": np.zeros(4)}, [1, 4], [1, 4])
    _assert_matches_runtime(path, 4)
    assert load_model(path).network.describe() == "4-12-4"  # z carried as relu(z) - relu(-z)


def test_nonlinear_product_rejected(tmp_path):
    nodes = [helper.make_node("Mul", ["x", "x"], ["y"], name="square")]
    path = _save(tmp_path, nodes, {}, [1, 4], [1, 4])
    with pytest.raises(ModelLoadError, match="not linear"):
        load_model(path)


def _huge_input(model) -> None:
    model.graph.input[0].type.tensor_type.shape.dim[0].dim_value = 2**62  # 2**66 elements: int64 wraps


def _seven_outputs(model) -> None:
    model.graph.output[0].type.tensor_type.shape.dim[1].dim_value = 7  # the graph computes 5 scores


@pytest.mark.parametrize(
    "edit, match",
    [
        (_huge_input, "too large"),
        (_seven_outputs, r"declared with shape \(N, 7\) but computes shape \(1, 5\)"),
    ],
    ids=["input-too-large", "output-not-computed"],
)
def test_declared_shapes_that_cannot_be_verified_are_refused(tmp_path, edit, match):
    path = tmp_path / "m.onnx"
    save_onnx(random_network(np.random.default_rng(0), [16, 8, 5]), path)
    model = onnx.load(str(path))
    edit(model)
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match=match):
        load_model(path)


def test_external_weights_are_refused_with_the_fix(tmp_path):
    path = tmp_path / "m.onnx"
    save_onnx(random_network(np.random.default_rng(0), [16, 8, 5]), path)
    model = onnx.load(str(path))
    onnx.save(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True, size_threshold=0)
    with pytest.raises(ModelLoadError, match="external data file.*save_as_external_data=False"):
        load_model(path)


def test_garbage_file(tmp_path):
    path = tmp_path / "bad.onnx"
    path.write_bytes(b"this is not a protobuf \x00\x01\x02")
    with pytest.raises(ModelLoadError, match="bad.onnx"):
        load_model(path)


@pytest.mark.skipif(not (SHARED / "acasxu").is_dir(), reason="shared benchmarks not available")
def test_acasxu_old_ir_initializers_as_inputs():
    path = SHARED / "acasxu" / "onnx" / "ACASXU_run2a_1_1_batch_2000.onnx"
    model = load_model(path)
    assert model.network.describe() == "5-50-50-50-50-50-50-5"
    _assert_matches_runtime(path, 5)


@pytest.mark.skipif(not (SHARED / "test").is_dir(), reason="shared benchmarks not available")
@pytest.mark.parametrize("name", ["test_nano", "test_tiny", "test_small", "test_sat", "test_unsat"])
def test_vnncomp_test_networks(name):
    _assert_matches_runtime(
        SHARED / "test" / f"{name}.onnx", load_model(SHARED / "test" / f"{name}.onnx").network.input_dim
    )
