"""Every operator the ONNX loader claims, against onnxruntime; exact dtype semantics; clear refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from colonverify.errors import ModelLoadError
from colonverify.loaders import load_model
from colonverify.loaders.onnx import _RULES, VARIABLE_OPS

N_IN = 6


def _init(name: str, value, dtype=np.float32):
    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def _model(
    tmp_path: Path, nodes, inits, in_shape=(1, N_IN), out_shape=None, opset=17, in_type=TensorProto.FLOAT
):
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", in_type, list(in_shape))],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    path = tmp_path / "m.onnx"
    onnx.save(model, str(path))
    return path


def _agrees(path: Path, n_in: int = N_IN, seed: int = 0) -> None:
    model = load_model(path)  # the self-check runs here too
    x = np.random.default_rng(seed).uniform(-2, 2, (64, n_in)).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(model.network.forward(x), model.runtime(x), rtol=1e-5, atol=1e-5)


def _dense(rng, name: str, n_out: int, n_in: int, src: str, dst: str):
    return (
        [helper.make_node("Gemm", [src, f"{name}W", f"{name}b"], [dst], transB=1)],
        [_init(f"{name}W", rng.normal(size=(n_out, n_in))), _init(f"{name}b", rng.normal(size=n_out))],
    )


def _case(op: str, rng):
    """A graph exercising ``op`` on an input-dependent tensor: (nodes, inits, input shape)."""
    nodes, inits = _dense(rng, "a", 8, N_IN, "x", "z")
    shape = (1, N_IN)
    width = 8
    i64 = np.int64
    if op in ("Gemm", "Identity"):
        nodes.append(helper.make_node("Identity", ["z"], ["t"]))
    elif op == "MatMul":
        nodes.append(helper.make_node("MatMul", ["c", "z"], ["t0"]))
        nodes.append(helper.make_node("MatMul", ["t0", "m"], ["t"]))
        inits += [_init("c", rng.normal(size=(1, 1))), _init("m", rng.normal(size=(8, 8)))]
    elif op in ("Add", "Sub", "Mul", "Div"):
        nodes.append(helper.make_node(op, ["z", "k"], ["t0"]))
        nodes.append(helper.make_node(op, ["k", "t0"] if op != "Div" else ["t0", "k"], ["t1"]))
        nodes.append(helper.make_node("Add" if op != "Mul" else "Sub", ["t1", "z"], ["t"]))
        inits.append(_init("k", rng.uniform(0.5, 2.0, size=8)))
    elif op == "Neg":
        nodes.append(helper.make_node("Neg", ["z"], ["t"]))
    elif op == "Sum":
        nodes.append(helper.make_node("Sum", ["z", "k", "z"], ["t"]))
        inits.append(_init("k", rng.normal(size=8)))
    elif op == "Relu":
        nodes.append(helper.make_node("Relu", ["z"], ["t"]))
    elif op == "LeakyRelu":
        nodes.append(helper.make_node("LeakyRelu", ["z"], ["t"], alpha=0.0))
    elif op == "Clip":
        nodes.append(helper.make_node("Clip", ["z", "zero"], ["t"]))
        inits.append(_init("zero", 0.0))
    elif op == "Max":
        nodes.append(helper.make_node("Max", ["z", "zero"], ["t"]))
        inits.append(_init("zero", np.zeros(8)))
    elif op == "Flatten":
        nodes.append(helper.make_node("Flatten", ["z"], ["t"], axis=1))
    elif op == "Reshape":
        nodes.append(helper.make_node("Reshape", ["z", "s"], ["t0"]))
        nodes.append(helper.make_node("Reshape", ["t0", "s2"], ["t"]))
        inits += [_init("s", [2, 0, 4], i64), _init("s2", [1, -1], i64)]
        nodes.insert(1, helper.make_node("Reshape", ["z", "s0"], ["z3"]))
        nodes[2] = helper.make_node("Reshape", ["z3", "s"], ["t0"])
        inits.append(_init("s0", [2, 1, 4], i64))
    elif op == "Dropout":
        nodes.append(helper.make_node("Dropout", ["z", "r", "mode"], ["t"]))
        inits += [_init("r", 0.5), _init("mode", False, np.bool_)]
    elif op == "Transpose":
        nodes.append(helper.make_node("Transpose", ["z"], ["t0"], perm=[1, 0]))
        nodes.append(helper.make_node("Transpose", ["t0"], ["t"]))
    elif op in ("Squeeze", "Unsqueeze"):
        nodes.append(helper.make_node("Unsqueeze", ["z", "ax"], ["t0"]))
        nodes.append(helper.make_node("Squeeze", ["t0", "ax"], ["t"]))
        inits.append(_init("ax", [-1], i64))
    elif op == "Expand":
        nodes.append(helper.make_node("Slice", ["z", "s0", "s1", "s2"], ["z1"]))
        nodes.append(helper.make_node("Expand", ["z1", "shp"], ["t"]))
        inits += [
            _init("s0", [0], i64),
            _init("s1", [1], i64),
            _init("s2", [1], i64),
            _init("shp", [1, 8], i64),
        ]
    elif op == "Gather":
        nodes.append(helper.make_node("Gather", ["z", "idx"], ["t"], axis=1))
        inits.append(_init("idx", [7, 0, -1, 3, 3, 2], i64))
        width = 6
    elif op == "Concat":
        nodes.append(helper.make_node("Concat", ["z", "k", "z"], ["t"], axis=-1))
        inits.append(_init("k", rng.normal(size=(1, 3))))
        width = 19
    elif op == "Slice":
        nodes.append(helper.make_node("Slice", ["z", "st", "en", "ax", "sp"], ["t"]))
        inits += [
            _init("st", [-2], i64),
            _init("en", [-100], i64),
            _init("ax", [1], i64),
            _init("sp", [-2], i64),
        ]
        width = 4
    elif op == "Cast":
        nodes.append(helper.make_node("Cast", ["z"], ["z64"], to=TensorProto.DOUBLE))
        nodes.append(helper.make_node("Cast", ["z64"], ["t"], to=TensorProto.FLOAT))
    elif op in ("Shape", "Size"):
        nodes.append(helper.make_node("Shape", ["z"], ["sh"]))
        nodes.append(helper.make_node("Size", ["z"], ["sz"]))
        nodes.append(helper.make_node("Unsqueeze", ["sz", "zero"], ["sz1"]))
        nodes.append(helper.make_node("Concat", ["one", "sz1"], ["target"], axis=0))
        nodes.append(helper.make_node("Reshape", ["z", "target"], ["t"]))
        inits += [_init("one", [1], i64), _init("zero", [0], i64)]
    elif op == "BatchNormalization":
        nodes.append(
            helper.make_node("BatchNormalization", ["z", "sc", "bi", "mu", "var"], ["t"], epsilon=1e-3)
        )
        inits += [
            _init("sc", rng.normal(size=8)),
            _init("bi", rng.normal(size=8)),
            _init("mu", rng.normal(size=8)),
            _init("var", rng.uniform(0.1, 2.0, size=8)),
        ]
    elif op in ("ReduceSum", "ReduceMean"):  # a dueling head: z - mean(z) per group of 4
        nodes.append(helper.make_node("Reshape", ["z", "s3"], ["z3"]))
        if op == "ReduceSum":  # opset 13+: the axes as input 1
            nodes.append(helper.make_node("ReduceSum", ["z3", "ax"], ["m"], keepdims=1))
            inits.append(_init("ax", [2], i64))
        else:  # before opset 18: the axes as an attribute
            nodes.append(helper.make_node("ReduceMean", ["z3"], ["m"], axes=[-1], keepdims=1))
        nodes.append(helper.make_node("Sub", ["z3", "m"], ["d"]))
        nodes.append(helper.make_node("Reshape", ["d", "s2"], ["t"]))
        inits += [_init("s3", [1, 2, 4], i64), _init("s2", [1, 8], i64)]
    else:
        raise AssertionError(f"no test case for {op}")
    more, w = _dense(rng, "o", 3, width, "h", "y")
    flat = [helper.make_node("Flatten", ["t"], ["tf"], axis=1), helper.make_node("Relu", ["tf"], ["h"])]
    return nodes + flat + more, inits + w, shape


@pytest.mark.parametrize("op", sorted(VARIABLE_OPS))
def test_every_claimed_operator_matches_onnxruntime(tmp_path, op):
    rng = np.random.default_rng(abs(hash(op)) % 2**32)
    nodes, inits, shape = _case(op, rng)
    _agrees(_model(tmp_path, nodes, inits, shape))


def test_cast_to_integer_in_a_constant_truncates_like_onnxruntime(tmp_path, rng):
    # bias = Cast(Cast(-0.7 -> INT64) -> FLOAT) is 0 in onnxruntime, not -0.7
    nodes = [
        helper.make_node("Cast", ["b"], ["bi"], to=TensorProto.INT64),
        helper.make_node("Cast", ["bi"], ["bf"], to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["x", "W"], ["z"]),
        helper.make_node("Add", ["z", "bf"], ["y"]),
    ]
    path = _model(tmp_path, nodes, [_init("W", rng.normal(size=(N_IN, 2))), _init("b", [-0.7, 1.7])])
    model = load_model(path)
    np.testing.assert_allclose(model.network.layers[-1].b, [0.0, 1.0])
    _agrees(path)


def test_constants_are_folded_by_onnxruntime_itself(tmp_path, rng):
    """(Tanh(c) - 1) * 2^16: onnxruntime's float32 Tanh(8.470603) is 1.0000001, numpy's (the ONNX reference
    evaluator's) 0.99999988; the scale makes the last bit worth 0.016 of bias. The folded bias is the
    runtime's."""
    c = np.float32(8.470603)
    nodes = [
        helper.make_node("Tanh", ["c"], ["t"]),
        helper.make_node("Sub", ["t", "one"], ["d"]),
        helper.make_node("Mul", ["d", "scale"], ["bias"]),
        helper.make_node("MatMul", ["x", "W"], ["z"]),
        helper.make_node("Add", ["z", "bias"], ["y"]),
    ]
    inits = [
        _init("c", [c]),
        _init("one", [1.0]),
        _init("scale", [2.0**16]),
        _init("W", rng.normal(size=(N_IN, 1))),
    ]
    path = _model(tmp_path, nodes, inits)
    model = load_model(path)
    t = model.runtime(np.zeros((1, N_IN)))[0, 0]  # the output at x = 0 is the bias
    assert t == pytest.approx((np.float32(1.0000001) - np.float32(1.0)) * 2.0**16, rel=1e-6)
    assert model.network.layers[-1].b[0] == t
    _agrees(path)


def test_dropout_in_training_mode_is_refused(tmp_path, rng):
    nodes = [
        helper.make_node("Dropout", ["x", "r", "mode"], ["d"], name="drop"),
        helper.make_node("MatMul", ["d", "W"], ["y"]),
    ]
    inits = [_init("W", rng.normal(size=(N_IN, 2))), _init("r", 0.5), _init("mode", True, np.bool_)]
    with pytest.raises(ModelLoadError, match="training_mode"):
        load_model(_model(tmp_path, nodes, inits))


@pytest.mark.parametrize(
    "in_type", [TensorProto.INT64, TensorProto.INT32, TensorProto.FLOAT16, TensorProto.BFLOAT16]
)
def test_non_float_inputs_are_refused(tmp_path, rng, in_type):
    nodes = [
        helper.make_node("Cast", ["x"], ["xf"], to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["xf", "W"], ["y"]),
    ]
    with pytest.raises(ModelLoadError, match="float32"):
        load_model(_model(tmp_path, nodes, [_init("W", rng.normal(size=(N_IN, 2)))], in_type=in_type))


def test_computing_in_float16_is_refused(tmp_path, rng):
    nodes = [
        helper.make_node("Cast", ["x"], ["xh"], to=TensorProto.FLOAT16),
        helper.make_node("Cast", ["xh"], ["xf"], to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["xf", "W"], ["y"]),
    ]
    with pytest.raises(ModelLoadError, match="float16"):
        load_model(_model(tmp_path, nodes, [_init("W", rng.normal(size=(N_IN, 2)))]))


@pytest.mark.parametrize(
    ("node", "match"),
    [
        (helper.make_node("LeakyRelu", ["x"], ["a"], alpha=0.1), "LeakyRelu"),
        (helper.make_node("Clip", ["x", "lo", "hi"], ["a"]), "Clip"),
        (helper.make_node("Max", ["x", "hi"], ["a"]), "Max"),
    ],
)
def test_relu_lookalikes_are_refused(tmp_path, rng, node, match):
    nodes = [node, helper.make_node("MatMul", ["a", "W"], ["y"])]
    inits = [_init("W", rng.normal(size=(N_IN, 2))), _init("lo", 0.0), _init("hi", 6.0)]
    with pytest.raises(ModelLoadError, match=match):
        load_model(_model(tmp_path, nodes, inits))


def test_skip_connections_and_branches_are_carried_through_relus(tmp_path, rng):
    a, wa = _dense(rng, "a", 6, N_IN, "x", "z")
    b, wb = _dense(rng, "b", 6, 6, "h", "z2")
    nodes = a + [helper.make_node("Relu", ["z"], ["h"])] + b
    nodes += [
        helper.make_node("Relu", ["z2"], ["h2"]),
        helper.make_node("Add", ["h2", "z"], ["s"]),  # pre-activation from two layers back
        helper.make_node("Add", ["s", "x"], ["s2"]),  # and the raw input
        helper.make_node("MatMul", ["s2", "W"], ["y"]),
    ]
    path = _model(tmp_path, nodes, wa + wb + [_init("W", rng.normal(size=(6, 3)))])
    _agrees(path)


def test_self_check_refuses_a_translation_that_differs_from_the_runtime(tmp_path, rng, monkeypatch):
    from colonverify.loaders import affine

    path = _model(
        tmp_path,
        [helper.make_node("Neg", ["x"], ["n"]), helper.make_node("MatMul", ["n", "W"], ["y"])],
        [_init("W", rng.normal(size=(N_IN, 2)))],
    )
    monkeypatch.setattr(affine.AffineTracer, "neg", lambda self, x: x)  # a translation bug: Neg ignored
    with pytest.raises(ModelLoadError, match="self-check failed"):
        load_model(path)


def test_model_that_onnxruntime_cannot_run_is_a_load_error(tmp_path, rng):
    # the translation is fine but the declared output type contradicts the graph: onnxruntime refuses it
    nodes = [helper.make_node("MatMul", ["x", "W"], ["y"])]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, N_IN])],
        [helper.make_tensor_value_info("y", TensorProto.DOUBLE, [1, 2])],
        initializer=[_init("W", rng.normal(size=(N_IN, 2)))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "bad.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match="onnxruntime"):
        load_model(path)


def test_every_variable_operator_has_exactly_one_rule() -> None:
    """The converter's table of per-operator rules covers ``VARIABLE_OPS`` and nothing else."""
    assert set(_RULES) == VARIABLE_OPS


# ---- constructs a red-team pass translated wrongly (each a wrong holds with a sliver counterexample) ----
def _through(rng, construct, inits, width=8):
    """x -> Gemm -> z (1, 8) -> ``construct`` -> t -> Flatten -> Relu -> Gemm -> y."""
    nodes, w0 = _dense(rng, "a", 8, N_IN, "x", "z")
    more, w1 = _dense(rng, "o", 3, width, "h", "y")
    flat = [helper.make_node("Flatten", ["t"], ["tf"], axis=1), helper.make_node("Relu", ["tf"], ["h"])]
    return nodes + construct + flat + more, w0 + inits + w1


_D = N_IN + 1  # the first layer's stack depth (offset + one coefficient per input)
_CONSTRUCTS = {
    # a negative step's start below -n is clamped to 0 (one element), not to "before the first"
    "slice_negative_step": ([
        helper.make_node("Slice", ["z", "st", "en", "ax", "sp"], ["t"]),
    ], [_init("st", [-10], np.int64), _init("en", [-100], np.int64), _init("ax", [1], np.int64),
        _init("sp", [-1], np.int64)], 1),
    # a 1-D operand times a 3-D one: (k,) @ (2, k, 3) is (2, 3)
    "matmul_1d_by_3d": ([
        helper.make_node("Reshape", ["z", "s8"], ["z8"]),
        helper.make_node("MatMul", ["z8", "w3"], ["t0"]),
        helper.make_node("Transpose", ["t0"], ["t1"], perm=[1, 0]),
        helper.make_node("Reshape", ["t1", "s16"], ["t"]),
    ], [_init("s8", [8], np.int64), _init("w3", np.arange(48).reshape(2, 8, 3) / 48.0),
        _init("s16", [1, 6], np.int64)], 6),
    # broadcasting to a higher rank whose new leading size equals the stack's depth
    "add_to_higher_rank": ([
        helper.make_node("Add", ["z", "zeros"], ["t0"]),
        helper.make_node("Slice", ["t0", "three", "four", "zero"], ["t"]),
    ], [_init("zeros", np.zeros((_D, 1, 8))), _init("three", [3], np.int64), _init("four", [4], np.int64),
        _init("zero", [0], np.int64)], 8),
    "mul_to_higher_rank": ([
        helper.make_node("Mul", ["z", "ones"], ["t0"]),
        helper.make_node("Slice", ["t0", "three", "four", "zero"], ["t"]),
    ], [_init("ones", np.ones((_D, 1, 8))), _init("three", [3], np.int64), _init("four", [4], np.int64),
        _init("zero", [0], np.int64)], 8),
    "expand_to_higher_rank": ([
        helper.make_node("Expand", ["z", "shp"], ["t0"]),
        helper.make_node("Slice", ["t0", "three", "four", "zero"], ["t"]),
    ], [_init("shp", [_D, 1, 8], np.int64), _init("three", [3], np.int64), _init("four", [4], np.int64),
        _init("zero", [0], np.int64)], 8),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(_CONSTRUCTS))
def test_shape_semantics_match_onnxruntime(tmp_path, name):
    construct, inits, width = _CONSTRUCTS[name]
    nodes, all_inits = _through(np.random.default_rng(3), construct, inits, width)
    _agrees(_model(tmp_path, nodes, all_inits))


def test_a_shape_used_as_a_value_is_refused(tmp_path):
    """Shape(z)[0] is the batch: 1 in the translation, N at deployment (or onnxruntime's folding of a declared
    value_info): only a Reshape/Expand target may use it."""
    construct = [
        helper.make_node("Shape", ["z"], ["sh"]),
        helper.make_node("Gather", ["sh", "zero"], ["n"]),
        helper.make_node("Cast", ["n"], ["nf"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["z", "nf"], ["t"]),
    ]
    nodes, inits = _through(np.random.default_rng(3), construct, [_init("zero", 0, np.int64)])
    with pytest.raises(ModelLoadError, match="uses the shape of an input-dependent tensor"):
        load_model(_model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3]))


