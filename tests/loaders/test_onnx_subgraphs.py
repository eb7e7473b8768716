"""Control flow, model-local functions and opset imports: read as onnxruntime runs them, or refused.

A subgraph (``If``/``Loop``/``Scan``) reads outer values by name, without listing them in ``node.input``.
Such a node on the input must be refused, never folded as a constant; a model-local function is inlined
and translated; a model whose opset imports onnxruntime might resolve differently is refused. The
input-dependent variants add a bump to the ``up`` score in a tiny region inside theta_up's box, away
from its centre and corners, so a loader that folds the node on a zero input hides the violation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from inprocess import run_main
from onnx import TensorProto, helper, numpy_helper
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders import load_model

ROOT = Path(__file__).resolve().parents[2]
THETA_UP = ROOT / "properties" / "theta_up.vnnlib"
N_IN, N_HIDDEN, N_OUT = 16, 16, 5
# The bump's region: x0 in (0.93, 0.94), x4 and x5 in (0.41, 0.42) (theta_up: x0..x3 in [0.8, 1],
# the rest in [0, 0.6]). Its peak, at the region's centre, is 4000 * 0.005 = 20 on y_up.
REGION = [(0, 0.93, 0.94), (4, 0.41, 0.42), (5, 0.41, 0.42)]
PEAK = np.array([0.935, 0.9, 0.9, 0.9, 0.415, 0.415] + [0.3] * 10)
runner = CliRunner()


def _init(name: str, value, dtype=np.float32) -> TensorProto:
    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def _const(name: str, value, dtype=np.float32) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=_init(name, value, dtype))


def _bump_nodes(x: str, out: str, p: str) -> list[onnx.NodeProto]:
    """``out (1, 5) = [0, 4000 * relu(min_k u_k), 0, 0, 0]``: a tent over REGION, from ReLU-network ops.

    ``u = x @ S + c`` holds ``x_i - lo`` and ``hi - x_i`` for each side; the minimum is folded in with
    ``min(a, b) = a - relu(a - b)``. Constants are ``Constant`` nodes so that the same body works in a
    subgraph and in a function.
    """
    k = 2 * len(REGION)
    S, c = np.zeros((N_IN, k)), np.zeros(k)
    for j, (i, lo, hi) in enumerate(REGION):
        S[i, 2 * j], c[2 * j] = 1.0, -lo
        S[i, 2 * j + 1], c[2 * j + 1] = -1.0, hi
    nodes = [_const(f"{p}S", S), _const(f"{p}c", c)]
    nodes += [
        helper.make_node("MatMul", [x, f"{p}S"], [f"{p}xs"]),
        helper.make_node("Add", [f"{p}xs", f"{p}c"], [f"{p}u"]),
    ]
    acc = None
    for j in range(k):
        sel = np.zeros((k, 1))
        sel[j, 0] = 1.0
        nodes += [_const(f"{p}e{j}", sel), helper.make_node("MatMul", [f"{p}u", f"{p}e{j}"], [f"{p}u{j}"])]
        if acc is None:
            acc = f"{p}u{j}"
            continue
        nodes += [
            helper.make_node("Sub", [acc, f"{p}u{j}"], [f"{p}d{j}"]),
            helper.make_node("Relu", [f"{p}d{j}"], [f"{p}r{j}"]),
            helper.make_node("Sub", [acc, f"{p}r{j}"], [f"{p}m{j}"]),
        ]
        acc = f"{p}m{j}"
    row = np.zeros((1, N_OUT))
    row[0, 1] = 4000.0
    nodes += [
        helper.make_node("Relu", [acc], [f"{p}t"]),
        _const(f"{p}row", row),
        helper.make_node("MatMul", [f"{p}t", f"{p}row"], [out]),
    ]
    return nodes


def _base(rng: np.random.Generator) -> tuple[list[onnx.NodeProto], list[TensorProto]]:
    """A Gemm/Relu/Gemm 16-16-5 net that picks ``center`` by a margin of about 5: ``s`` are its scores."""
    nodes = [
        helper.make_node("Gemm", ["x", "W1", "b1"], ["z"], transB=1, name="fc0"),
        helper.make_node("Relu", ["z"], ["h"], name="relu0"),
        helper.make_node("Gemm", ["h", "W2", "b2"], ["s"], transB=1, name="fc1"),
    ]
    inits = [
        _init("W1", rng.normal(0, 0.1, (N_HIDDEN, N_IN))),
        _init("b1", rng.normal(0, 0.1, N_HIDDEN)),
        _init("W2", rng.normal(0, 0.1, (N_OUT, N_HIDDEN))),
        _init("b2", [5.0, 0, 0, 0, 0]),
        _init("yes", True, np.bool_),
        _init("zeros", np.zeros((1, N_OUT))),
    ]
    return nodes, inits


def _save(path: Path, nodes, inits, opsets=None, functions=(), out: str = "y", check: bool = True) -> Path:
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, N_IN])],
        [helper.make_tensor_value_info(out, TensorProto.FLOAT, [1, N_OUT])],
        initializer=inits,
    )
    opsets = opsets or [helper.make_opsetid("", 17)]
    model = helper.make_model(graph, opset_imports=opsets, functions=list(functions))
    model.ir_version = 8
    onnx.save(model, str(path))
    if check:  # a valid file: onnxruntime runs it
        _ort(path)(np.zeros((1, N_IN)))
    return path


def _ort(path: Path):
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    return lambda x: session.run(None, {"x": np.asarray(x, np.float32).reshape(1, N_IN)})[0].reshape(-1)


def _branch(name: str, nodes, out: str) -> onnx.GraphProto:
    return helper.make_graph(nodes, name, [], [helper.make_tensor_value_info(out, TensorProto.FLOAT, None)])


def _if_outer(rng):
    nodes, inits = _base(rng)
    then = _branch("then", _bump_nodes("x", "tb", "t_"), "tb")  # reads x from the outer scope
    other = _branch("else", [helper.make_node("Identity", ["zeros"], ["eb"])], "eb")
    nodes += [
        helper.make_node("If", ["yes"], ["bump"], then_branch=then, else_branch=other, name="gate"),
        helper.make_node("Add", ["s", "bump"], ["y"], name="plus"),
    ]
    return nodes, inits, {}


def _if_nested(rng):
    nodes, inits = _base(rng)
    inner = helper.make_node(
        "If",
        ["yes"],
        ["ib"],
        then_branch=_branch("inner_then", _bump_nodes("x", "itb", "it_"), "itb"),  # x, two scopes up
        else_branch=_branch("inner_else", [helper.make_node("Identity", ["zeros"], ["ieb"])], "ieb"),
        name="inner_gate",
    )
    then = _branch("then", [inner, helper.make_node("Identity", ["ib"], ["tb"])], "tb")
    other = _branch("else", [helper.make_node("Identity", ["zeros"], ["eb"])], "eb")
    nodes += [
        helper.make_node("If", ["yes"], ["bump"], then_branch=then, else_branch=other, name="gate"),
        helper.make_node("Add", ["s", "bump"], ["y"], name="plus"),
    ]
    return nodes, inits, {}


def _loop(rng):
    nodes, inits = _base(rng)
    body = helper.make_graph(
        [
            helper.make_node("Identity", ["cond_in"], ["cond_out"]),
            *_bump_nodes("x", "lb", "l_"),
            helper.make_node("Add", ["acc_in", "lb"], ["acc_out"]),
        ],
        "body",
        [
            helper.make_tensor_value_info("iter", TensorProto.INT64, []),
            helper.make_tensor_value_info("cond_in", TensorProto.BOOL, []),
            helper.make_tensor_value_info("acc_in", TensorProto.FLOAT, [1, N_OUT]),
        ],
        [
            helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
            helper.make_tensor_value_info("acc_out", TensorProto.FLOAT, [1, N_OUT]),
        ],
    )
    inits.append(_init("one", 1, np.int64))
    nodes += [
        helper.make_node("Loop", ["one", "yes", "zeros"], ["bump"], body=body, name="loop"),
        helper.make_node("Add", ["s", "bump"], ["y"], name="plus"),
    ]
    return nodes, inits, {}


def _scan(rng):
    nodes, inits = _base(rng)
    body = helper.make_graph(
        [
            *_bump_nodes("x", "sb", "s_"),
            helper.make_node("Add", ["state_in", "sb"], ["state_out"]),
            helper.make_node("Identity", ["elem"], ["elem_out"]),
        ],
        "body",
        [
            helper.make_tensor_value_info("state_in", TensorProto.FLOAT, [1, N_OUT]),
            helper.make_tensor_value_info("elem", TensorProto.FLOAT, [1]),
        ],
        [
            helper.make_tensor_value_info("state_out", TensorProto.FLOAT, [1, N_OUT]),
            helper.make_tensor_value_info("elem_out", TensorProto.FLOAT, [1]),
        ],
    )
    inits.append(_init("seq", np.zeros((1, 1))))
    nodes += [
        helper.make_node(
            "Scan", ["zeros", "seq"], ["bump", "seq_out"], body=body, num_scan_inputs=1, name="scan"
        ),
        helper.make_node("Add", ["s", "bump"], ["y"], name="plus"),
    ]
    return nodes, inits, {}


def _function(rng):
    nodes, inits = _base(rng)
    bump = helper.make_function(
        "local", "Bump", ["inp"], ["out"], _bump_nodes("inp", "out", "f_"), [helper.make_opsetid("", 17)]
    )
    nodes += [
        helper.make_node("Bump", ["x"], ["bump"], domain="local", name="bump"),
        helper.make_node("Add", ["s", "bump"], ["y"], name="plus"),
    ]
    opsets = [helper.make_opsetid("", 17), helper.make_opsetid("local", 1)]
    return nodes, inits, {"opsets": opsets, "functions": [bump]}


HIDDEN = {"if": _if_outer, "if-nested": _if_nested, "loop": _loop, "scan": _scan, "function": _function}


@pytest.mark.parametrize("variant", sorted(HIDDEN))
def test_input_dependent_subgraphs_and_functions_are_translated_or_refused(tmp_path, variant):
    nodes, inits, extra = HIDDEN[variant](np.random.default_rng(0))
    path = _save(tmp_path / f"{variant}.onnx", nodes, inits, **extra)
    runtime = _ort(path)
    y = runtime(PEAK)
    assert y[1] > y[0] + 10  # a real violation of theta_up, at one point of its box
    assert np.argmax(runtime(np.array([0.9] * 4 + [0.3] * 12))) == 0  # and only near that point
    try:
        loaded = load_model(path)
    except ModelLoadError as exc:
        assert variant != "function", exc  # an inlined function is translated
        name = {"if": "gate", "if-nested": "gate", "loop": "loop", "scan": "scan"}[variant]
        assert f"({name}" in str(exc) and "subgraph" in str(exc) and str(path) in str(exc)
        return
    assert variant == "function"
    x = np.vstack([np.random.default_rng(1).uniform(0, 1, (64, N_IN)), PEAK])
    ref = np.array([runtime(xi) for xi in x])
    np.testing.assert_allclose(loaded.network.forward(x), ref, atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("variant", sorted(HIDDEN))
def test_check_never_proves_a_model_with_a_hidden_violation(tmp_path, variant):
    nodes, inits, extra = HIDDEN[variant](np.random.default_rng(0))
    path = _save(tmp_path / f"{variant}.onnx", nodes, inits, **extra)
    result = runner.invoke(app, ["check", str(path), "-p", str(THETA_UP)])
    assert "holds" not in result.output
    if variant == "function":
        assert result.exit_code == 1 and "violated" in result.output, result.output
    else:
        assert result.exit_code == 2, result.output


def test_the_cli_refuses_an_if_that_reads_the_input(tmp_path):
    nodes, inits, _ = _if_outer(np.random.default_rng(0))
    path = _save(tmp_path / "if.onnx", nodes, inits)
    done = run_main(["check", str(path), "-p", str(THETA_UP)])
    assert done.returncode == 2, done.stdout + done.stderr
    assert "holds" not in done.stdout + done.stderr
    assert "If (gate" in done.stderr and "Traceback" not in done.stderr


def test_all_control_flow_on_the_input_is_listed_at_once(tmp_path):
    nodes, inits, _ = _if_outer(np.random.default_rng(0))
    loop_nodes, loop_inits, _ = _loop(np.random.default_rng(0))
    loop, plus = loop_nodes[-2:]
    plus.input[:], plus.name = ["y0", "bump2"], "plus2"
    loop.output[:] = ["bump2"]
    nodes[-1].output[:] = ["y0"]
    nodes += [loop, plus]
    path = _save(tmp_path / "both.onnx", nodes, inits + [loop_inits[-1]])
    with pytest.raises(UnsupportedLayerError) as err:
        load_model(path)
    assert "If (gate" in str(err.value) and "Loop (loop" in str(err.value)


def test_constant_control_flow_is_still_folded(tmp_path):
    """An ``If`` on an initializer whose branches read constants (and a Shape of the input) still loads."""
    rng = np.random.default_rng(0)
    nodes, inits = _base(rng)
    inits += [_init("W2b", rng.normal(0, 0.1, (N_OUT, N_HIDDEN)))]
    pick = helper.make_node(
        "If",
        ["yes"],
        ["W2sel"],
        then_branch=_branch("then", [helper.make_node("Identity", ["W2"], ["tw"])], "tw"),
        else_branch=_branch("else", [helper.make_node("Identity", ["W2b"], ["ew"])], "ew"),
        name="pick",
    )
    shape_then = [  # zeros of the scores' shape: a constant, though it names an input-dependent tensor
        helper.make_node("ConstantOfShape", ["s_shape"], ["zt"], value=_init("v", [0.25])),
    ]
    bias = helper.make_node(
        "If",
        ["yes"],
        ["extra"],
        then_branch=_branch("then", shape_then, "zt"),
        else_branch=_branch("else", [helper.make_node("Identity", ["zeros"], ["ze"])], "ze"),
        name="bias",
    )
    nodes[2].input[1] = "W2sel"
    nodes.insert(2, pick)
    nodes += [
        helper.make_node("Shape", ["s"], ["s_shape"]),
        bias,
        helper.make_node("Add", ["s", "extra"], ["y"]),
    ]
    path = _save(tmp_path / "const_if.onnx", nodes, inits)
    loaded = load_model(path)
    assert loaded.network.describe() == "16-16-5"
    x = np.random.default_rng(1).uniform(-1, 1, (32, N_IN))
    runtime = _ort(path)
    np.testing.assert_allclose(loaded.network.forward(x), [runtime(xi) for xi in x], atol=1e-5, rtol=1e-5)


def _opset_model(tmp_path: Path, opsets, slice_inputs: bool) -> Path:
    nodes, inits = _base(np.random.default_rng(0))
    nodes[-1].output[0] = "s7"
    nodes.insert(0, helper.make_node("Identity", ["x"], ["xi"]))
    nodes[1].input[0] = "xi"
    if slice_inputs:  # Slice-10+: starts, ends, axes as inputs
        inits += [_init("st", [0], np.int64), _init("en", [N_OUT], np.int64), _init("ax", [1], np.int64)]
        nodes.append(helper.make_node("Slice", ["s7", "st", "en", "ax"], ["y"], name="cut"))
    else:  # Slice-1..9: attributes
        nodes.append(helper.make_node("Slice", ["s7"], ["y"], starts=[0], ends=[N_OUT], axes=[1], name="cut"))
    return _save(tmp_path / "dup.onnx", nodes, inits, opsets=opsets)


@pytest.mark.parametrize(
    "opsets, slice_inputs",
    [
        ([("", 13), ("", 9)], False),  # onnxruntime runs the last entry: opset 9
        ([("", 9), ("", 13)], True),  # onnxruntime runs opset 13
        ([("ai.onnx", 9), ("", 13)], True),  # "ai.onnx" is the default domain too
        ([("", 13), ("local", 1), ("local", 2)], True),
    ],
)
def test_duplicated_opset_imports_are_refused(tmp_path, opsets, slice_inputs):
    path = _opset_model(tmp_path, [helper.make_opsetid(d, v) for d, v in opsets], slice_inputs)
    with pytest.raises(ModelLoadError, match="twice") as err:
        load_model(path)
    assert str(path) in str(err.value)
    result = runner.invoke(app, ["check", str(path), "-p", str(THETA_UP)])
    assert result.exit_code == 2 and "holds" not in result.output
    assert len(result.output.strip().splitlines()) == 1 and "twice" in result.output


@pytest.mark.parametrize("version, match", [(99, "opset 99"), (0, "opset 0"), (None, "no opset")])
def test_unknown_or_missing_default_opsets_are_refused(tmp_path, version, match):
    opsets = [helper.make_opsetid("", 13)]
    path = _opset_model(tmp_path, opsets, True)
    model = onnx.load(str(path))
    del model.opset_import[:]
    if version is not None:
        model.opset_import.append(helper.make_opsetid("", version))
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match=match):
        load_model(path)


def test_a_single_default_opset_still_loads(tmp_path):
    for version, slice_inputs in ((9, False), (13, True)):
        path = _opset_model(tmp_path, [helper.make_opsetid("ai.onnx", version)], slice_inputs)
        loaded = load_model(path)
        x = np.random.default_rng(1).uniform(0, 1, (8, N_IN))
        runtime = _ort(path)
        np.testing.assert_allclose(loaded.network.forward(x), [runtime(xi) for xi in x], atol=1e-5)


def test_contrib_and_other_domain_nodes_are_refused_all_at_once(tmp_path):
    nodes, inits = _base(np.random.default_rng(0))
    nodes[1] = helper.make_node("Gelu", ["z"], ["h"], domain="com.microsoft", name="act")
    nodes.append(helper.make_node("Normalizer", ["s"], ["y"], domain="ai.onnx.ml", norm="MAX", name="norm"))
    opsets = [
        helper.make_opsetid("", 17),
        helper.make_opsetid("com.microsoft", 1),
        helper.make_opsetid("ai.onnx.ml", 3),
    ]
    path = _save(tmp_path / "contrib.onnx", nodes, inits, opsets=opsets)
    with pytest.raises(UnsupportedLayerError) as err:
        load_model(path)
    assert "'act'" in str(err.value) and "com.microsoft" in str(err.value) and "'norm'" in str(err.value)


def _neg_function(domain: str, name: str, opset: int = 17):
    return helper.make_function(
        domain, name, ["a"], ["b"], [helper.make_node("Neg", ["a"], ["b"])], [helper.make_opsetid("", opset)]
    )


@pytest.mark.parametrize(
    "domain, name, match",
    [
        ("com.microsoft", "Gelu", "onnxruntime runs its own operators"),  # runs the Gelu kernel, not Neg
        ("", "Relu", "onnxruntime runs its own operators"),  # runs the standard Relu, not Neg
        ("local", "Flip", "cannot be inlined"),  # its opset differs: onnx's inliner leaves it
    ],
)
def test_functions_that_would_be_misread_are_refused(tmp_path, domain, name, match):
    nodes, inits = _base(np.random.default_rng(0))
    nodes.append(helper.make_node(name, ["s"], ["y"], domain=domain, name="call"))
    opsets = [helper.make_opsetid("", 17)] + ([helper.make_opsetid(domain, 1)] if domain else [])
    function = _neg_function(domain, name, 13 if domain == "local" else 17)
    path = _save(tmp_path / "fn.onnx", nodes, inits, opsets=opsets, functions=[function])
    with pytest.raises(ModelLoadError, match=match):
        load_model(path)


def test_a_function_that_only_reads_constants_is_inlined_and_folded(tmp_path):
    nodes, inits = _base(np.random.default_rng(0))
    nodes[2].input[2] = "b2n"
    nodes.insert(0, helper.make_node("Flip", ["b2"], ["b2n"], domain="local", name="call"))
    nodes.append(helper.make_node("Identity", ["s"], ["y"]))
    opsets = [helper.make_opsetid("", 17), helper.make_opsetid("local", 1)]
    path = _save(
        tmp_path / "fn.onnx", nodes, inits, opsets=opsets, functions=[_neg_function("local", "Flip")]
    )
    loaded = load_model(path)
    x = np.random.default_rng(1).uniform(0, 1, (8, N_IN))
    runtime = _ort(path)
    np.testing.assert_allclose(loaded.network.forward(x), [runtime(xi) for xi in x], atol=1e-5)
    assert np.argmax(loaded.network.forward(x[:1])) != 0  # the bias really was negated


def test_legacy_broadcasting_is_refused_not_read_as_numpy_broadcasting(tmp_path):
    """Before opset 7, ``Add(x, b, broadcast=1, axis=1)`` adds ``b`` along axis 1, not the last axis."""
    graph = helper.make_graph(
        [helper.make_node("Add", ["x", "b"], ["y"], broadcast=1, axis=1, name="legacy")],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4, 4])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4, 4])],
        initializer=[_init("b", np.arange(4.0))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 6)])
    model.ir_version = 3
    path = tmp_path / "legacy.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelLoadError, match="legacy broadcasting"):
        load_model(path, self_check=False)
