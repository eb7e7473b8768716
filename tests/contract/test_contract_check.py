"""``colonverify check`` under malformed models, properties and options: exit 2, one line, nothing written.

Every probe runs the real console entry point (``colonverify.cli.main``) in process and asserts the
contract: exit code 2, exactly one stderr line starting with ``error:`` that names the offending file or
option, no traceback, and no file written (no result file, no temporary file).
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from colonverify.cli import main

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s000.onnx"
THETA_UP = ROOT / "properties" / "theta_up.vnnlib"


def run(args: list[str], capsys) -> tuple[int, list[str], str]:
    old = sys.argv
    sys.argv = ["colonverify", *args]
    try:
        with pytest.raises(SystemExit) as exc:
            main()
    finally:
        sys.argv = old
    out = capsys.readouterr()
    return int(exc.value.code or 0), [ln for ln in out.err.splitlines() if ln.strip()], out.out


def assert_contract(code: int, lines: list[str], needle: str) -> None:
    assert code == 2, (code, lines)
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert "Traceback" not in lines[0]
    assert needle in lines[0], (needle, lines[0])


def _onnx(path: Path, nodes, inits, in_shape=(1, 16), in_type=TensorProto.FLOAT, out_shape=None) -> Path:
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", in_type, list(in_shape))],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
        initializer=[numpy_helper.from_array(np.asarray(v), k) for k, v in inits.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


F = np.float32
I64 = np.int64
W = np.ones((16, 5), F)

BAD_ONNX = {
    "matmul_shapes": ([helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": np.ones((6, 5), F)}, (1, 16)),
    "two_symbolic_dims": ([helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": W}, ("N", "M")),
    "gather_out_of_range": (
        [
            helper.make_node("Gather", ["x", "i"], ["g"], axis=1),
            helper.make_node("MatMul", ["g", "W"], ["y"]),
        ],
        {"i": np.array([99], I64), "W": np.ones((1, 5), F)},
        (1, 16),
    ),
    "reshape_size": (
        [helper.make_node("Reshape", ["x", "s"], ["r"]), helper.make_node("MatMul", ["r", "W"], ["y"])],
        {"s": np.array([3, 7], I64), "W": W},
        (1, 16),
    ),
    "squeeze_not_one": (
        [helper.make_node("Squeeze", ["x", "a"], ["q"]), helper.make_node("MatMul", ["q", "W"], ["y"])],
        {"a": np.array([1], I64), "W": W},
        (1, 16),
    ),
    "transpose_perm": (
        [
            helper.make_node("Transpose", ["x"], ["t"], perm=[0, 0]),
            helper.make_node("MatMul", ["t", "W"], ["y"]),
        ],
        {"W": W},
        (1, 16),
    ),
    "unsqueeze_axis": (
        [helper.make_node("Unsqueeze", ["x", "a"], ["u"]), helper.make_node("MatMul", ["u", "W"], ["y"])],
        {"a": np.array([9], I64), "W": W},
        (1, 16),
    ),
    "nan_weights": (
        [helper.make_node("MatMul", ["x", "W"], ["y"])],
        {"W": np.full((16, 5), np.nan, F)},
        (1, 16),
    ),
    "unsupported_op": (
        [helper.make_node("Tanh", ["x"], ["t"], name="act"), helper.make_node("MatMul", ["t", "W"], ["y"])],
        {"W": W},
        (1, 16),
    ),
    "vector_output": ([helper.make_node("MatMul", ["x", "w"], ["y"])], {"w": np.ones(16, F)}, (16,)),
}


@pytest.mark.parametrize("case", sorted(BAD_ONNX))
def test_malformed_onnx_models(tmp_path, capsys, case):
    nodes, inits, shape = BAD_ONNX[case]
    path = _onnx(tmp_path / f"{case}.onnx", nodes, inits, shape)
    code, lines, _ = run(["check", str(path), "-p", str(THETA_UP)], capsys)
    assert_contract(code, lines, f"{case}.onnx")


@pytest.mark.parametrize("in_type", [TensorProto.INT64, TensorProto.FLOAT16])
def test_non_float_onnx_inputs(tmp_path, capsys, in_type):
    nodes = [
        helper.make_node("Cast", ["x"], ["f"], to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["f", "W"], ["y"]),
    ]
    path = _onnx(tmp_path / "typed.onnx", nodes, {"W": W}, in_type=in_type)
    code, lines, _ = run(["check", str(path)], capsys)
    assert_contract(code, lines, "typed.onnx")


@pytest.mark.parametrize(
    "content",
    [b"", b"not a protobuf \x00\x01\xff" * 10, None],  # None: a valid model cut in half
    ids=["empty", "garbage", "truncated"],
)
def test_unreadable_onnx_files(tmp_path, capsys, content):
    path = tmp_path / "bad.onnx"
    path.write_bytes(MODEL.read_bytes()[: MODEL.stat().st_size // 2] if content is None else content)
    code, lines, _ = run(["check", str(path)], capsys)
    assert_contract(code, lines, "bad.onnx")


def test_torch_files(tmp_path, capsys):
    import torch

    misfit = tmp_path / "misfit.pt"
    torch.save({"0.weight": torch.ones(4, 16), "0.bias": torch.ones(3), "2.weight": torch.ones(5, 4)}, misfit)
    other = tmp_path / "list.pt"
    with open(other, "wb") as fh:
        pickle.dump([1, 2, 3], fh)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x04junk")
    for path in (misfit, other, garbage):
        code, lines, _ = run(["check", str(path)], capsys)
        assert_contract(code, lines, path.name)
    code, lines, _ = run(
        ["export", str(misfit), "-o", str(tmp_path / "misfit.onnx"), "--activation", "relu"], capsys
    )
    assert_contract(code, lines, "misfit.pt")
    assert "does not fit" in lines[0] and not (tmp_path / "misfit.onnx").exists()


@pytest.mark.parametrize("kind", ["module", "state_dict"])
def test_torch_files_that_are_not_closed_artifacts(tmp_path, capsys, kind):
    """A pickled module (its computation is Python code) and a state_dict (its activation is not stated):
    refused with the fix, ``colonverify export``, in the one error line."""
    import torch

    torch.manual_seed(0)
    module = torch.nn.Sequential(torch.nn.Linear(16, 8), torch.nn.ReLU(), torch.nn.Linear(8, 5))
    path = tmp_path / f"{kind}.pt"
    torch.save(module if kind == "module" else module.state_dict(), path)
    code, lines, out = run(["check", str(path), "-p", str(THETA_UP)], capsys)
    assert_contract(code, lines, f"{path}: ")
    assert out == "" and "not a closed artifact" in lines[0]
    fix = f"colonverify export {path} -o {tmp_path / kind}.onnx"
    assert lines[0].endswith(fix if kind == "module" else f"{fix} --activation relu"), lines[0]
    assert not [p for p in tmp_path.iterdir() if p != path]


HEADER = "".join(f"(declare-const X_{i} Real)\n" for i in range(16)) + "".join(
    f"(declare-const Y_{j} Real)\n" for j in range(5)
)
BOX = "".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))\n" for i in range(16))
BAD_VNNLIB = {
    "nan": BOX + "(assert (<= Y_0 nan))",
    "inf": BOX + "(assert (>= Y_0 inf))",
    "huge": BOX + "(assert (<= Y_0 1e308))",
    "underscore": BOX.replace("1.0", "0_6", 1) + "(assert (<= Y_0 Y_1))",
    "deep": BOX + "(assert " + "(and " * 1000 + "(<= Y_0 Y_1)" + ")" * 1001,
    "nan_bound": BOX.replace("(<= X_0 1.0)", "(<= X_0 nan)") + "(assert (<= Y_0 Y_1))",
}


@pytest.mark.parametrize("case", sorted(BAD_VNNLIB))
def test_malformed_vnnlib(tmp_path, capsys, case):
    path = tmp_path / f"{case}.vnnlib"
    path.write_text(HEADER + BAD_VNNLIB[case])
    code, lines, _ = run(["check", str(MODEL), "-p", str(path)], capsys)
    assert_contract(code, lines, f"{case}.vnnlib")


def test_property_of_the_wrong_size(tmp_path, capsys):
    path = tmp_path / "small.vnnlib"
    path.write_text(
        "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n"
        "(assert (>= X_0 0))\n(assert (<= X_0 1))\n(assert (<= Y_0 0))"
    )
    code, lines, _ = run(["check", str(MODEL), "-p", str(path)], capsys)
    assert_contract(code, lines, "small.vnnlib")


@pytest.mark.parametrize(
    "body",
    [
        "default = [0, 1]\nforbidden = 1.5\n",
        "default = [0, 1]\nforbidden = [[1]]\n",
        "default = [0, 1]\n[forbidden]\na = 1\n",
        'default = [0, 1]\nforbidden = "up"\ngrid = [100000, 100000]\n',
        'default = [0, 1]\nforbidden = "sideways"\n',
        "default = [0, 1\n",
    ],
    ids=["float", "nested_list", "table", "huge_grid", "unknown_action", "invalid_toml"],
)
def test_malformed_toml(tmp_path, capsys, body):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    code, lines, _ = run(["check", str(MODEL), "-p", str(path)], capsys)
    assert_contract(code, lines, "bad.toml")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-5"], "seed"),
        (["--timeout", "inf", "--method", "smt"], "timeout"),
        (["--timeout", "nan"], "timeout"),
        (["--timeout", "0"], "timeout"),
        (["--method", "bogus"], "method"),
        (["--result-file", "{tmp}"], "result-file"),
        (["--result-file", "{tmp}/r.txt"], "result-file"),  # two properties: needs exactly one
    ],
)
def test_bad_options_fail_before_any_work(tmp_path, capsys, args, needle):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    props = (
        ["-p", str(THETA_UP)] if "r.txt" not in " ".join(args) else ["-p", str(THETA_UP), "-p", str(THETA_UP)]
    )
    code, lines, _ = run(["check", str(MODEL), *props, *args], capsys)
    assert_contract(code, lines, needle)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


def test_missing_model_and_directory_model(tmp_path, capsys):
    for path in (tmp_path / "none.onnx", tmp_path):
        code, lines, _ = run(["check", str(path)], capsys)
        assert_contract(code, lines, str(path.name) if path != tmp_path else str(tmp_path))


def test_internal_errors_get_their_own_exit_code(capsys, monkeypatch):
    verify_mod = sys.modules["colonverify.verify"]

    def boom(*args, **kwargs):
        raise RuntimeError("something broke")

    monkeypatch.setattr(verify_mod, "verify", boom)
    code, lines, _ = run(["check", str(MODEL), "-p", str(THETA_UP)], capsys)
    assert code == 4
    assert len(lines) == 1 and lines[0].startswith("internal error: RuntimeError: something broke")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["{model}", "-o", "{tmp}/out.txt"], ".onnx"),
        (["{tmp}/none.onnx", "-o", "{tmp}/out.onnx"], "none.onnx"),
        (["{model}", "-o", "{tmp}/out.onnx", "--colon", "colon9"], "colon9"),
        (["{model}", "-o", "{tmp}/out.onnx", "--timeout", "inf"], "timeout"),
        (["{model}", "-o", "{tmp}"], "--output"),
    ],
)
def test_repair_bad_input(tmp_path, capsys, args, needle):
    args = [a.replace("{tmp}", str(tmp_path)).replace("{model}", str(MODEL)) for a in args]
    code, lines, _ = run(["repair", *args], capsys)
    assert_contract(code, lines, needle)
    assert not [p for p in tmp_path.rglob("*.onnx")]