def test_a_random_operator_inside_a_branch_is_refused(tmp_path):
    then = helper.make_graph(
        [helper.make_node("RandomUniform", [], ["r"], shape=[1, 8], seed=1.0)],
        "then", [], [helper.make_tensor_value_info("r", TensorProto.FLOAT, [1, 8])],
    )  # fmt: skip
    other = helper.make_graph(
        [helper.make_node("Identity", ["k"], ["r2"])],
        "else", [], [helper.make_tensor_value_info("r2", TensorProto.FLOAT, [1, 8])],
    )  # fmt: skip
    construct = [
        helper.make_node("If", ["yes"], ["noise"], then_branch=then, else_branch=other),
        helper.make_node("Add", ["z", "noise"], ["t"]),
    ]
    inits = [_init("yes", True, np.bool_), _init("k", np.zeros((1, 8)))]
    nodes, all_inits = _through(np.random.default_rng(3), construct, inits)
    with pytest.raises(ModelLoadError, match="random operators"):
        load_model(_model(tmp_path, nodes, all_inits))


def test_a_function_with_attribute_defaults_is_refused(tmp_path):
    """onnx's inliner drops a default that a call omits (Gemm beta=@b with b=0 becomes beta=1)."""
    ref = helper.make_attribute_ref("beta", onnx.AttributeProto.FLOAT)
    ref.ref_attr_name = "b"
    gemm = helper.make_node("Gemm", ["X", "W", "C"], ["Y"])
    gemm.attribute.append(ref)
    fn = helper.make_function("my", "F", ["X", "W", "C"], ["Y"], [gemm], [helper.make_opsetid("", 17)])
    fn.attribute_proto.append(helper.make_attribute("b", 0.0))
    rng = np.random.default_rng(0)
    graph = helper.make_graph(
        [helper.make_node("F", ["x", "W", "C"], ["y"], domain="my")],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, N_IN])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3])],
        initializer=[_init("W", rng.normal(size=(N_IN, 3))), _init("C", np.ones(3))],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("my", 1)], functions=[fn]
    )
    model.ir_version = 9
    path = tmp_path / "m.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match="attribute defaults"):
        load_model(path)


