"""ONNX model -> Network, and Network -> ONNX.

The graph is evaluated symbolically: every tensor is held as an affine function of the current layer's
input, stored as a stack ``T`` of shape ``(1 + d, *shape)`` where ``T[0]`` is the offset and ``T[1+i]`` the
coefficient of input ``i``. Linear ops (MatMul/Gemm by constants, Mul/Div by constants, reshapes) act on
the whole stack, constant additions on ``T[0]`` only, and a ``Relu`` closes one affine layer of the
Network. Consecutive affine ops are therefore folded automatically. Symbolic batch dimensions are fixed
to 1. Every unsupported operator is reported at once, with its node name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.translation import Translation
from colonverify.network import Affine, Network
from colonverify.rounding import RoundingModel

SUPPORTED_OPS = {
    "Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Relu", "Flatten", "Reshape", "Identity", "Constant",
    "Neg", "Squeeze", "Unsqueeze", "Transpose", "Dropout",
    # shape arithmetic on constants (PyTorch exports with dynamic batch emit these)
    "Shape", "Gather", "Concat", "Cast", "Slice",
}  # fmt: skip


class _Lin:
    """A tensor that is an affine function of the current layer input: stack (1 + d, *shape)."""

    def __init__(self, stack: np.ndarray) -> None:
        self.stack = stack

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.stack.shape[1:])


def _attrs(node: Any) -> dict[str, Any]:
    import onnx

    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _static_shape(value_info: Any) -> list[int | None]:
    dims = []
    for d in value_info.type.tensor_type.shape.dim:
        dims.append(d.dim_value if d.HasField("dim_value") else None)
    return dims


def _onnx_dtype(value_info: Any) -> np.dtype:
    import onnx

    elem = value_info.type.tensor_type.elem_type
    return np.dtype(onnx.helper.tensor_dtype_to_np_dtype(elem))


class _Converter:
    def __init__(self, path: str, model: Any) -> None:
        self.path = path
        self.graph = model.graph
        self.layers: list[Affine] = []
        self.values: dict[str, np.ndarray | _Lin] = {}
        self.layer_id: dict[int, int] = {}  # id(_Lin) -> index of the layer it belongs to
        self.current_layer = 0

    def fail(self, node: Any, message: str) -> ModelLoadError:
        name = node.name or node.op_type
        return ModelLoadError(self.path, f"node {name!r} ({node.op_type}): {message}")

    def run(self) -> tuple[Network, list[int | None], np.dtype]:
        from onnx import numpy_helper

        unsupported = [n for n in self.graph.node if n.op_type not in SUPPORTED_OPS]
        if unsupported:
            listed = ", ".join(f"{n.op_type} ({n.name or 'unnamed'})" for n in unsupported)
            raise UnsupportedLayerError(
                self.path,
                f"unsupported ONNX operators: {listed}; "
                f"supported: ReLU MLPs built from {', '.join(sorted(SUPPORTED_OPS))}",
            )
        init_names = set()
        for init in self.graph.initializer:
            self.values[init.name] = numpy_helper.to_array(init).astype(np.float64)
            init_names.add(init.name)
        real_inputs = [i for i in self.graph.input if i.name not in init_names]
        if len(real_inputs) != 1:
            raise ModelLoadError(self.path, f"expected exactly one graph input, found {len(real_inputs)}")
        if len(self.graph.output) != 1:
            raise ModelLoadError(
                self.path, f"expected exactly one graph output, found {len(self.graph.output)}"
            )
        inp = real_inputs[0]
        dims = _static_shape(inp)
        shape = tuple(1 if d is None or d == 0 else d for d in dims)
        n_in = int(np.prod(shape)) if shape else 1
        stack = np.zeros((1 + n_in, *shape))
        stack[1:] = np.eye(n_in).reshape(n_in, *shape)
        self.values[inp.name] = self._new_lin(stack)
        for node in self.graph.node:
            outs = self._eval(node)
            for name, val in zip(node.output, outs):
                if name:
                    self.values[name] = val
        out_name = self.graph.output[0].name
        if out_name not in self.values:
            raise ModelLoadError(self.path, f"graph output {out_name!r} is never computed")
        out = self.values[out_name]
        if not isinstance(out, _Lin):
            raise ModelLoadError(self.path, "the graph output does not depend on the input")
        self._close_layer(out)
        return Network(tuple(self.layers)), dims, _onnx_dtype(inp)

    def _new_lin(self, stack: np.ndarray) -> _Lin:
        lin = _Lin(stack)
        self.layer_id[id(lin)] = self.current_layer
        return lin

    def _close_layer(self, lin: _Lin) -> None:
        flat = lin.stack.reshape(lin.stack.shape[0], -1)
        self.layers.append(Affine(flat[1:].T, flat[0]))

    def _const(self, node: Any, name: str) -> np.ndarray:
        val = self.values.get(name)
        if val is None:
            raise self.fail(node, f"input {name!r} is not defined")
        if isinstance(val, _Lin):
            raise self.fail(node, "this operand must be a constant, but it depends on the network input")
        return val

    def _lin(self, node: Any, val: np.ndarray | _Lin) -> _Lin:
        assert isinstance(val, _Lin)
        if self.layer_id.get(id(val)) != self.current_layer:
            raise self.fail(node, "uses a tensor from before a ReLU (skip connections are not supported)")
        return val

    def _same(self, lin: _Lin, stack: np.ndarray) -> _Lin:
        return self._new_lin(stack)

    def _eval(self, node: Any) -> list[np.ndarray | _Lin]:
        op = node.op_type
        a = _attrs(node)
        ins = [self.values.get(n) if n else None for n in node.input]
        for n, v in zip(node.input, ins):
            if n and v is None:
                raise self.fail(node, f"input {n!r} is not defined")
        variable = [isinstance(v, _Lin) for v in ins]
        if op == "Constant":
            from onnx import numpy_helper

            if "value" in a:
                return [numpy_helper.to_array(a["value"]).astype(np.float64)]
            for key in ("value_float", "value_int", "value_floats", "value_ints"):
                if key in a:
                    return [np.array(a[key], dtype=np.float64)]
            raise self.fail(node, "Constant without a supported value attribute")
        if not any(variable):
            return [self._fold_constant(node, op, ins, a)]
        if op == "Relu":
            lin = self._lin(node, ins[0])
            self._close_layer(lin)
            self.current_layer += 1
            n = int(np.prod(lin.shape)) if lin.shape else 1
            stack = np.zeros((1 + n, *lin.shape))
            stack[1:] = np.eye(n).reshape(n, *lin.shape)
            return [self._new_lin(stack)]
        if op in ("Identity", "Dropout"):
            return [ins[0]]
        if op == "Shape":
            shape = np.array(self._lin(node, ins[0]).shape, dtype=np.float64)
            return [shape[a.get("start", 0) : a.get("end", None)]]
        if op in ("Add", "Sub"):
            if all(variable):
                x, y = self._lin(node, ins[0]), self._lin(node, ins[1])
                stack = x.stack + y.stack if op == "Add" else x.stack - y.stack
                return [self._new_lin(stack)]
            if variable[0]:
                x, c = self._lin(node, ins[0]), self._const(node, node.input[1])
                sign = 1.0 if op == "Add" else -1.0
                return [self._add_const(node, x, sign * c)]
            x, c = self._lin(node, ins[1]), self._const(node, node.input[0])
            if op == "Add":
                return [self._add_const(node, x, c)]
            neg = self._new_lin(-x.stack)
            return [self._add_const(node, neg, c)]
        if op in ("Mul", "Div"):
            if all(variable):
                raise self.fail(node, "product of two input-dependent tensors is not linear")
            if op == "Div" and not variable[0]:
                raise self.fail(node, "division by an input-dependent tensor is not linear")
            x = self._lin(node, ins[0] if variable[0] else ins[1])
            c = self._const(node, node.input[1] if variable[0] else node.input[0])
            if op == "Div":
                if np.any(c == 0):
                    raise self.fail(node, "division by zero")
                c = 1.0 / c
            return [self._scale(node, x, c)]
        if op == "Neg":
            return [self._new_lin(-self._lin(node, ins[0]).stack)]
        if op == "MatMul":
            if all(variable):
                raise self.fail(node, "product of two input-dependent tensors is not linear")
            if variable[0]:
                x, w = self._lin(node, ins[0]), self._const(node, node.input[1])
                if w.ndim == 1:
                    w = w[:, None]
                    out = np.matmul(x.stack, w)[..., 0]
                else:
                    out = np.matmul(x.stack, w)
                return [self._new_lin(out)]
            x, w = self._lin(node, ins[1]), self._const(node, node.input[0])
            if len(x.shape) == 1:
                return [self._new_lin(np.einsum("ij,bj->bi", w, x.stack))]
            return [self._new_lin(np.matmul(w, x.stack))]
        if op == "Gemm":
            return [self._gemm(node, ins, variable, a)]
        if op == "Flatten":
            x = self._lin(node, ins[0])
            axis = a.get("axis", 1)
            shape = x.shape
            axis = axis + len(shape) if axis < 0 else axis
            rows = int(np.prod(shape[:axis])) if axis > 0 else 1
            return [self._new_lin(x.stack.reshape(x.stack.shape[0], rows, -1))]
        if op == "Reshape":
            x = self._lin(node, ins[0])
            target = [int(t) for t in self._const(node, node.input[1]).reshape(-1)]
            shape = list(x.shape)
            new = [shape[i] if t == 0 and not a.get("allowzero", 0) else t for i, t in enumerate(target)]
            try:
                return [self._new_lin(x.stack.reshape(x.stack.shape[0], *new))]
            except ValueError:
                raise self.fail(node, f"cannot reshape {tuple(shape)} to {tuple(target)}") from None
        if op == "Transpose":
            x = self._lin(node, ins[0])
            perm = a.get("perm", list(reversed(range(len(x.shape)))))
            return [self._new_lin(np.transpose(x.stack, [0] + [p + 1 for p in perm]))]
        if op in ("Squeeze", "Unsqueeze"):
            x = self._lin(node, ins[0])
            axes = a.get("axes")
            if axes is None and len(node.input) > 1 and node.input[1]:
                axes = [int(v) for v in self._const(node, node.input[1]).reshape(-1)]
            shape = list(x.shape)
            if op == "Squeeze":
                if axes is None:
                    new = [s for s in shape if s != 1]
                else:
                    axes = [ax + len(shape) if ax < 0 else ax for ax in axes]
                    new = [s for i, s in enumerate(shape) if i not in axes]
            else:
                rank = len(shape) + len(axes)
                axes = sorted(ax + rank if ax < 0 else ax for ax in axes)
                new = shape[:]
                for ax in axes:
                    new.insert(ax, 1)
            return [self._new_lin(x.stack.reshape(x.stack.shape[0], *new))]
        raise self.fail(node, "cannot be applied to an input-dependent tensor")

    def _add_const(self, node: Any, x: _Lin, c: np.ndarray) -> _Lin:
        try:
            offset = np.broadcast_to(x.stack[0] + c, x.shape) if c.size else x.stack[0]
            if np.broadcast_shapes(x.shape, c.shape) != x.shape:
                raise ValueError
        except ValueError:
            raise self.fail(node, f"constant of shape {c.shape} does not broadcast to {x.shape}") from None
        stack = x.stack.copy()
        stack[0] = offset
        return self._new_lin(stack)

    def _scale(self, node: Any, x: _Lin, c: np.ndarray) -> _Lin:
        try:
            if np.broadcast_shapes(x.shape, c.shape) != x.shape:
                raise ValueError
        except ValueError:
            raise self.fail(node, f"constant of shape {c.shape} does not broadcast to {x.shape}") from None
        return self._new_lin(x.stack * c)

    def _gemm(self, node: Any, ins: list, variable: list[bool], a: dict[str, Any]) -> _Lin:
        alpha, beta = float(a.get("alpha", 1.0)), float(a.get("beta", 1.0))
        trans_a, trans_b = int(a.get("transA", 0)), int(a.get("transB", 0))
        if variable[1] or (len(ins) > 2 and variable[2]) or not variable[0]:
            raise self.fail(node, "only Gemm(input, constant B, constant C) is supported")
        x = self._lin(node, ins[0])
        if len(x.shape) != 2:
            raise self.fail(node, f"Gemm needs a 2-D input, got shape {x.shape}")
        B = self._const(node, node.input[1])
        if trans_b:
            B = B.T
        A = np.swapaxes(x.stack, -1, -2) if trans_a else x.stack
        out = alpha * np.matmul(A, B)
        lin = self._new_lin(out)
        if len(ins) > 2 and ins[2] is not None:
            lin = self._add_const(node, lin, beta * self._const(node, node.input[2]))
        return lin

    def _fold_constant(self, node: Any, op: str, ins: list, a: dict[str, Any]) -> np.ndarray:
        v = [np.asarray(x) for x in ins if x is not None]
        if op == "Add":
            return v[0] + v[1]
        if op == "Sub":
            return v[0] - v[1]
        if op == "Mul":
            return v[0] * v[1]
        if op == "Div":
            return v[0] / v[1]
        if op == "Neg":
            return -v[0]
        if op == "MatMul":
            return np.matmul(v[0], v[1])
        if op in ("Identity", "Cast", "Dropout"):
            return v[0]
        if op == "Relu":
            return np.maximum(v[0], 0)
        if op == "Shape":
            return np.array(v[0].shape, dtype=np.float64)
        if op == "Gather":
            axis = a.get("axis", 0)
            return np.take(v[0], v[1].astype(np.int64), axis=axis)
        if op == "Concat":
            return np.concatenate([np.atleast_1d(x) for x in v], axis=a.get("axis", 0))
        if op == "Unsqueeze":
            axes = a.get("axes") or [int(t) for t in v[1].reshape(-1)]
            out = v[0]
            for ax in sorted(axes):
                out = np.expand_dims(out, ax)
            return out
        if op == "Squeeze":
            axes = a.get("axes") or ([int(t) for t in v[1].reshape(-1)] if len(v) > 1 else None)
            return np.squeeze(v[0], axis=tuple(axes) if axes else None)
        if op == "Reshape":
            return v[0].reshape([int(t) for t in v[1].reshape(-1)])
        if op == "Flatten":
            axis = a.get("axis", 1)
            return v[0].reshape(int(np.prod(v[0].shape[:axis])), -1)
        if op == "Transpose":
            return np.transpose(v[0], a.get("perm"))
        if op == "Slice":
            starts, ends = v[1].astype(int), v[2].astype(int)
            axes = v[3].astype(int) if len(v) > 3 else range(len(starts))
            steps = v[4].astype(int) if len(v) > 4 else [1] * len(starts)
            sl = [slice(None)] * v[0].ndim
            for s, e, ax, st in zip(starts, ends, axes, steps):
                sl[ax] = slice(s, e, st)
            return v[0][tuple(sl)]
        if op == "Gemm":
            A, B = v[0], v[1]
            A = A.T if a.get("transA", 0) else A
            B = B.T if a.get("transB", 0) else B
            out = a.get("alpha", 1.0) * A @ B
            return out + a.get("beta", 1.0) * v[2] if len(v) > 2 else out
        raise self.fail(node, "constant folding of this operator is not supported")


def read_onnx(path: str | Path, data: bytes | None = None) -> Translation:
    """Convert an ONNX ReLU MLP (the file's ``data`` when given) into a Network and its arithmetic."""
    import onnx

    path = Path(path)
    try:
        model = onnx.load_from_string(data) if data is not None else onnx.load(str(path))
    except Exception as exc:  # onnx raises DecodeError, OSError, ValueError...
        raise ModelLoadError(path, f"not a readable ONNX model ({exc.__class__.__name__})") from None
    if not model.graph.node and not model.graph.input:
        raise ModelLoadError(path, "empty ONNX graph (is this really an ONNX model?)")
    net, dims, dtype = _Converter(str(path), model).run()
    return Translation(net, RoundingModel.plain(net, "float32"), dims, dtype)


def onnx_runtime(path: str | Path, data: bytes, input_dims: list[int | None], dtype: np.dtype):
    """A function ``x (N, n_in) float64 -> y (N, n_out) float64`` that runs the file with onnxruntime."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    session = ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
    input_name = session.get_inputs()[0].name
    batch_dim = bool(input_dims) and input_dims[0] is None
    shape = [1 if d is None or d == 0 else d for d in input_dims]

    def run(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if batch_dim and len(shape) == 2:
            (y,) = session.run(None, {input_name: x.astype(dtype)})
            return np.asarray(y, dtype=np.float64).reshape(len(x), -1)
        rows = []
        for xi in x:
            (y,) = session.run(None, {input_name: xi.reshape(shape).astype(dtype)})
            rows.append(np.asarray(y, dtype=np.float64).reshape(-1))
        return np.array(rows)

    return run


def save_onnx(net: Network, path: str | Path, input_name: str = "obs", output_name: str = "scores") -> None:
    """Write a Network as an ONNX model (Gemm + Relu, float32, dynamic batch [N, in]) atomically."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    cur = input_name
    for i, layer in enumerate(net.layers):
        w, b = f"W{i}", f"b{i}"
        inits.append(numpy_helper.from_array(layer.W.astype(np.float32), w))
        inits.append(numpy_helper.from_array(layer.b.astype(np.float32), b))
        last = i == len(net.layers) - 1
        out = output_name if last else f"z{i}"
        nodes.append(helper.make_node("Gemm", [cur, w, b], [out], name=f"fc{i}", transB=1))
        if not last:
            nodes.append(helper.make_node("Relu", [out], [f"h{i}"], name=f"relu{i}"))
            cur = f"h{i}"
    graph = helper.make_graph(
        nodes,
        "colonverify_policy",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, ["N", net.input_dim])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, ["N", net.output_dim])],
        initializer=inits,
    )
    model = helper.make_model(graph, producer_name="colonverify", opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    onnx.save(model, str(tmp))
    tmp.replace(path)
