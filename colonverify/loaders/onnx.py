"""ONNX model -> Network (through the shared affine tracer), and Network -> ONNX.

A node on constants only takes the value onnxruntime computes for it (its kernels, not numpy's or
``onnx.reference``'s, which differ in the last bit of Tanh, Exp...); a node on an input-dependent tensor
must be one of ``VARIABLE_OPS`` (one rule each in ``_RULES``), or the model is refused with every such
node listed. The names a subgraph reads from outside count as its node's inputs, so control flow on the
input is refused, never folded. More in docs/formats.md.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.atomic import write_atomic
from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.affine import FLOAT_DTYPES, FOLD_U, AffineTracer, Sym, TranslationError, chain_factor
from colonverify.loaders.model import ROWS_CHECKED, Translation, first_line, refuse_mixed_rows
from colonverify.loaders.onnx_proto import attribute_value, np_dtype, parse_model, to_array
from colonverify.network import Network
from colonverify.rounding import UNIT_ROUNDOFF

MAX_OPSET = 28
"""The newest default-domain opset this loader knows (every change of a ``VARIABLE_OPS`` operator up to it
is read, from onnx 1.24's schemas); a newer opset may redefine one."""

_RUNTIME_DOMAINS = frozenset({
    "", "ai.onnx.ml", "ai.onnx.preview.training", "ai.onnx.training", "com.microsoft",
    "com.microsoft.nchwc", "com.microsoft.experimental", "com.microsoft.dml", "com.ms.internal.nhwc",
    "com.microsoft.extensions", "org.pytorch.aten",
})  # fmt: skip
"""Domains where onnxruntime runs its own kernel for a node even when a model-local function of that
name exists (where onnx's inliner would substitute the function's body)."""

_RANDOM_OPS = {
    "RandomNormal", "RandomNormalLike", "RandomUniform", "RandomUniformLike", "Multinomial", "Bernoulli",
}  # fmt: skip


_ELEMENTWISE = {
    "Add", "Sub", "Mul", "Div", "Neg", "Sum", "Max", "Min", "Relu", "LeakyRelu", "Clip", "Identity", "Cast",
    "Abs", "Exp", "Log", "Sqrt", "Tanh", "Sigmoid",
}  # fmt: skip
"""Operators that compute each element from the same element of their operands (numpy broadcasting)."""
_FILL_KEEPING = _ELEMENTWISE | {
    "Concat", "Slice", "Gather", "Reshape", "Transpose", "Squeeze", "Unsqueeze", "Flatten", "Expand",
}  # fmt: skip
"""Operators after which a ``batch_shaped`` constant (one fill value everywhere) still holds that value in
every element, whatever the batch: only the shape may change, which a batch run would see."""


def _constant_taint(
    node: Any, derived: set[str], shaped: set[str], values: dict[str, Any], cond: Any = None
) -> str | None:
    """What a node computing constants makes of shape-dependent operands (``_Converter._track_shapes``):
    ``"derived"``, ``"shaped"`` or None. A constant ``If`` is followed into the branch onnxruntime takes;
    any other subgraph that reads one gives ``"derived"``."""
    reads = [n for n in node.input if n]
    if node.op_type in ("Shape", "Size"):
        src = values.get(reads[0]) if reads else None
        return "derived" if isinstance(src, Sym) or (reads and reads[0] in derived | shaped) else None
    if node.op_type == "If" and reads and reads[0] in derived | shaped:
        return "derived"  # the branch taken depends on the batch
    if node.op_type == "If" and cond is not None and not isinstance(cond, Sym):
        branch = _branch_graph(
            node, "then_branch" if bool(np.asarray(cond).reshape(-1)[0]) else "else_branch"
        )
        inner_d, inner_s = set(derived), set(shaped)
        for n in branch.node:
            taint = _constant_taint(n, inner_d, inner_s, values)
            if taint is not None:
                (inner_d if taint == "derived" else inner_s).update(o for o in n.output if o)
        outs = [o.name for o in branch.output]
        if any(o in inner_d for o in outs):
            return "derived"
        return "shaped" if any(o in inner_s for o in outs) else None
    hit = {n for n in reads if n in derived}, {n for n in reads if n in shaped}
    if _subgraphs(node) and (_implicit_inputs(node) & (derived | shaped)):
        return "derived"
    if not hit[0] and not hit[1]:
        return None
    if node.op_type == "ConstantOfShape" and not hit[1]:
        return "shaped"
    if node.op_type in _FILL_KEEPING and not hit[0]:
        return "shaped"
    return "derived"


def _branch_graph(node: Any, name: str) -> Any:
    """The subgraph attribute ``name`` of ``node``."""
    return next(a.g for a in node.attribute if a.name == name)


def _attrs(node: Any) -> dict[str, Any]:
    return {a.name: attribute_value(a) for a in node.attribute}


def _static_shape(value_info: Any) -> list[int | None]:
    dims = value_info.type.tensor_type.shape.dim
    return [d.dim_value if d.HasField("dim_value") and d.dim_value > 0 else None for d in dims]


def _conflicts(declared: list[int | None], shape: tuple[int, ...], batch: int = 1) -> bool:
    """Whether a declared shape (``None``: symbolic) cannot describe a computed one (batch fixed to
    ``batch``)."""
    if len(declared) == len(shape):
        return any(
            d is not None and d != s and not (i == 0 and s == batch)
            for i, (d, s) in enumerate(zip(declared, shape))
        )
    static = [d for d in declared if d is not None]
    return len(static) == len(declared) and math.prod(static) != math.prod(shape)


def _elem_dtype(value_info: Any) -> np.dtype | None:
    elem = value_info.type.tensor_type.elem_type
    try:
        return np_dtype(elem)
    except Exception:  # undefined / exotic types (bfloat16, float8, strings)
        return None


def _constant_value(node: Any) -> np.ndarray | None:
    """A ``Constant`` node's value for its common attributes; ``None`` for others (strings, sparse...)."""
    if len(node.attribute) != 1:
        return None
    a = node.attribute[0]
    if a.name == "value":
        return to_array(a.t)
    if a.name in ("value_float", "value_floats"):
        return np.asarray(attribute_value(a), dtype=np.float32)
    if a.name in ("value_int", "value_ints"):
        return np.asarray(attribute_value(a), dtype=np.int64)
    return None


def _domain(name: str) -> str:
    """A domain's canonical name: ``"ai.onnx"`` is the default domain ``""``."""
    return "" if name == "ai.onnx" else name


def _subgraphs(node: Any) -> list[Any]:
    """The graphs among a node's attributes (``then_branch``, ``body``...)."""
    graphs = []
    for a in node.attribute:
        if a.HasField("g"):
            graphs.append(a.g)
        graphs.extend(a.graphs)
    return graphs


def _outer_names(graph: Any) -> set[str]:
    """The names a subgraph reads from its enclosing scopes: those its nodes (their subgraphs included)
    read, or it returns, that it does not define itself (an inner definition shadows an outer one)."""
    local = {v.name for v in graph.input} | {t.name for t in graph.initializer}
    local |= {t.values.name for t in graph.sparse_initializer}
    local |= {o for n in graph.node for o in n.output if o}
    read = {v.name for v in graph.output}
    for n in graph.node:
        read.update(i for i in n.input if i)
        read |= _implicit_inputs(n)
    return read - local


def _implicit_inputs(node: Any) -> set[str]:
    """The outer-scope names a node's subgraphs read: inputs of the node that ``node.input`` omits."""
    return set().union(*(_outer_names(graph) for graph in _subgraphs(node)))


def _all_nodes(graph: Any) -> list[Any]:
    """A graph's nodes and those of its subgraphs, recursively."""
    nodes = []
    for node in graph.node:
        nodes.append(node)
        for sub in _subgraphs(node):
            nodes.extend(_all_nodes(sub))
    return nodes


def _runtime_domains() -> frozenset[str]:
    """``_RUNTIME_DOMAINS`` and every domain the installed onnxruntime registers operators in."""
    try:
        from onnxruntime.capi import onnxruntime_pybind11_state as ort_c

        found = {_domain(d.domain) for d in ort_c.get_all_operator_schema()}
        found |= {_domain(d.domain) for d in ort_c.get_all_opkernel_def()}
    except Exception:  # a build that does not expose its registry: the known list alone
        found = set()
    return _RUNTIME_DOMAINS | found


DEPLOYED_OPTIMISATION = "ORT_ENABLE_BASIC"
"""onnxruntime's graph optimisation level of the deployed arithmetic: constant folding and the removal of
redundant nodes, whose rounding the translation charges. The extended level's fusions regroup constants
(MatMulScaleFusion runs ``Mul(s1) MatMul Mul(s2)`` as one alpha = fl(s1 s2), which can underflow where the
graph as written does not), so verdicts do not cover a session run at that level."""


def ort_session(model: bytes) -> Any:
    """An onnxruntime CPU session on ``model``'s bytes, on one thread, at ``DEPLOYED_OPTIMISATION``; its
    errors are exceptions, not logs."""
    import onnxruntime as ort

    ort.set_default_logger_severity(4)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = getattr(ort.GraphOptimizationLevel, DEPLOYED_OPTIMISATION)
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    opts.log_severity_level = 4  # 3 still prints ERROR lines, e.g. a failed batched run we retry by rows
    return ort.InferenceSession(model, sess_options=opts, providers=["CPUExecutionProvider"])


@dataclass(frozen=True)
class _Step:
    """One node on an input-dependent tensor, as a rule of ``_RULES`` reads it."""

    index: int  # the node's place in the graph
    node: Any
    ins: list[Any]
    """Its inputs' values (constants or Syms; ``None`` for an absent optional input)."""
    a: dict[str, Any]  # its attributes

    @property
    def x(self) -> Any:
        return self.ins[0]


class _Converter:
    def __init__(self, path: str, model: Any, batch: int = 1) -> None:
        self.path = path
        self.batch = batch  # the size given to a symbolic batch dimension
        self.model = model
        self.graph = model.graph
        self.opset = 0  # the default domain's, set by run()
        self.implicit: list[list[str]] = []  # per node of the graph: what its subgraphs read from it
        self.values: dict[str, np.ndarray | Sym | None] = {}  # None: an absent optional output
        self.tracer = AffineTracer()
        self.last_use: dict[str, int] = {}
        self.feed: tuple[str, tuple[int, ...], np.dtype] | None = None  # the input onnxruntime is run on
        self.runtime_constants: dict[str, np.ndarray] | None = None
        self.shape_derived: set[str] = set()  # constants computed from the shape of an input-dependent tensor
        self.batch_shaped: set[str] = set()  # constants of such a shape (``_track_shapes``)

    def fail(self, node: Any, message: str) -> ModelLoadError:
        return ModelLoadError(self.path, f"node {node.name or node.op_type!r} ({node.op_type}): {message}")

    # ---- opsets, functions, domains ---------------------------------------------------------------
    def _opsets(self, entries: Any, owner: str) -> dict[str, int]:
        """Each imported domain's opset; a domain imported twice is refused (the standard does not say
        which entry applies; onnxruntime takes the last, a reader taking the first sees another network)."""
        versions: dict[str, int] = {}
        for o in entries:
            domain = _domain(o.domain)
            if domain in versions:
                shown = f"domain {o.domain!r}" if domain else "default ONNX domain"
                raise ModelLoadError(
                    self.path,
                    f"{owner} imports the {shown} twice (opsets {versions[domain]} and {o.version}); "
                    "the ONNX standard does not say which applies (onnxruntime takes the last): keep one",
                )
            versions[domain] = int(o.version)
        return versions

    def _default_opset(self) -> int:
        """The default domain's opset, which must be one this loader knows."""
        versions = self._opsets(self.model.opset_import, "the model")
        if "" not in versions:
            raise ModelLoadError(self.path, "the model imports no opset of the default ONNX domain")
        version = versions[""]
        if not 1 <= version <= MAX_OPSET:
            raise ModelLoadError(
                self.path,
                f"the model uses opset {version} of the default ONNX domain; this loader knows opsets "
                f"1 to {MAX_OPSET}: export it at one of those",
            )
        return version

    def _inline_functions(self) -> None:
        """Replace every call of a model-local function by the function's body (as onnxruntime runs it),
        or refuse the model where that would not be what onnxruntime runs."""
        functions = list(self.model.functions)
        if not functions:
            return
        own = [f for f in functions if _domain(f.domain) in _runtime_domains()]
        if own:
            listed = ", ".join(f"{f.domain or '(default)'}.{f.name}" for f in own)
            raise UnsupportedLayerError(
                self.path,
                f"model-local functions {listed} are declared in a domain where onnxruntime runs its own "
                "operators (it would run those, not the function): give them a domain of their own",
            )
        for f in functions:
            self._opsets(f.opset_import, f"function {f.domain}.{f.name}")
            if len(f.attribute_proto):  # onnx's inliner drops them where a call omits the attribute
                raise UnsupportedLayerError(
                    self.path,
                    f"model-local function {f.domain}.{f.name} declares attribute defaults, which the "
                    "inlining would not apply as onnxruntime does: give every attribute at each call",
                )
        try:
            from onnx.inliner import inline_local_functions
        except ImportError:
            raise ModelLoadError(
                self.path, "reading model-local functions needs onnx >= 1.16: pip install -U onnx"
            ) from None
        try:
            model = inline_local_functions(self.model)
        except Exception as exc:
            why = first_line(exc, type(exc).__name__)
            raise ModelLoadError(self.path, f"its functions cannot be inlined ({why})") from None
        local = {(f.domain, f.name) for f in functions}
        left = sorted(
            {f"{n.domain}.{n.op_type}" for n in _all_nodes(model.graph) if (n.domain, n.op_type) in local}
        )
        if left:
            raise UnsupportedLayerError(
                self.path,
                f"model-local functions {', '.join(left)} cannot be inlined (their opset imports differ "
                "from the model's), so they are not translated",
            )
        self.model, self.graph = model, model.graph

    def _check_domains(self) -> None:
        """List every node outside the default domain (contrib and custom operators are not translated)."""
        bad = [n for n in _all_nodes(self.graph) if _domain(n.domain) != ""]
        if bad:
            listed = ", ".join(f"{n.name or n.op_type!r} ({n.domain}.{n.op_type})" for n in bad)
            raise UnsupportedLayerError(
                self.path, f"nodes outside the default ONNX domain are not translated: {listed}"
            )

    def _reads(self, index: int, node: Any) -> list[str]:
        """Every tensor node ``index`` reads: its inputs and the outer names its subgraphs read."""
        return [n for n in node.input if n] + self.implicit[index]

    # ---- the walk ---------------------------------------------------------------------------------
    def run(self) -> Translation:
        self._default_opset()
        self._inline_functions()
        self.opset = self._default_opset()  # the inliner keeps the imports; checked again all the same
        self._check_domains()
        self.implicit = [sorted(_implicit_inputs(node)) for node in self.graph.node]
        init_names = self._read_initializers()
        inp, dims, shape, dtype = self._graph_input(init_names)
        self.feed = (inp.name, shape, dtype)
        self._check_supported()
        out_name = self.graph.output[0].name
        self.last_use = {n: i for i, node in enumerate(self.graph.node) for n in self._reads(i, node)}
        self.last_use[out_name] = len(self.graph.node)
        self.values[inp.name] = self.tracer.input(shape, dtype)  # a float dtype: _graph_input checked it
        for i, node in enumerate(self.graph.node):
            self._eval_node(i, node)
        out = self._graph_output(out_name)
        try:
            net, rounding = self.tracer.finish(out)
        except (TranslationError, ValueError) as exc:
            raise ModelLoadError(self.path, str(exc)) from None
        return Translation(net, rounding, dims, dtype)

    def _read_initializers(self) -> set[str]:
        """Every initializer's value into ``values`` (stored in the file itself); their names."""
        for init in self.graph.initializer:
            if init.data_location == 1:  # TensorProto.EXTERNAL: the weights live in another file
                raise ModelLoadError(
                    self.path,
                    f"initializer {init.name!r} is stored in an external data file; colonverify verifies "
                    "a model as one file: save it with onnx.save(model, path, save_as_external_data=False)",
                )
            try:
                self.values[init.name] = to_array(init)
            except Exception as exc:
                raise ModelLoadError(self.path, f"initializer {init.name!r} cannot be read ({exc})") from None
        return {init.name for init in self.graph.initializer}

    def _graph_input(self, init_names: set[str]) -> tuple[Any, list[int | None], tuple[int, ...], np.dtype]:
        """The one real graph input (and the one output checked to exist): the input, its declared
        dimensions, its shape with the batch fixed to 1 and its float type."""
        real_inputs = [i for i in self.graph.input if i.name not in init_names]
        if len(real_inputs) != 1:
            raise ModelLoadError(self.path, f"expected exactly one graph input, found {len(real_inputs)}")
        if len(self.graph.output) != 1:
            raise ModelLoadError(
                self.path, f"expected exactly one graph output, found {len(self.graph.output)}"
            )
        inp = real_inputs[0]
        dims = _static_shape(inp)
        if sum(d is None for d in dims) > 1:
            raise ModelLoadError(self.path, f"input {inp.name!r} has more than one symbolic dimension")
        dtype = _elem_dtype(inp)
        if dtype is None or dtype not in FLOAT_DTYPES:  # (None == np.float64 in numpy)
            raise ModelLoadError(
                self.path,
                f"input {inp.name!r} has type {dtype or 'unknown'}: only float32 and float64 models are "
                "verified (their rounding is bounded); export the model with a float32 input",
            )
        shape = tuple(self.batch if d is None else d for d in dims)
        if any(d < 1 for d in shape):
            raise ModelLoadError(self.path, f"input {inp.name!r} has an empty dimension: shape {tuple(dims)}")
        if math.prod(shape) > 100_000:  # Python integers: a dimension of 2**62 must not wrap around
            raise ModelLoadError(self.path, f"input of shape {tuple(dims)} is too large for this verifier")
        return inp, dims, shape, dtype

    def _eval_node(self, i: int, node: Any) -> None:
        """Node ``i``'s outputs into ``values``; what it cannot do is a ModelLoadError naming the node."""
        try:
            outs = self._eval(i, node)
        except TranslationError as exc:
            raise self.fail(node, str(exc)) from None
        except (ValueError, IndexError, TypeError, KeyError, ArithmeticError) as exc:
            raise self.fail(node, f"cannot be evaluated ({type(exc).__name__}: {exc})") from None
        self._track_shapes(i, node, outs)
        self.values.update((name, val) for name, val in zip(node.output, outs) if name)

    def _track_shapes(self, i: int, node: Any, outs: Sequence[np.ndarray | Sym | None]) -> None:
        """Refuse what a shape with the batch fixed to 1 would compute differently at batch N.

        A Shape/Size of an input-dependent tensor, and constants computed from it, are ``shape_derived``:
        their values hold the batch (1 here, N at deployment, or what onnxruntime folds from a declared
        ``value_info``), so they may only be a Reshape/Expand target or a ``ConstantOfShape`` size. A
        ``ConstantOfShape`` of one is ``batch_shaped``: one fill value everywhere, right for each row through
        the operators that keep it (``_FILL_KEEPING``), not through a reduction. An empty one is refused (a
        slice past the batch of one). Anything else is refused."""
        if not any(isinstance(v, Sym) for v in outs):
            cond = self.values.get(node.input[0]) if node.op_type == "If" else None
            taint = _constant_taint(node, self.shape_derived, self.batch_shaped, self.values, cond)
            if taint is not None:
                if any(isinstance(v, np.ndarray) and v.size == 0 for v in outs):
                    raise self.fail(
                        node,
                        "a constant computed from the batch's shape has no elements here (a slice past the "
                        "batch of one, whose rows a larger batch would have)",
                    )
                (self.shape_derived if taint == "derived" else self.batch_shaped).update(
                    o for o in node.output
                )
            return
        read = self._reads(i, node)
        derived = [n for n in read if n in self.shape_derived]
        shaped = [n for n in read if n in self.batch_shaped]
        target = len(node.input) > 1 and derived == [node.input[1]] and node.input[0] != node.input[1]
        if not derived and not shaped:
            return
        if node.op_type in ("Reshape", "Expand") and target and not shaped:
            return
        if node.op_type in _FILL_KEEPING and not derived:  # e.g. x concatenated with zeros of its shape
            return
        raise self.fail(
            node,
            "uses the shape of an input-dependent tensor (Shape/Size, whose batch is 1 here and N at "
            "deployment) other than as a Reshape/Expand target or the size of a ConstantOfShape used "
            "elementwise or rearranged, so the translation would compute another function than onnxruntime",
        )

    def _graph_output(self, out_name: str) -> Sym:
        """The graph output's value, checked: computed, input-dependent, of its declared shape and type."""
        if out_name not in self.values:
            raise ModelLoadError(self.path, f"graph output {out_name!r} is never computed")
        out = self.values[out_name]
        if not isinstance(out, Sym):
            raise ModelLoadError(self.path, "the graph output does not depend on the input")
        declared = _static_shape(self.graph.output[0])
        if declared and _conflicts(declared, out.shape, self.batch):
            shown = ", ".join("N" if d is None else str(d) for d in declared)
            raise ModelLoadError(
                self.path, f"graph output is declared with shape ({shown}) but computes shape {out.shape}"
            )
        out_dtype = _elem_dtype(self.graph.output[0])
        if out_dtype is not None and out_dtype not in FLOAT_DTYPES:
            raise ModelLoadError(
                self.path, f"graph output has type {out_dtype}; only float outputs are verified"
            )
        return out

    def _real_inputs(self) -> set[str]:
        """The graph inputs no initializer gives (whatever ``values`` holds for them by now)."""
        given = {t.name for t in self.graph.initializer}
        return {i.name for i in self.graph.input if i.name not in given}

    def _variable_names(self) -> set[str]:
        """The tensors that depend on the input's values (a Shape or Size of one does not)."""
        variable = self._real_inputs()
        for i, node in enumerate(self.graph.node):
            if any(n in variable for n in self._reads(i, node)) and node.op_type not in ("Shape", "Size"):
                variable.update(o for o in node.output if o)
        return variable

    def _check_supported(self) -> None:
        """List every operator that would act on an input-dependent tensor but is not translated."""
        variable = self._real_inputs()
        bad = []
        for i, node in enumerate(self.graph.node):
            if any(n in variable for n in self._reads(i, node)):
                if node.op_type not in VARIABLE_OPS:
                    inner = [n for n in self.implicit[i] if n in variable]
                    bad.append((node, f"; its subgraph reads {', '.join(map(repr, inner))}" if inner else ""))
                if node.op_type not in ("Shape", "Size"):
                    variable.update(o for o in node.output if o)
        if bad:
            listed = ", ".join(f"{n.op_type} ({n.name or 'unnamed'}{why})" for n, why in bad)
            raise UnsupportedLayerError(
                self.path,
                f"unsupported ONNX operators: {listed}; supported on the network's input: "
                f"{', '.join(sorted(VARIABLE_OPS))}",
            )

    # ---- constants ------------------------------------------------------------------------------
    def _fold(self, node: Any) -> list[np.ndarray | None]:
        """A constant-only node's outputs: as onnxruntime computes them (``Constant`` nodes decoded)."""
        if node.op_type == "Constant":
            value = _constant_value(node)
            if value is not None:
                return [value]
        if self.runtime_constants is None:
            self.runtime_constants = self._run_constants()
        try:
            return [np.asarray(self.runtime_constants[o]) if o else None for o in node.output]
        except KeyError:
            raise self.fail(node, "onnxruntime computes no value for it") from None

    def _run_constants(self) -> dict[str, np.ndarray]:
        """Every output of a constant-only node, from one onnxruntime run of the model (on a zero input:
        they do not depend on its values), so that folded constants are the runtime's, bit for bit."""
        import onnx
        from onnx import helper

        assert self.feed is not None
        variable = self._variable_names()
        names = [
            o for i, node in enumerate(self.graph.node)
            if not any(n in variable for n in self._reads(i, node))
            for o in node.output if o
        ]  # fmt: skip
        model = onnx.ModelProto()
        model.CopyFrom(self.model)
        have = {o.name for o in model.graph.output}
        model.graph.output.extend(helper.make_value_info(o, onnx.TypeProto()) for o in names if o not in have)
        name, shape, dtype = self.feed
        try:
            values = ort_session(model.SerializeToString()).run(names, {name: np.zeros(shape, dtype=dtype)})
        except Exception as exc:
            why = first_line(exc, type(exc).__name__)
            raise ModelLoadError(self.path, f"onnxruntime cannot evaluate its constants: {why}") from None
        return {o: np.asarray(v) for o, v in zip(names, values)}

    def _const(self, node: Any, k: int) -> np.ndarray | None:
        """Input ``k`` of ``node`` as a constant (``None`` when absent); a Sym there is refused."""
        name = node.input[k] if k < len(node.input) else ""
        if not name:
            return None
        v = self.values[name]
        if isinstance(v, Sym):
            raise TranslationError(f"input {k} ({name!r}) must be a constant, but it depends on the input")
        return v

    def _ints(self, node: Any, k: int) -> list[int] | None:
        c = self._const(node, k)
        return None if c is None else [int(t) for t in np.asarray(c).reshape(-1)]

    def _float_const(self, c: np.ndarray) -> None:
        dtype = np.asarray(c).dtype
        if dtype.kind != "f":
            raise TranslationError(f"mixes the input with a {dtype} constant (ONNX needs one type)")

    # ---- one node -------------------------------------------------------------------------------
    def _eval(self, index: int, node: Any) -> Sequence[np.ndarray | Sym | None]:
        for n in node.input:
            if n and n not in self.values:
                raise self.fail(node, f"input {n!r} is not defined (the graph is not in topological order)")
        ins = [self.values[n] if n else None for n in node.input]
        for n in self.implicit[index]:  # _check_supported refused these already; kept as an invariant
            if n not in self.values:
                raise self.fail(node, f"its subgraph reads {n!r}, which is not defined before it")
            if isinstance(self.values[n], Sym):
                raise TranslationError(f"its subgraph reads the input-dependent tensor {n!r}")
        nested = [n for sub in _subgraphs(node) for n in _all_nodes(sub)]  # folded by onnxruntime, once
        if node.op_type in _RANDOM_OPS or any(n.op_type in _RANDOM_OPS for n in nested):
            raise TranslationError("random operators cannot be verified (a new draw on every run)")
        if any(n.op_type == "Dropout" and len(n.input) > 2 and n.input[2] for n in nested):
            raise TranslationError("a Dropout with a training_mode input in a subgraph cannot be verified")
        if not any(isinstance(v, Sym) for v in ins):
            if node.op_type == "Dropout":
                self._op_dropout(_Step(index, node, ins, _attrs(node)))
            return self._fold(node)
        rule = _RULES.get(node.op_type)
        if rule is None:
            raise TranslationError("cannot be applied to an input-dependent tensor")
        return rule(self, _Step(index, node, ins, _attrs(node)))

    # ---- the rules of _RULES: one operator on an input-dependent tensor each --------------------
    def _op_relu(self, s: _Step) -> list:
        """``Relu`` and the spellings of ``max(x, 0)`` (anything else is refused); the live tensors of the
        layer are carried along."""
        op, ins, a, t = s.node.op_type, s.ins, s.a, self.tracer
        if op == "LeakyRelu" and float(a.get("alpha", 0.01)) != 0.0:
            raise TranslationError("LeakyRelu with alpha != 0 is not a ReLU (not supported)")
        if op == "Clip":
            if self.opset < 11:
                lo, hi = a.get("min", -np.inf), a.get("max", np.inf)
            else:
                c_lo, c_hi = self._const(s.node, 1), self._const(s.node, 2)
                lo = -np.inf if c_lo is None else float(c_lo)
                hi = np.inf if c_hi is None else float(c_hi)
            if lo != 0.0 or hi != np.inf:
                raise TranslationError(f"Clip to [{lo}, {hi}] is not a ReLU (only Clip(min=0) is supported)")
            if not isinstance(ins[0], Sym):
                raise TranslationError("Clip of a constant by an input-dependent bound is not supported")
        if op == "Max":
            syms = [v for v in ins if isinstance(v, Sym)]
            consts = [v for v in ins if v is not None and not isinstance(v, Sym)]
            if len(ins) != 2 or len(syms) != 1 or np.any(np.asarray(consts[0]) != 0):
                raise TranslationError("only Max(x, 0) (a ReLU) is supported on input-dependent tensors")
            c = np.asarray(consts[0])
            if np.broadcast_shapes(c.shape, syms[0].shape) != syms[0].shape:
                raise TranslationError("Max(x, 0) with a broadcasting zero tensor is not supported")
        sym = next(v for v in s.ins if isinstance(v, Sym))
        live = {
            n: v
            for n, v in self.values.items()
            if isinstance(v, Sym) and self.last_use.get(n, -1) > s.index and v.layer == t.layer
        }
        out, carried = t.relu(sym, list(live.values()))
        for n, v in zip(live, carried):
            self.values[n] = v
        return [out]

    def _op_identity(self, s: _Step) -> list:
        return [s.x]

    def _op_shape(self, s: _Step) -> list:
        shape = np.array(s.x.shape, dtype=np.int64)
        return [shape[s.a.get("start", 0) : s.a.get("end")]]

    def _op_size(self, s: _Step) -> list:
        return [np.array(int(np.prod(np.array(s.x.shape, dtype=np.int64))), dtype=np.int64)]

    def _no_legacy_broadcast(self, s: _Step) -> None:
        """``Add``, ``Sub``, ``Mul``, ``Div`` before opset 7 may broadcast by attribute: refused."""
        if self.opset < 7 and s.a.get("broadcast", 0):
            raise TranslationError("legacy broadcasting (broadcast=1 before opset 7) is not supported")

    def _op_add_sub(self, s: _Step) -> list:
        self._no_legacy_broadcast(s)
        t = self.tracer
        p, q = s.ins
        if s.node.op_type == "Sub":
            q = t.neg(q) if isinstance(q, Sym) else -np.asarray(q)
        if isinstance(p, Sym):
            return [t.add(p, q)]
        return [t.add(q, p)]

    def _op_sum(self, s: _Step) -> list:
        first = next(k for k, v in enumerate(s.ins) if isinstance(v, Sym))
        acc = s.ins[first]
        for v in s.ins[:first] + s.ins[first + 1 :]:
            acc = self.tracer.add(acc, v)
        return [acc]

    def _op_reduce(self, s: _Step) -> list:
        """``ReduceSum`` and ``ReduceMean``: axes as an attribute (older opsets) or as input 1; none given
        reduces every axis (unless ``noop_with_empty_axes``)."""
        axes = s.a.get("axes")
        if axes is None and len(s.node.input) > 1 and s.node.input[1]:
            axes = self._ints(s.node, 1)
        if not axes:
            if s.a.get("noop_with_empty_axes", 0):
                return [s.x]
            axes = None
        mean = s.node.op_type == "ReduceMean"
        return [self.tracer.reduce(s.x, axes, bool(s.a.get("keepdims", 1)), mean)]

    def _op_neg(self, s: _Step) -> list:
        return [self.tracer.neg(s.x)]

    def _op_product(self, s: _Step) -> list:
        """``Mul``, ``Div`` and ``MatMul`` with one constant operand (for ``Div``, the divisor)."""
        t, op = self.tracer, s.node.op_type
        if op != "MatMul":
            self._no_legacy_broadcast(s)
        p, q = s.ins
        if isinstance(p, Sym) and isinstance(q, Sym):
            raise TranslationError("product of two input-dependent tensors is not linear")
        if op == "Div" and not isinstance(p, Sym):
            raise TranslationError("division by an input-dependent tensor is not linear")
        sym, c = (p, q) if isinstance(p, Sym) else (q, p)
        self._float_const(c)
        if op == "Div":
            return [t.div(sym, c)]
        if op == "Mul":
            return [t.mul(sym, c)]
        return [t.matmul(p, q) if isinstance(p, Sym) else t.rmatmul(p, q)]

    def _op_flatten(self, s: _Step) -> list:
        x = s.x
        axis = s.a.get("axis", 1)
        rank = len(x.shape)
        if not -rank <= axis <= rank:
            raise TranslationError(f"axis {axis} out of range for rank {rank}")
        axis = axis + rank if axis < 0 else axis
        return [self.tracer.reshape(x, (int(np.prod(x.shape[:axis])), int(np.prod(x.shape[axis:]))))]

    def _op_reshape(self, s: _Step) -> list:
        x = s.x
        target = self._ints(s.node, 1) if self.opset >= 5 else list(s.a.get("shape", []))
        if target is None:
            raise TranslationError("Reshape needs a shape")
        if target.count(-1) > 1 or any(v < -1 for v in target):
            raise TranslationError(f"invalid Reshape target {target}")
        if not s.a.get("allowzero", 0):
            if any(v == 0 and i >= len(x.shape) for i, v in enumerate(target)):
                raise TranslationError(f"Reshape target {target} copies a dimension that does not exist")
            target = [x.shape[i] if v == 0 else v for i, v in enumerate(target)]
        return [self.tracer.reshape(x, target)]

    def _op_transpose(self, s: _Step) -> list:
        perm = s.a.get("perm", list(reversed(range(len(s.x.shape)))))
        return [self.tracer.transpose(s.x, perm)]

    def _op_expand(self, s: _Step) -> list:
        shape = self._ints(s.node, 1)
        if shape is None:
            raise TranslationError("Expand needs a shape")
        return [self.tracer.expand(s.x, shape)]

    def _op_gather(self, s: _Step) -> list:
        idx = self._const(s.node, 1)
        if not isinstance(s.x, Sym):
            raise TranslationError("gather indices must be constants")
        return [self.tracer.take(s.x, np.asarray(idx), s.a.get("axis", 0))]

    def _op_concat(self, s: _Step) -> list:
        if "axis" not in s.a:
            raise TranslationError("Concat needs an axis")
        return [self.tracer.concat(s.ins, s.a["axis"])]

    def _op_cast(self, s: _Step) -> list:
        try:
            target = np_dtype(s.a["to"])
        except Exception:
            raise TranslationError(f"cast to an unsupported type ({s.a.get('to')})") from None
        return [self.tracer.cast(s.x, target)]

    def _op_dropout(self, s: _Step) -> list:
        """Dropout is the identity only in inference mode; training mode (random masks) is refused."""
        node, a = s.node, s.a
        if self.opset < 7 and int(a.get("is_test", 0)) == 0:
            raise TranslationError("Dropout in training mode (is_test=0) is random, not supported")
        if self.opset >= 12:
            mode = self._const(node, 2)
            ratio = self._const(node, 1)
            if mode is not None and bool(np.asarray(mode).reshape(-1)[0]):
                if ratio is None or float(np.asarray(ratio).reshape(-1)[0]) != 0.0:
                    raise TranslationError("Dropout with training_mode=True is random, not supported")
        if len(node.output) > 1 and node.output[1] and self.last_use.get(node.output[1], -1) >= 0:
            raise TranslationError("the Dropout mask output is used; not supported")
        return [s.x, None]

    def _op_gemm(self, s: _Step) -> list:
        t, node, ins, a = self.tracer, s.node, s.ins, s.a
        alpha, beta = float(a.get("alpha", 1.0)), float(a.get("beta", 1.0))
        if not isinstance(ins[0], Sym) or any(isinstance(v, Sym) for v in ins[1:3]):
            raise TranslationError("only Gemm(input, constant B, constant C) is supported")
        x = ins[0]
        if len(x.shape) != 2:
            raise TranslationError(f"Gemm needs a 2-D input, got shape {x.shape}")
        B = np.asarray(self._const(node, 1))
        self._float_const(B)
        if B.ndim != 2:
            raise TranslationError(f"Gemm needs a 2-D B, got shape {B.shape}")
        if int(a.get("transA", 0)):
            x = t.transpose(x, [1, 0])
        if int(a.get("transB", 0)):
            B = B.T
        out = t.matmul(x, B)
        if alpha != 1.0:
            out = t.mul(out, np.asarray(alpha))
        C = self._const(node, 2)
        if C is not None:
            self._float_const(C)
            out = t.add(out, beta * np.asarray(C, dtype=np.float64))  # exact for beta == 1
            if beta != 1.0:
                out.gamma = chain_factor(out.gamma, UNIT_ROUNDOFF[out.dtype.name], FOLD_U)  # beta * C rounds
        return [out]

    def _op_squeeze(self, s: _Step) -> list:
        """``Squeeze`` and ``Unsqueeze``: axes as an attribute (older opsets) or as input 1."""
        axes = s.a.get("axes")
        if axes is None and len(s.node.input) > 1 and s.node.input[1]:
            axes = self._ints(s.node, 1)
        shape, op = list(s.x.shape), s.node.op_type
        if not axes and op == "Squeeze":  # no axes, or an empty list of them: every dimension of size 1
            return [self.tracer.reshape(s.x, [d for d in shape if d != 1])]
        if axes is None:
            raise TranslationError("Unsqueeze needs axes")
        rank = len(shape) + (len(axes) if op == "Unsqueeze" else 0)
        if any(not -rank <= ax < rank for ax in axes):
            raise TranslationError(f"{op} axes {axes} out of range for rank {rank}")
        norm = sorted(ax + rank if ax < 0 else ax for ax in axes)
        if op == "Squeeze":
            if any(shape[ax] != 1 for ax in norm):
                raise TranslationError(f"Squeeze of a dimension that is not 1 (shape {tuple(shape)})")
            return [self.tracer.reshape(s.x, [d for i, d in enumerate(shape) if i not in norm])]
        if len(set(norm)) != len(norm):
            raise TranslationError(f"Unsqueeze axes {axes} repeat")
        for ax in norm:
            shape.insert(ax, 1)
        return [self.tracer.reshape(s.x, shape)]

    def _op_slice(self, s: _Step) -> list:
        node, x, a = s.node, s.x, s.a
        rank = len(x.shape)
        given: list[Any] = [a.get("starts", []), a.get("ends", []), a.get("axes"), None]
        if self.opset >= 10:
            given = [self._ints(node, k) for k in (1, 2, 3, 4)]
        if given[0] is None or given[1] is None:
            raise TranslationError("Slice needs starts and ends")
        starts, ends = list(given[0]), list(given[1])
        axes = list(range(len(starts))) if given[2] is None else list(given[2])
        steps = [1] * len(starts) if given[3] is None else given[3]
        if not len(starts) == len(ends) == len(axes) == len(steps):
            raise TranslationError("Slice starts/ends/axes/steps have different lengths")
        out = x
        for start, end, ax, step in zip(starts, ends, axes, steps):
            if not -rank <= ax < rank:
                raise TranslationError(f"Slice axis {ax} out of range for rank {rank}")
            out = self.tracer.onnx_slice(out, ax, int(start), int(end), int(step))
        return [out]

    def _op_batchnormalization(self, s: _Step) -> list:
        """Inference-mode batch normalisation: ``(x - mean) / sqrt(var + eps) * scale + B`` per channel."""
        node, ins, a = s.node, s.ins, s.a
        if int(a.get("training_mode", 0)) or (self.opset < 7 and int(a.get("is_test", 0)) == 0):
            raise TranslationError("BatchNormalization in training mode is not supported")
        if len([o for o in node.output if o]) > 1:
            raise TranslationError("BatchNormalization with running-statistics outputs is not supported")
        x = ins[0]
        if any(isinstance(v, Sym) for v in ins[1:]):
            raise TranslationError("BatchNormalization parameters must be constants")
        scale, bias, mean, var = (np.asarray(self._const(node, k), dtype=np.float64) for k in (1, 2, 3, 4))
        eps = float(a.get("epsilon", 1e-5))
        if len(x.shape) < 2:
            raise TranslationError("BatchNormalization needs an input of rank >= 2 (N, C, ...)")
        c = x.shape[1]
        if any(p.shape != (c,) for p in (scale, bias, mean, var)):
            raise TranslationError(f"BatchNormalization parameters do not have {c} channels")
        if np.any(var + eps <= 0):
            raise TranslationError("BatchNormalization variance + epsilon is not positive")
        bshape = (c,) + (1,) * (len(x.shape) - 2)
        t = self.tracer
        u = UNIT_ROUNDOFF[x.dtype.name]
        factor = scale / np.sqrt(var + eps)
        centred = t.add(x, (-mean).reshape(bshape))
        # the runtime's sqrt and division of its float32 parameters round too: 3u on the factor
        scaled = t.mul(centred, factor.reshape(bshape), extra_u=3 * u)
        return [t.add(scaled, bias.reshape(bshape))]


_RULES: dict[str, Callable[[_Converter, _Step], list[np.ndarray | Sym | None]]] = {
    # Clip(min=0), LeakyRelu(alpha=0) and Max(x, 0) are ReLUs
    **dict.fromkeys(("Relu", "LeakyRelu", "Clip", "Max"), _Converter._op_relu),
    **dict.fromkeys(("Add", "Sub"), _Converter._op_add_sub),
    **dict.fromkeys(("Mul", "Div", "MatMul"), _Converter._op_product),
    **dict.fromkeys(("Squeeze", "Unsqueeze"), _Converter._op_squeeze),
    **dict.fromkeys(("ReduceSum", "ReduceMean"), _Converter._op_reduce),
    **{op: getattr(_Converter, f"_op_{op.lower()}") for op in (
        "Identity", "Dropout", "Shape", "Size", "Sum", "Neg", "Gemm", "Flatten", "Reshape", "Transpose",
        "Expand", "Gather", "Concat", "Slice", "Cast", "BatchNormalization",
    )},
}  # fmt: skip
"""How each operator is translated on an input-dependent tensor: op type -> rule (``_op_<op type>``, or
one rule shared by a few operators)."""

VARIABLE_OPS = set(_RULES)
"""Operators translated on input-dependent tensors; constant-only nodes of any operator are folded."""


def read_onnx(path: str | Path, data: bytes | None = None) -> Translation:
    """Convert an ONNX ReLU network (the file's ``data`` when given) into a Network and its arithmetic."""
    path = Path(path)
    try:
        if data is None:
            import onnx  # a path alone: onnx also loads external tensor data next to it

            model = onnx.load(str(path))
        else:
            model = parse_model(data)
    except Exception as exc:  # onnx raises DecodeError, OSError, ValueError...
        raise ModelLoadError(path, f"not a readable ONNX model ({exc.__class__.__name__})") from None
    if not model.graph.node and not model.graph.input:
        raise ModelLoadError(path, "empty ONNX graph (is this really an ONNX model?)")
    translation = _Converter(str(path), model).run()
    if None in translation.input_dims:  # a symbolic batch: each row must be computed on its own
        axis = translation.input_dims.index(None)
        shape = tuple(ROWS_CHECKED if d is None else d for d in translation.input_dims)
        try:
            wide = _Converter(str(path), model, batch=ROWS_CHECKED).run().network
        except ModelLoadError as exc:
            if not _runs_batched(model, shape, translation.input_dtype):
                wide = None  # the graph fixes its batch somewhere: onnxruntime runs one input at a time
            else:
                why = str(exc).removeprefix(f"{path}: ")
                raise UnsupportedLayerError(
                    path, f"onnxruntime runs a batch of {ROWS_CHECKED}, but its translation fails ({why})"
                ) from None
        if wide is not None:
            refuse_mixed_rows(path, wide, shape, axis)
    return translation


def _runs_batched(model: Any, shape: tuple[int, ...], dtype: np.dtype) -> bool:
    """Whether onnxruntime runs the model on an input of ``shape`` (a batch of several inputs)."""
    try:
        session = ort_session(model.SerializeToString())
        session.run(None, {session.get_inputs()[0].name: np.zeros(shape, dtype=dtype)})
    except Exception:  # noqa: BLE001 -- any failure: it cannot run such a batch
        return False
    return True


def onnx_runtime(
    path: str | Path, data: bytes, input_dims: list[int | None], dtype: np.dtype
) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``x (N, n_in) float64 -> y (N, n_out) float64`` that runs the bytes with onnxruntime."""
    try:
        session = ort_session(data)
    except Exception as exc:
        why = first_line(exc, type(exc).__name__)
        raise ModelLoadError(path, f"onnxruntime cannot load the model: {why}") from None
    input_name = session.get_inputs()[0].name
    shape = [1 if d is None else d for d in input_dims]
    batched = bool(input_dims) and input_dims[0] is None and len(shape) == 2

    def one(xi: np.ndarray) -> np.ndarray:
        (y,) = session.run(None, {input_name: xi.reshape(shape).astype(dtype)})
        return np.asarray(y, dtype=np.float64).reshape(-1)

    def run(x: np.ndarray) -> np.ndarray:
        nonlocal batched
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        try:
            if batched:
                with contextlib.suppress(Exception):
                    (y,) = session.run(None, {input_name: x.astype(dtype)})
                    y = np.asarray(y, dtype=np.float64)
                    if y.shape[0] == len(x):
                        return y.reshape(len(x), -1)
                batched = False  # the graph fixes its batch somewhere: one row at a time
            return np.array([one(xi) for xi in x])
        except Exception as exc:
            why = first_line(exc, type(exc).__name__)
            raise ModelLoadError(path, f"onnxruntime cannot run the model: {why}") from None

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
    write_atomic(path, model.SerializeToString())