def test_a_batch_shaped_constant_is_fine_elementwise_but_not_reduced(tmp_path):
    """ConstantOfShape(Shape(z)) is one value per element: z + it is right for every row at any batch size,
    but its sum over the batch is N times the one-row sum."""
    grow = [
        helper.make_node("Shape", ["z"], ["sh"]),
        helper.make_node("ConstantOfShape", ["sh"], ["c"], value=_init("v", [0.25])),
    ]
    fine = [*grow, helper.make_node("Add", ["z", "c"], ["t"])]
    nodes, inits = _through(np.random.default_rng(3), fine, [])
    _agrees(_model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3]))
    reduced = [
        *grow,
        helper.make_node("ReduceSum", ["c"], ["s"], keepdims=0),
        helper.make_node("Mul", ["z", "s"], ["t"]),
    ]
    nodes, inits = _through(np.random.default_rng(3), reduced, [])
    with pytest.raises(ModelLoadError, match="uses the shape of an input-dependent tensor"):
        load_model(_model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3]))


def test_the_constants_run_exposes_no_input_dependent_tensor(tmp_path):
    """onnxruntime folds the constants in a copy of the model whose extra outputs are the constant nodes'
    alone: an input-dependent tensor exposed there (with a declared value_info) could run otherwise than in
    the deployed session."""
    from colonverify.loaders.onnx import _Converter

    construct = [helper.make_node("Identity", ["z"], ["zi"]), helper.make_node("Relu", ["zi"], ["t"])]
    nodes, inits = _through(np.random.default_rng(3), construct, [])
    path = _model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3])
    conv = _Converter(str(path), onnx.load(str(path)))
    conv.run()
    assert {"x", "z", "zi", "t", "y"} <= conv._variable_names()


def test_a_branch_chosen_by_the_batch_size_is_refused(tmp_path):
    then = helper.make_graph(
        [helper.make_node("Identity", ["one8"], ["r"])], "then", [],
        [helper.make_tensor_value_info("r", TensorProto.FLOAT, [1, 8])],
    )  # fmt: skip
    other = helper.make_graph(
        [helper.make_node("Identity", ["two8"], ["r2"])], "else", [],
        [helper.make_tensor_value_info("r2", TensorProto.FLOAT, [1, 8])],
    )  # fmt: skip
    construct = [
        helper.make_node("Shape", ["z"], ["sh"]),
        helper.make_node("Gather", ["sh", "zero"], ["n"]),
        helper.make_node("Equal", ["n", "one"], ["single"]),
        helper.make_node("If", ["single"], ["scale"], then_branch=then, else_branch=other),
        helper.make_node("Mul", ["z", "scale"], ["t"]),
    ]
    inits = [_init("zero", 0, np.int64), _init("one", 1, np.int64), _init("one8", np.ones((1, 8))),
             _init("two8", 2 * np.ones((1, 8)))]  # fmt: skip
    nodes, all_inits = _through(np.random.default_rng(3), construct, inits)
    with pytest.raises(ModelLoadError, match="uses the shape of an input-dependent tensor"):
        load_model(_model(tmp_path, nodes, all_inits, in_shape=("N", N_IN), out_shape=["N", 3]))


def test_a_model_that_mixes_the_rows_of_a_batch_is_refused(tmp_path):
    """Gather(z, 0) on the batch axis gives every row row 0's scores: right for one input, not in a batch."""
    construct = [helper.make_node("Gather", ["z", "zero"], ["t"], axis=0)]
    nodes, inits = _through(np.random.default_rng(3), construct, [_init("zero", [0], np.int64)])
    with pytest.raises(ModelLoadError, match="one input's outputs depend on another input"):
        load_model(_model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3]))
    _agrees(_model(tmp_path, nodes, inits, in_shape=(1, N_IN)))  # a fixed batch of one: nothing to mix


def test_a_slice_past_the_batch_of_one_is_refused(tmp_path):
    """z[2:] on the batch axis is empty for one input (and for two) and holds rows in a batch of three,
    where a Concat can hand them another row's values: the translation never sees them."""
    construct = [helper.make_node("Slice", ["z", "two", "big", "zero"], ["t"])]
    inits = [_init("two", [2], np.int64), _init("big", [1 << 30], np.int64), _init("zero", [0], np.int64)]
    nodes, all_inits = _through(np.random.default_rng(3), construct, inits)
    with pytest.raises(ModelLoadError, match="has no elements"):
        load_model(_model(tmp_path, nodes, all_inits, in_shape=("N", N_IN), out_shape=["N", 3]))


def test_zeros_of_the_input_s_shape_may_be_concatenated(tmp_path):
    """cat([z, zeros_like(z)], 1), as torch.onnx.export writes it: one fill value, whatever the batch."""
    construct = [
        helper.make_node("Shape", ["z"], ["sh"]),
        helper.make_node("ConstantOfShape", ["sh"], ["c"], value=_init("v", [0.0])),
        helper.make_node("Concat", ["z", "c"], ["t"], axis=1),
    ]
    nodes, inits = _through(np.random.default_rng(3), construct, [], width=16)
    _agrees(_model(tmp_path, nodes, inits, in_shape=("N", N_IN), out_shape=["N", 3]))


def test_an_empty_constant_of_the_batch_s_shape_is_refused(tmp_path):
    """Slice(ConstantOfShape(Shape(z)), 2:) is empty for one input and holds rows in a batch of three."""
    construct = [
        helper.make_node("Shape", ["z"], ["sh"]),
        helper.make_node("ConstantOfShape", ["sh"], ["c"], value=_init("v", [1.0])),
        helper.make_node("Slice", ["c", "two", "big", "zero"], ["tail"]),
        helper.make_node("Concat", ["tail", "z"], ["t"], axis=0),
    ]
    inits = [_init("two", [2], np.int64), _init("big", [1 << 30], np.int64), _init("zero", [0], np.int64)]
    nodes, all_inits = _through(np.random.default_rng(3), construct, inits)
    with pytest.raises(ModelLoadError, match="has no elements"):
        load_model(_model(tmp_path, nodes, all_inits, in_shape=("N", N_IN), out_shape=["N", 3]))
