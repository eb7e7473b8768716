"""TorchScript model files -> Network, by translating the file's inlined graph through the affine tracer.

Only TorchScript is a closed artifact among ``.pt`` files; a pickled module (recognised without unpickling)
or a ``state_dict`` is refused with the fix, ``colonverify export`` (``loaders.export``). The rules, public
methods of ``_JitFrontend``, are named after the aten operators; constants are folded by torch itself; the
input is one sample ``(1, n)`` of the runtime's ``(N, n)`` batch. Every untranslatable construct is reported
at once.
"""

from __future__ import annotations

import functools
import io
import math
import operator
import re
import shlex
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.affine import AffineTracer, Sym, TranslationError
from colonverify.loaders.model import ROWS_CHECKED, Translation, refuse_mixed_rows
from colonverify.rounding import UNIT_ROUNDOFF


def _torch() -> Any:
    import torch

    return torch


def quiet_load(load: Callable[..., Any], data: bytes, **kwargs: Any) -> Any:
    """``load(data, map_location="cpu", **kwargs)`` (``torch.load``, ``torch.jit.load``) without warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit's deprecation, "Detected pickle protocol 4", ...
        return load(io.BytesIO(data), map_location="cpu", **kwargs)


def script_module(data: bytes) -> Any:
    """The TorchScript module ``data`` holds, or ``None`` when it is not a TorchScript file."""
    try:
        return quiet_load(_torch().jit.load, data)
    except Exception:  # noqa: BLE001 -- not TorchScript
        return None


class _Unsupported(TranslationError):
    """An operator or module outside the translated subset (the message names it, without a prefix)."""


POISON = object()
"""The value of a node that could not be translated; nodes that use it are skipped silently."""

# TorchScript passes dtypes as ScalarType codes (c10/core/ScalarType.h)
_SCALAR_TYPES = {0: "uint8", 1: "int8", 2: "int16", 3: "int32", 4: "int64", 5: "float16", 6: "float32",
                 7: "float64", 11: "bool", 15: "bfloat16"}  # fmt: skip
_SCALAR_CODES = {"float32": 6, "float64": 7}


def _torch_dtype(dtype: Any) -> Any:
    """A torch dtype from a torch dtype or a TorchScript ScalarType code."""
    torch = _torch()
    if isinstance(dtype, int) and not isinstance(dtype, bool):
        if dtype not in _SCALAR_TYPES:
            raise TranslationError(f"unknown ScalarType code {dtype}")
        return getattr(torch, _SCALAR_TYPES[dtype])
    if not isinstance(dtype, torch.dtype):
        raise TranslationError(f"expected a dtype, got {dtype!r}")
    return dtype


def _np_dtype(dtype: Any) -> np.dtype:
    """The numpy dtype of a torch dtype (float32/float64); anything else is refused."""
    torch = _torch()
    dtype = _torch_dtype(dtype)
    if dtype in (torch.float32, torch.float64):
        return np.dtype(str(dtype).removeprefix("torch."))
    raise TranslationError(
        f"arithmetic in {str(dtype).removeprefix('torch.')} is not supported (float32/float64 only)"
    )


def _torch_of(sym: Sym) -> Any:
    return getattr(_torch(), sym.dtype.name)


def _leaves(v: Any) -> Iterable[Any]:
    if isinstance(v, (list, tuple)):
        for item in v:
            yield from _leaves(item)
    elif isinstance(v, dict):
        for item in v.values():
            yield from _leaves(item)
    elif isinstance(v, slice):
        yield from (v.start, v.stop, v.step)
    else:
        yield v


def _map_leaves(v: Any, fn: Callable[[Any], Any]) -> Any:
    if isinstance(v, list):
        return [_map_leaves(i, fn) for i in v]
    if isinstance(v, tuple):
        return tuple(_map_leaves(i, fn) for i in v)
    if isinstance(v, dict):
        return {k: _map_leaves(i, fn) for k, i in v.items()}
    return fn(v)


_RANDOM = {
    "rand", "randn", "randint", "rand_like", "randn_like", "randint_like", "randperm", "normal", "bernoulli",
    "multinomial", "poisson", "uniform", "exponential", "random", "geometric", "cauchy", "log_normal",
}  # fmt: skip
"""Random operators (their in-place ``_`` forms too): the runtime draws new values on every call, so a
value folded once at translation would verify one draw, not the model."""


def _random_op(name: str) -> bool:
    return name.removeprefix("aten::").rstrip("_") in _RANDOM


def _as_int(v: Any) -> int:
    torch = _torch()
    if isinstance(v, torch.Tensor):
        if v.numel() != 1 or v.dtype.is_floating_point:
            raise TranslationError(f"expected an integer, got a tensor of shape {tuple(v.shape)}")
        return int(v.item())
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise TranslationError(f"expected an integer, got {v!r}")
    return int(v)


def _dims(v: Any) -> list[int]:
    if isinstance(v, (list, tuple)):
        return [_as_int(i) for i in v]
    return [_as_int(v)]


_JIT_METADATA = {"aten::size", "aten::dim", "aten::numel", "prim::dtype", "prim::device", "aten::len"}


_TO_INT = ("aten::Int", "aten::IntImplicit", "aten::ScalarImplicit")


class _BatchSize(int):
    """The batch size read from an input-dependent tensor (``x.size(0)``, ``x.shape``, ``x.numel()``): 1 in
    the translation, N at deployment, so it may only shape a reshape or a constant (``_BATCH_SIZE_USES``)."""


_BATCH_SIZE_USES = {
    "aten::view", "aten::reshape", "aten::expand", "prim::ListConstruct", "prim::ListUnpack",
    "prim::TupleConstruct", "prim::TupleUnpack", "prim::TupleIndex", "aten::__getitem__", "aten::len",
    "prim::NumToTensor", *_TO_INT,
    "aten::zeros", "aten::ones", "aten::full", "aten::new_zeros", "aten::new_ones", "aten::new_full",
}  # fmt: skip
"""Operators a ``_BatchSize`` may reach: a reshape, or a constant it shapes (then ``_BATCH_SHAPED_USES``);
a traced ``x.size(0)`` goes through a 0-d tensor, ``prim::NumToTensor`` then ``aten::Int``."""

_BATCH_SHAPED_USES = {
    "aten::add", "aten::sub", "aten::rsub", "aten::mul", "aten::div", "aten::neg", "aten::relu",
    "aten::clamp", "aten::to", "aten::contiguous", "aten::clone", "aten::detach", "prim::ListConstruct",
    "prim::TupleConstruct", "prim::ListUnpack", "prim::TupleUnpack", "prim::TupleIndex", "aten::__getitem__",
    "aten::cat", "aten::concat", "aten::view", "aten::reshape", "aten::flatten", "aten::unsqueeze",
    "aten::squeeze", "aten::transpose", "aten::permute", "aten::t", "aten::expand",
}  # fmt: skip
"""Operators a constant with a batch-sized axis may reach (``zeros(x.size(0), m)``, ``zeros_like(h)``): each
element from the same element of its operands, or rearranged (``cat([x, zeros(x.size(0), 2)], 1)``), so one
row is the same at any batch size; a sum over one is not."""

_GLOBAL_STATE = {
    "is_grad_enabled", "is_autocast_enabled", "is_autocast_cpu_enabled", "is_autocast_cache_enabled",
    "get_autocast_dtype", "get_autocast_gpu_dtype", "get_autocast_cpu_dtype", "is_inference_mode_enabled",
    "get_num_threads", "get_num_interop_threads", "is_anomaly_enabled", "_get_tracing_state",
}  # fmt: skip
"""aten operators that read the runtime's mode (grad, autocast, threads): ``module(x)`` would answer
differently under another mode, so folding one value would verify one mode's function (any aten operator
without arguments is refused too)."""


def _jit_fold_python(name: str, args: list[Any], kwargs: dict[str, Any]) -> tuple[bool, Any]:
    """TorchScript builtins on lists/None/str that ``torch.ops`` cannot be called with from Python."""
    torch = _torch()
    simple: dict[str, Callable] = {
        "__is__": operator.is_, "__isnot__": operator.is_not, "__not__": operator.not_, "len": len,
        "__getitem__": operator.getitem, "__contains__": lambda a, b: b in a, "list": list,
        "format": lambda fmt, *a: fmt.format(*a), "Bool": bool, "Int": int, "Float": float,
        "__and__": operator.and_, "__or__": operator.or_, "eq": operator.eq, "ne": operator.ne,
        "lt": operator.lt, "gt": operator.gt, "le": operator.le, "ge": operator.ge,
    }  # fmt: skip
    if name == "tensor":
        dtype = kwargs.get("dtype", args[1] if len(args) > 1 else None)
        return True, torch.tensor(args[0], dtype=None if dtype is None else _torch_dtype(dtype))
    if name in simple and not any(isinstance(a, torch.Tensor) for a in args):
        return True, simple[name](*args)
    return False, None


def _viewing(rule: Callable) -> Callable:
    """A rule on an input-dependent tensor ``x`` whose result shares memory with it (as torch's views do)."""

    @functools.wraps(rule)
    def wrapped(self: _JitFrontend, input: Any, *args: Any, **kwargs: Any) -> Any:
        x = self._sym(input)
        out = rule(self, x, *args, **kwargs)
        self._view(out, x)
        return out

    return wrapped


class _JitFrontend:
    """Translates the inlined TorchScript graph of a ``ScriptModule``: values, liveness, aliasing, errors.

    Its public methods are the operator rules (aten names and argument order); their ``x`` arguments may
    be a ``Sym`` or a constant (a torch tensor or Python number), with at least one tensor operand a ``Sym``.
    """

    def __init__(self, path: Path, batch: int = 1) -> None:
        self.path = path
        self.batch = batch  # rows of the input: 1 for the verdict's translation, more for ``rows_mixed``
        self.tracer = AffineTracer()
        self.env: dict[Any, Any] = {}
        self.last_use: dict[Any, int] = {}
        self.pos = 0
        self.errors: list[tuple[str, TranslationError]] = []
        self._base: dict[int, int] = {}  # id(Sym) -> id of the tensor whose memory it views
        self._keep: list[Sym] = []  # keeps the ids in _base alive
        self._state: set[int] = set()  # storages of the module's tensors (read through prim::GetAttr)
        self._batch_tensors: dict[int, Any] = {}  # id -> a 0-d tensor holding the batch size (NumToTensor)
        self._batch_shaped: dict[int, Any] = {}  # id -> a constant with a batch-sized axis

    # ---- helpers --------------------------------------------------------------------------------
    def _state_copy(self, v: Any) -> Any:
        """A copy of one of the module's tensors, its storage recorded as state (anything else as it is)."""
        if not isinstance(v, _torch().Tensor):
            return v
        copy = v.detach().clone()
        self._state.add(copy.untyped_storage().data_ptr())
        return copy

    def _is_batch_size(self, v: Any) -> bool:
        return isinstance(v, _BatchSize) or id(v) in self._batch_tensors

    def _sym(self, x: Any, what: str = "this operand") -> Sym:
        if not isinstance(x, Sym):
            raise TranslationError(f"{what} must depend on the network input")
        return x

    def _const(self, c: Any, what: str = "this operand") -> Any:
        if isinstance(c, Sym):
            raise TranslationError(f"{what} must be a constant, but it depends on the network input")
        return c

    def _promote(self, *operands: Any) -> list[Any]:
        """Torch's result dtype; Syms cast to it, constants as the float64 values torch computes with."""
        torch = _torch()
        probes = [torch.empty(o.shape, dtype=_torch_of(o)) if isinstance(o, Sym) else o for o in operands]
        if len(probes) == 2:
            rt = torch.result_type(probes[0], probes[1])
        else:
            rt = functools.reduce(torch.promote_types, [torch.as_tensor(p).dtype for p in probes])
        dtype = _np_dtype(rt)
        out = []
        for o in operands:
            if isinstance(o, Sym):
                out.append(o if o.dtype == dtype else self.tracer.cast(o, dtype))
            else:
                out.append(torch.as_tensor(o).detach().to(rt).double().numpy())
        return out

    def _weight(self, x: Sym, w: Any, what: str) -> np.ndarray:
        torch = _torch()
        w = self._const(w, what)
        if not isinstance(w, torch.Tensor):
            raise TranslationError(f"{what} must be a tensor")
        if _np_dtype(w.dtype) != x.dtype:
            raise TranslationError(
                f"{what} is {str(w.dtype).removeprefix('torch.')} but its input is {x.dtype.name}"
            )
        return w.detach().double().numpy()

    # ---- affine maps ----------------------------------------------------------------------------
    def linear(self, input: Any, weight: Any, bias: Any = None) -> Sym:
        """``x W^T + b`` (``nn.Linear``, ``F.linear``, ``aten::linear``)."""
        x = self._sym(input, "the input of linear")
        W = self._weight(x, weight, "the weight of linear")
        if W.ndim not in (1, 2):
            raise TranslationError(f"linear weight must be 1-D or 2-D, got shape {W.shape}")
        out = self.tracer.matmul(x, W.T)
        if bias is not None:
            out = self.tracer.add(out, self._weight(x, bias, "the bias of linear"))
        return out

    def addmm(self, input: Any, mat1: Any, mat2: Any, beta: Any = 1, alpha: Any = 1) -> Sym:
        """``beta * input + alpha * mat1 @ mat2`` with ``beta == alpha == 1`` (traced old-style Linear)."""
        if beta != 1 or alpha != 1:
            raise _Unsupported("addmm with beta/alpha other than 1")
        x = self._sym(mat1, "mat1 of addmm")
        out = self.tracer.matmul(x, self._weight(x, mat2, "mat2 of addmm"))
        return self.tracer.add(out, self._weight(x, input, "the bias of addmm"))

    def matmul(self, input: Any, other: Any) -> Sym:
        """``a @ b`` with one constant operand."""
        if isinstance(input, Sym) and isinstance(other, Sym):
            raise TranslationError("product of two input-dependent tensors is not linear")
        if isinstance(input, Sym):
            return self.tracer.matmul(input, self._weight(input, other, "the matrix"))
        return self.tracer.rmatmul(self._weight(other, input, "the matrix"), other)

    mm = matmul

    # ---- elementwise arithmetic -----------------------------------------------------------------
    def add(self, input: Any, other: Any, alpha: Any = 1) -> Sym:
        """``input + alpha * other`` (``alpha`` must be 1)."""
        if alpha != 1:
            raise _Unsupported("add/sub with alpha other than 1")
        a, b = self._promote(input, other)
        return self.tracer.add(a, b) if isinstance(a, Sym) else self.tracer.add(b, a)

    def sub(self, input: Any, other: Any, alpha: Any = 1) -> Sym:
        """``input - alpha * other``."""
        if alpha != 1:
            raise _Unsupported("add/sub with alpha other than 1")
        a, b = self._promote(input, other)
        b = self.tracer.neg(b) if isinstance(b, Sym) else -b
        return self.tracer.add(a, b) if isinstance(a, Sym) else self.tracer.add(b, a)

    def rsub(self, input: Any, other: Any, alpha: Any = 1) -> Sym:
        """``other - alpha * input``."""
        return self.sub(other, input, alpha)

    def mul(self, input: Any, other: Any) -> Sym:
        """``input * other`` with one constant operand."""
        if isinstance(input, Sym) and isinstance(other, Sym):
            raise TranslationError("product of two input-dependent tensors is not linear")
        a, b = self._promote(input, other)
        return self.tracer.mul(a, b) if isinstance(a, Sym) else self.tracer.mul(b, a)

    def div(self, input: Any, other: Any, rounding_mode: Any = None) -> Sym:
        """``input / other`` for a constant divisor (true division only)."""
        if rounding_mode is not None:
            raise _Unsupported(f"div with rounding_mode={rounding_mode!r}")
        if isinstance(other, Sym):
            raise TranslationError("division by an input-dependent tensor is not linear")
        a, b = self._promote(input, other)
        return self.tracer.div(a, b)

    def neg(self, input: Any) -> Sym:
        return self.tracer.neg(self._sym(input))

    def relu(self, input: Any) -> Sym:
        """``max(input, 0)``: closes a layer, carrying the tensors still used later."""
        x = self._sym(input)
        live = self._live()
        carry = [s for s in live if s is not x] + [s for s in live if s is x]
        out, carried = self.tracer.relu(x, carry)
        new = {id(old): c for old, c in zip(carry, carried)}
        for old, c in zip(carry, carried):
            self._view(c, old)
        for key, value in self.env.items():
            if any(isinstance(v, Sym) and id(v) in new for v in _leaves(value)):
                self.env[key] = _map_leaves(value, lambda v: new.get(id(v), v) if isinstance(v, Sym) else v)
        return out

    def clamp(self, input: Any, min: Any = None, max: Any = None) -> Sym:
        """``max(input, min)`` without an upper bound: ``relu(x - m) + m`` (a ReLU when ``m == 0``)."""
        torch = _torch()
        if max is not None:
            raise _Unsupported("clamp with max (only clamp(min=...) is a ReLU)")
        if min is None:
            return self._sym(input)
        m = self._const(min, "the bound of clamp")
        if isinstance(m, torch.Tensor) and m.numel() != 1:
            raise _Unsupported("clamp with a tensor bound")
        if float(m) == 0.0:
            return self.relu(input)
        return self.add(self.relu(self.sub(input, m)), m)

    clamp_min = clamp

    def dropout(self, input: Any, p: Any = 0.5, train: Any = False, *_: Any) -> Any:
        """Identity when not training; training-mode dropout is random and refused."""
        if train and p != 0:
            raise _Unsupported("dropout in training mode (random); call model.eval() before saving the model")
        return input

    feature_dropout = alpha_dropout = feature_alpha_dropout = dropout

    def batch_norm(self, input: Any, *args: Any) -> Sym:
        """Inference batch norm ``x * alpha + beta`` per channel (axis 1), as torch's CPU kernel does it.

        ``args``: aten's ``weight, bias, running_mean, running_var, training, momentum, eps, cudnn_enabled``.
        The kernel precomputes ``alpha = w / sqrt(var + eps)`` and ``beta = b - mean * alpha`` in the
        parameters' dtype; ``beta`` is taken from torch itself (the norm of a zero input) and ``alpha``
        carries one extra rounding in the model, in case a kernel computes it differently.
        """
        torch = _torch()
        weight, bias, running_mean, running_var, training, _momentum, eps = args[:7]
        x = self._sym(input, "the input of batch_norm")
        if training:
            raise _Unsupported("BatchNorm in training mode (uses batch statistics); call model.eval()")
        if running_mean is None or running_var is None:
            raise _Unsupported("BatchNorm without running statistics (track_running_stats=False)")
        if len(x.shape) not in (2, 3):
            raise TranslationError(f"batch_norm needs a 2-D or 3-D input, got shape {x.shape}")
        params = [self._const(t, "a BatchNorm parameter") for t in (weight, bias, running_mean, running_var)]
        dt = _torch_of(x)
        for t in params:
            if t is not None and (not isinstance(t, torch.Tensor) or t.dtype != dt):
                raise TranslationError("BatchNorm parameters must be tensors of the input's dtype")
        w, b, rm, rv = params
        with torch.no_grad():
            invstd = 1 / torch.sqrt(rv + float(eps))
            alpha = invstd * w if w is not None else invstd
            zero = torch.zeros((1, *x.shape[1:]), dtype=dt)
            beta = torch.batch_norm(zero, w, b, rm, rv, False, 0.0, float(eps), False)[0]
        shape = (-1,) + (1,) * (len(x.shape) - 2)
        u = UNIT_ROUNDOFF[x.dtype.name]
        y = self.tracer.mul(x, alpha.double().numpy().reshape(shape), extra_u=u)
        return self.tracer.add(y, beta.double().numpy())

    # ---- rearrangements -------------------------------------------------------------------------
    def contiguous(self, input: Any, *args: Any, **kwargs: Any) -> Any:
        """The input itself (the same tensor in torch too: an in-place change shows through both)."""
        return input

    detach = contiguous

    def clone(self, input: Any, *args: Any, **kwargs: Any) -> Any:
        """A copy: a new tensor, which later in-place operations on ``input`` leave as it was."""
        return self.tracer.reshape(input, input.shape) if isinstance(input, Sym) else input

    @_viewing
    def reshape(self, x: Sym, shape: Any) -> Sym:
        """Row-major reshape (one ``-1`` allowed)."""
        return self.tracer.reshape(x, _dims(shape))

    view = reshape

    @_viewing
    def flatten(self, x: Sym, start_dim: Any = 0, end_dim: Any = -1) -> Sym:
        shape = list(x.shape)
        if not shape:
            return self.tracer.reshape(x, (1,))
        s, e = self.tracer._axis(x, _as_int(start_dim)), self.tracer._axis(x, _as_int(end_dim))
        if s > e:
            raise TranslationError("flatten: start_dim is after end_dim")
        return self.tracer.reshape(x, shape[:s] + [int(np.prod(shape[s : e + 1]))] + shape[e + 1 :])

    @_viewing
    def unsqueeze(self, x: Sym, dim: Any) -> Sym:
        shape = list(x.shape)
        d = _as_int(dim)
        d = d + len(shape) + 1 if d < 0 else d
        if not 0 <= d <= len(shape):
            raise TranslationError(f"unsqueeze: dim {dim} out of range for rank {len(shape)}")
        return self.tracer.reshape(x, shape[:d] + [1] + shape[d:])

    @_viewing
    def squeeze(self, x: Sym, dim: Any = None) -> Sym:
        """Remove axes of size 1 (all of them, or those in ``dim``)."""
        shape = list(x.shape)
        axes = range(len(shape)) if dim is None else [self.tracer._axis(x, d) for d in _dims(dim)]
        drop = {a for a in axes if shape[a] == 1}
        return self.tracer.reshape(x, [s for i, s in enumerate(shape) if i not in drop])

    @_viewing
    def permute(self, x: Sym, dims: Any) -> Sym:
        return self.tracer.transpose(x, [self.tracer._axis(x, d) for d in _dims(dims)])

    @_viewing
    def transpose(self, x: Sym, dim0: Any, dim1: Any) -> Sym:
        perm = list(range(len(x.shape)))
        a, b = self.tracer._axis(x, _as_int(dim0)), self.tracer._axis(x, _as_int(dim1))
        perm[a], perm[b] = perm[b], perm[a]
        return self.tracer.transpose(x, perm)

    @_viewing
    def t(self, x: Sym) -> Sym:
        """Transpose of a rank <= 2 tensor."""
        if len(x.shape) > 2:
            raise TranslationError("t() expects a tensor of rank <= 2")
        return x if len(x.shape) < 2 else self.tracer.transpose(x, [1, 0])

    @_viewing
    def numpy_T(self, x: Sym) -> Sym:  # noqa: N802 -- the aten name of Tensor.T
        """All axes reversed (``Tensor.T``)."""
        return self.tracer.transpose(x, list(reversed(range(len(x.shape)))))

    @_viewing
    def expand(self, x: Sym, size: Any, implicit: Any = False) -> Sym:
        """Broadcast to ``size`` (``-1`` keeps an axis)."""
        size = _dims(size)
        shape = list(x.shape)
        lead = len(size) - len(shape)
        out = [shape[i - lead] if s == -1 and i >= lead else s for i, s in enumerate(size)]
        return self.tracer.expand(x, out)

    @_viewing
    def select(self, x: Sym, dim: Any, index: Any) -> Sym:
        """``x.select(dim, index)``: the axis is removed."""
        axis = self.tracer._axis(x, _as_int(dim))
        out = self.tracer.take(x, np.array([_as_int(index)]), axis)
        return self.tracer.reshape(out, [s for i, s in enumerate(out.shape) if i != axis])

    @_viewing
    def slice(self, x: Sym, dim: Any = 0, start: Any = None, end: Any = None, step: Any = 1) -> Sym:
        axis = _as_int(dim)
        lo, hi = (None if v is None else _as_int(v) for v in (start, end))
        return self.tracer.slice(x, axis, lo, hi, _as_int(step))

    def index(self, input: Any, indices: Any) -> Sym:
        """Advanced indexing ``x[..., idx, ...]`` with exactly one index tensor."""
        torch = _torch()
        x = self._sym(input)
        given = [(i, v) for i, v in enumerate(indices) if v is not None]
        if len(given) != 1:
            raise _Unsupported("indexing with several index tensors")
        axis = self.tracer._axis(x, given[0][0])
        idx = self._const(given[0][1], "an index")
        arr = idx.detach().numpy() if isinstance(idx, torch.Tensor) else np.asarray(idx)
        if arr.dtype == np.bool_:
            if arr.ndim != 1 or arr.shape[0] != x.shape[axis]:
                raise TranslationError("a boolean index must be a 1-D mask over one axis")
            arr = np.flatnonzero(arr)
        if arr.dtype.kind not in "iu":
            raise TranslationError(f"index of type {arr.dtype} is not an integer index")
        return self.tracer.take(x, arr.astype(np.int64), axis)

    def cat(self, tensors: Any, dim: Any = 0) -> Sym:
        return self.tracer.concat(self._promote(*tensors), _as_int(dim))

    concat = concatenate = cat

    def sum(self, input: Any, dim: Any = None, keepdim: Any = False, dtype: Any = None) -> Sym:
        """``x.sum(dim, keepdim)`` over the given axes (all without ``dim``), in ``x``'s dtype."""
        return self._reduce(input, dim, keepdim, dtype, mean=False)

    def mean(self, input: Any, dim: Any = None, keepdim: Any = False, dtype: Any = None) -> Sym:
        """``x.mean(dim, keepdim)`` (see ``sum``)."""
        return self._reduce(input, dim, keepdim, dtype, mean=True)

    def _reduce(self, input: Any, dim: Any, keepdim: Any, dtype: Any, mean: bool) -> Sym:
        x = self._sym(input)
        if dtype is not None and _np_dtype(dtype) != x.dtype:
            raise TranslationError("a reduction into another dtype is not supported")
        axes = None if dim is None or dim == [] else _dims(dim)
        return self.tracer.reduce(x, axes, bool(keepdim), mean)

    def zeros_like(self, input: Any, *_: Any) -> Any:
        """Zeros of an input-dependent tensor's shape: a constant with the batch in its shape."""
        return self._filled(input, 0.0)

    def ones_like(self, input: Any, *_: Any) -> Any:
        """Ones of an input-dependent tensor's shape (see ``zeros_like``)."""
        return self._filled(input, 1.0)

    def new_zeros(self, input: Any, size: Any, *_: Any) -> Any:
        """``x.new_zeros(size)``: a constant of ``x``'s dtype (marked when the batch size shapes it)."""
        return _torch().zeros(_dims(size), dtype=_torch_of(self._sym(input)))

    def new_ones(self, input: Any, size: Any, *_: Any) -> Any:
        """``x.new_ones(size)`` (see ``new_zeros``)."""
        return _torch().ones(_dims(size), dtype=_torch_of(self._sym(input)))

    def _filled(self, input: Any, value: float) -> Any:
        x = self._sym(input)
        t = _torch().full(x.shape, value, dtype=_torch_of(x))
        self._batch_shaped[id(t)] = t
        return t

    @_viewing
    def to(self, x: Sym, dtype: Any) -> Sym:
        """Conversion to another float dtype."""
        dtype = _np_dtype(dtype)
        return x if dtype == x.dtype else self.tracer.cast(x, dtype)

    # ---- liveness and the ReLU carry ------------------------------------------------------------
    def _live(self) -> list[Sym]:
        seen: dict[int, Sym] = {}
        for key, value in self.env.items():
            if self.last_use.get(key, -1) > self.pos:
                for leaf in _leaves(value):
                    if isinstance(leaf, Sym) and leaf.layer == self.tracer.layer:
                        seen.setdefault(id(leaf), leaf)
        return list(seen.values())

    def _view(self, out: Any, of: Any) -> None:
        """Record that ``out`` shares memory with ``of`` (for in-place operations)."""
        if isinstance(out, Sym) and isinstance(of, Sym) and out is not of:
            self._base[id(out)] = self._base.get(id(of), id(of))
            self._keep += [out, of]

    def _inplace(self, key: Any, result: Any) -> None:
        """Apply an in-place result: the tensor of env key ``key`` now holds ``result``."""
        old = self.env.get(key)
        torch = _torch()
        if isinstance(old, Sym | torch.Tensor):
            base = self._memory(old)
            for k, v in self.env.items():
                if k == key or self.last_use.get(k, -1) <= self.pos:
                    continue
                for leaf in _leaves(v):
                    # another name for the same tensor (``h.detach()``, ``nn.Identity``, ``.to(same dtype)``
                    # return it, sharing its storage) or a view of it, still used: it would change too (a
                    # constant's view would keep the constant where torch sees the input-dependent result)
                    if isinstance(leaf, Sym | torch.Tensor) and self._memory(leaf) == base:
                        raise _Unsupported("in-place operation on a tensor whose view or alias is used later")
        self.env[key] = result

    def _memory(self, v: Any) -> tuple[str, int]:
        """What a tensor's memory is, to tell aliases: a Sym's base (``_view``), a torch tensor's storage."""
        if isinstance(v, Sym):
            return ("sym", self._base.get(id(v), id(v)))
        return ("torch", v.untyped_storage().data_ptr())

    # ---- the walk and its errors ----------------------------------------------------------------
    def _fail(self) -> None:
        if not self.errors:
            return
        unsupported = any(isinstance(e, _Unsupported) for _, e in self.errors)
        parts = list(dict.fromkeys(f"{err} ({where})" if where else str(err) for where, err in self.errors))
        message = "; ".join(parts)
        if unsupported:
            head = "unsupported constructs: " if len(parts) > 1 else "unsupported construct "
            message = (
                f"{head}{message}; supported: ReLU networks of Linear, BatchNorm1d (eval), Dropout (eval), "
                "Flatten and affine tensor operations (or export the model to ONNX)"
            )
        raise (UnsupportedLayerError if unsupported else ModelLoadError)(self.path, message)

    def _translate(self, module: Any, width: int, dtype: np.dtype) -> Translation:
        graph = module.inlined_graph
        inputs = list(graph.inputs())
        if len(inputs) != 2:
            raise ModelLoadError(
                self.path, f"forward() takes {len(inputs) - 1} arguments; expected exactly one tensor"
            )
        entries, _ = self._index_block(graph, 0)
        self.env[inputs[0].unique()] = module
        self.env[inputs[1].unique()] = self.tracer.input((self.batch, width), dtype)
        self._run_block(entries)
        outs = [self.env.get(v.unique(), POISON) for v in graph.outputs()]
        self._fail()
        out = outs[0] if len(outs) == 1 else outs
        if isinstance(out, (list, tuple)):
            raise ModelLoadError(self.path, f"forward() returns {len(out)} values; expected one tensor")
        if not isinstance(out, Sym):
            raise ModelLoadError(self.path, "the model's output does not depend on its input")
        if not out.shape or out.shape[0] != self.batch:
            raise ModelLoadError(
                self.path,
                f"forward() turns a batch ({self.batch}, {width}) into shape {out.shape}, not "
                f"({self.batch}, m): the model must map a batch (N, n) to (N, m) without mixing or "
                "selecting samples",
            )
        try:
            net, rounding = self.tracer.finish(out)
        except TranslationError as exc:
            raise ModelLoadError(self.path, f"output: {exc}") from None
        except ValueError as exc:
            raise ModelLoadError(self.path, str(exc)) from None
        return Translation(net, rounding, [None, width], dtype)

    def _index_block(self, block: Any, pos: int) -> tuple[list[tuple], int]:
        """Number the nodes depth first and record each value's last use; ``[(node, pos, [(entries, block)
        per sub-block]), ...]`` keeps the node objects (Python wrappers of graph nodes are not stable)."""
        entries = []
        for node in block.nodes():
            pos += 1
            subs: list[tuple] = []
            entries.append((node, pos, subs))
            if node.kind() not in _JIT_METADATA:
                for v in node.inputs():
                    self.last_use[v.unique()] = pos
            for b in node.blocks():
                sub, pos = self._index_block(b, pos)
                subs.append((sub, b))
        pos += 1
        for v in block.outputs():
            self.last_use[v.unique()] = pos
        return entries, pos

    def _where(self, node: Any) -> str:
        hierarchy = node.getModuleHierarchy()
        if hierarchy and "UNKNOWN_INSTANCE" not in hierarchy:
            return "module " + repr(".".join(part.split("(")[0] for part in hierarchy.split(").")))
        m = re.search(r'File "([^"]+)", line (\d+)', node.sourceRange() or "")
        return f"{Path(m.group(1)).name}:{m.group(2)}" if m else ""

    def _run_block(self, entries: list[tuple]) -> None:
        for node, pos, subs in entries:
            self.pos = pos
            values = [self.env.get(v.unique(), POISON) for v in node.inputs()]
            kind = node.kind()
            if kind == "prim::If":
                cond = values[0]
                if cond is POISON or isinstance(cond, Sym):
                    refused = _Unsupported("control flow that depends on the input")
                    self.errors.append((self._where(node), refused))
                    self._fail()
                sub, block = subs[0 if cond else 1]
                self._run_block(sub)
                for out, v in zip(node.outputs(), block.outputs()):
                    self.env[out.unique()] = self.env.get(v.unique(), POISON)
                continue
            poisoned = [POISON] * len(list(node.outputs()))
            try:
                shaped = any(id(v) in self._batch_shaped for v in _leaves(values))
                if shaped and kind not in _BATCH_SHAPED_USES:
                    raise _Unsupported(
                        f"{kind} on a constant shaped by the batch size (zeros(x.size(0), m), "
                        "zeros_like(h)): only elementwise operations give each row what it would get alone"
                    )
                if kind not in _BATCH_SIZE_USES and any(self._is_batch_size(v) for v in _leaves(values)):
                    raise _Unsupported(
                        f"{kind} on the batch size (x.size(0), x.shape[0] or x.numel()): it is 1 here and N "
                        "in a batch, so only a reshape or a constant's shape may use it"
                    )
                if kind.startswith("aten::") and _random_op(kind):
                    raise _Unsupported(f"random operator {kind} (a new draw on every call)")
                if any(v is POISON for v in _leaves(values)):
                    name = kind.removeprefix("aten::").rstrip("_")
                    known = name in _JIT_OPS or name in ("size", "dim", "numel", "type_as")
                    if kind.startswith("aten::") and not known:  # list every unsupported operator at once
                        raise _Unsupported(kind)
                    results = poisoned
                else:
                    results = self._eval(node, kind, values)
            except Exception as exc:  # a TranslationError, or torch failing while folding constants
                if not isinstance(exc, TranslationError):
                    exc = TranslationError(f"{kind}: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                self.errors.append((self._where(node), exc))
                results = poisoned
            sized = shaped or any(self._is_batch_size(v) for v in _leaves(values))
            for out, r in zip(node.outputs(), results):
                if sized and isinstance(r, _torch().Tensor) and kind not in ("prim::NumToTensor",):
                    self._batch_shaped[id(r)] = r  # a constant with the batch in its shape
                self.env[out.unique()] = r

    def _eval(self, node: Any, kind: str, values: list[Any]) -> list[Any]:
        torch = _torch()
        if kind in ("prim::Constant", "prim::GetAttr"):
            # the module's own tensors (attributes, also inside lists and dicts, and the constants a trace
            # captured) as copies whose storages are recorded: a write into one would change every later call
            v = node.output().toIValue() if kind == "prim::Constant" else getattr(values[0], node.s("name"))
            return [_map_leaves(v, self._state_copy)]
        if kind in ("prim::ListConstruct", "prim::TupleConstruct"):
            return [list(values) if kind == "prim::ListConstruct" else tuple(values)]
        if kind in ("prim::ListUnpack", "prim::TupleUnpack"):
            return list(values[0])
        if kind == "prim::TupleIndex":
            return [values[0][_as_int(values[1])]]
        if kind == "prim::RaiseException":
            raise TranslationError(f"forward() raises for a one-sample input: {values[0]}")
        if kind in ("prim::unchecked_cast", "aten::detach"):
            return [values[0]]
        if kind == "prim::Uninitialized":
            return [None]
        if kind == "prim::dtype" and isinstance(values[0], Sym):
            return [_SCALAR_CODES[values[0].dtype.name]]
        if kind == "prim::device" and isinstance(values[0], Sym):
            return [torch.device("cpu")]
        if kind == "prim::NumToTensor":
            t = torch.scalar_tensor(values[0])
            if isinstance(values[0], _BatchSize):
                self._batch_tensors[id(t)] = t
            return [t]
        if kind in _TO_INT and self._is_batch_size(values[0]):
            v = values[0]
            return [_BatchSize(int(v.item()) if isinstance(v, torch.Tensor) else v)]
        if kind == "aten::warn":
            return []
        ns, _, name = kind.partition("::")
        schema = torch._C.parse_schema(node.schema()) if node.schema() != "(no schema)" else None
        if ns == "aten" and (name in _GLOBAL_STATE or (schema is not None and not schema.arguments)):
            raise _Unsupported(f"{kind} (it reads the runtime's mode, so module(x) is not one function)")
        arguments = [] if schema is None else list(schema.arguments)
        written = [i for i, a in enumerate(arguments) if a.alias_info is not None and a.alias_info.is_write]
        inplace = ns == "aten" and name.endswith("_") and not name.startswith("_")
        if written and not (inplace and written == [0]):
            where = ", ".join(repr(arguments[i].name) for i in written)
            raise _Unsupported(f"{kind} writing into its argument {where} (out= or another in-place form)")
        for i in written:
            target = values[i] if i < len(values) else None
            if isinstance(target, torch.Tensor) and target.untyped_storage().data_ptr() in self._state:
                # the module's own tensor changes on every call: its output is not one function
                raise _Unsupported(f"in-place {kind} on a parameter, buffer or constant of the module")
        asked = [v for a, v in zip(arguments, values) if a.name == "dtype" and v is not None]
        wide = any(_torch_dtype(v) == torch.float64 for v in asked)
        if kind == "aten::tensor" and wide and _inexact_in_float32(values[0]):
            # TorchScript builds a float literal tensor through float32: fl32(c), not c (a float32 tensor
            # is fl32(c) either way, as the fold makes it)
            raise _Unsupported("torch.tensor() inside forward of floats that float32 cannot hold exactly")
        if ns == "aten" and any(isinstance(v, Sym) for v in _leaves(values)):
            return [self._symbolic(node, name, schema, values)]
        if ns == "aten" and schema is not None:
            args = [v for a, v in zip(schema.arguments, values) if not a.kwarg_only]
            kwargs = {a.name: v for a, v in zip(schema.arguments, values) if a.kwarg_only}
            done, out = _jit_fold_python(name, args, kwargs)
            if not done:
                overload = getattr(getattr(torch.ops.aten, name), schema.overload_name or "default")
                with torch.no_grad():
                    out = overload(*args, **kwargs)
            return list(out) if len(list(node.outputs())) > 1 else [out]
        raise _Unsupported(kind)

    def _symbolic(self, node: Any, name: str, schema: Any, values: list[Any]) -> Any:
        torch = _torch()
        x = values[0]
        if name == "size":  # any axis of size 1 may be the batch's (after a transpose or an unsqueeze too)
            # (the translation of several rows, for ``rows_mixed`` alone, reads them as plain sizes)
            shape = [_BatchSize(d) if d == 1 and self.batch == 1 else d for d in x.shape]
            return shape if len(values) == 1 else shape[self.tracer._axis(x, _as_int(values[1]))]
        if name == "dim":
            return len(x.shape)
        if name == "numel":
            return _BatchSize(x.size) if self.batch == 1 else x.size
        inplace = name.endswith("_") and not name.startswith("_")
        base = name[:-1] if inplace else name
        overload = schema.overload_name if schema is not None else ""
        if base == "to" or base == "type_as":
            if base == "type_as" or overload == "other":
                other = values[1]
                target = other.dtype if isinstance(other, torch.Tensor) else _torch_of(other)
            else:
                # ``to.dtype``, ``to.device``, ``to.dtype_layout``, ``to.prim_dtype``...: the argument named
                # dtype (its schema type prints as int: TorchScript passes ScalarType codes)
                named = [v for v, a in zip(values[1:], schema.arguments[1:]) if a.name == "dtype"]
                target = next((v for v in named if v is not None), None)
            result = x if target is None else self.to(x, target)
        elif base in ("sum", "mean") and overload in ("", "default"):  # sum(x, *, dtype): every axis
            result = getattr(self, base)(values[0], None, False, *values[1:])
        elif base in _JIT_OPS:
            result = getattr(self, base)(*values)
        else:
            raise _Unsupported(f"aten::{name}")
        if inplace:
            target = values[0]
            dtype = target.dtype if isinstance(target, Sym) else _np_dtype(target.dtype)
            if isinstance(result, Sym) and result.dtype != dtype:
                # an in-place result keeps its target's dtype: torch rounds the promoted value back
                result = self.tracer.cast(result, dtype)
            self._inplace(next(iter(node.inputs())).unique(), result)
        return result


def _inexact_in_float32(data: Any) -> bool:
    """Whether a (nested list of) Python float(s) holds a value float32 cannot represent exactly."""
    if isinstance(data, (list, tuple)):
        return any(_inexact_in_float32(d) for d in data)
    return isinstance(data, float) and math.isfinite(data) and float(np.float32(data)) != data


_JIT_OPS = {name for name in vars(_JitFrontend) if not name.startswith("_")}
"""The aten operators with a rule (the rules are ``_JitFrontend``'s public methods)."""


# ---- files ------------------------------------------------------------------------------------


def _check_dtypes(path: Path, module: Any) -> np.dtype:
    """The model's float dtype (its first parameter's); refuse half/integer/mixed parameters."""
    torch = _torch()
    found: list[tuple[str, Any]] = list(module.named_parameters())
    found += [(n, b) for n, b in module.named_buffers() if b is not None and b.dtype.is_floating_point]
    for name, t in found:
        if t.layout != torch.strided:
            raise UnsupportedLayerError(path, f"parameter {name!r} is {t.layout}: save dense tensors")
        if t.dtype not in (torch.float32, torch.float64):
            raise UnsupportedLayerError(
                path,
                f"parameter {name!r} is {str(t.dtype).removeprefix('torch.')}: only float32 and float64 "
                "models can be verified in their own arithmetic (convert with model.float() before saving)",
            )
    dtypes = {t.dtype for _, t in found}
    if len(dtypes) > 1:
        raise UnsupportedLayerError(
            path, "the model mixes float32 and float64 parameters; convert it to one dtype"
        )
    return np.dtype(np.float64) if dtypes == {torch.float64} else np.dtype(np.float32)


def _check_hooks(path: Path, module: Any) -> None:
    """Refuse forward hooks and ``__call__`` overrides: ``module(x)`` runs them outside ``forward`` (a
    TorchScript submodule's hooks are compiled into its parent's graph and translated with it)."""
    torch = _torch()
    if isinstance(module, torch.jit.ScriptModule):
        c = module._c
        hooks = [("the model", h) for h in (*c._get_forward_hooks(), *c._get_forward_pre_hooks())]
    else:
        hooks = [
            (f"module {name!r}" if name else "the model", h)
            for name, m in module.named_modules()
            for attr in ("_forward_hooks", "_forward_pre_hooks")
            for h in (getattr(m, attr, None) or {}).values()
        ]
        glob = torch.nn.modules.module
        hooks += [("every module", h) for d in ("_global_forward_hooks", "_global_forward_pre_hooks")
                  for h in getattr(glob, d, {}).values()]  # fmt: skip
        if type(module).__call__ is not torch.nn.Module.__call__:
            hooks.append(("the model", type(module).__call__))
    if hooks:
        where, h = hooks[0]
        name = getattr(h, "__name__", type(h).__name__)
        raise UnsupportedLayerError(
            path,
            f"{where} has a forward hook or call override ({name}) that is not part of forward(): remove it "
            "(or fold it into forward) before saving",
        )


def _input_width(path: Path, module: Any, dtype: np.dtype) -> int:
    """The feature width the model accepts: the first Linear/BatchNorm's width that a dry run confirms."""
    torch = _torch()
    candidates: list[int] = []
    for _, m in module.named_modules():
        kind = getattr(m, "original_name", None) or type(m).__name__
        for attr in ("in_features", "num_features") if kind in ("Linear", "BatchNorm1d") else ():
            if isinstance(getattr(m, attr, None), int):
                candidates.append(getattr(m, attr))
    tensors = [p for _, p in module.named_parameters()]
    tensors += [b for _, b in module.named_buffers() if b is not None]  # weights kept as buffers too
    matrices = [p for p in tensors if p.ndim == 2 and p.dtype.is_floating_point]
    candidates += [int(p.shape[1]) for p in matrices]  # nn.Linear's (out, in) and F.linear
    candidates += [int(p.shape[0]) for p in matrices]  # raw ``x @ W`` with W of shape (in, out)
    tried, last = [], ""
    # then every smaller width: an input padded or concatenated before its first Linear (cat([x, zeros]))
    fallback = range(1, max(candidates, default=0))
    for n in dict.fromkeys([*candidates, *fallback]):
        try:
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module(torch.zeros(2, n, dtype=getattr(torch, dtype.name)))
            return n
        except Exception as exc:  # noqa: PERF203  -- any failure means "not this width"
            if n in candidates:
                tried.append(str(n))
                last = last or f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if not tried:
        raise ModelLoadError(path, "cannot infer the input width: the model has no Linear layer")
    raise ModelLoadError(
        path,
        f"cannot infer the input width: forward() fails on a batch of inputs of width "
        f"{', '.join(tried)} ({last})",
    )


def state_dict_of(obj: Any) -> dict[str, Any] | None:
    """The tensors of a ``state_dict`` (a dict of tensors by name, or a checkpoint with one under
    ``"state_dict"``), or ``None`` when ``obj`` is not one."""
    torch = _torch()
    if not isinstance(obj, dict) or not obj or not all(isinstance(k, str) for k in obj):
        return None
    sd = obj["state_dict"] if isinstance(obj.get("state_dict"), dict) else obj
    if not sd or not any(isinstance(v, torch.Tensor) for v in sd.values()):
        return None
    return sd


def _pickled_classes(data: bytes, exc: Exception) -> list[str]:
    """The classes a pickle that ``weights_only=True`` refused would build, read without unpickling it."""
    torch = _torch()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            names = list(torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(data)))
    except Exception:  # noqa: BLE001 -- the legacy (non-zip) format: the refusal names the first one
        names = re.findall(r"GLOBAL ([\w.]+) was not an allowed global", str(exc))
    return list(dict.fromkeys(name.rpartition(".")[2] for name in names))


def _export_fix(path: Path, activation: str | None = None) -> str:
    """The command that turns ``path`` into a closed artifact."""
    onnx = path.with_suffix(".onnx")
    command = f"colonverify export {shlex.quote(str(path))} -o {shlex.quote(str(onnx))}"
    return command + (f" --activation {activation}" if activation else "")


def read_torch(path: str | Path, data: bytes | None = None) -> tuple[Translation, Any]:
    """Translate a TorchScript .pt/.pth file into a Network; also returns the module used for replay (a
    pickled module or a ``state_dict`` is refused without unpickling, with the fix ``colonverify export``)."""
    torch = _torch()
    path = Path(path)
    if data is None:
        data = path.read_bytes()
    script = script_module(data)
    if script is not None:
        _check_hooks(path, script)
        dtype = _check_dtypes(path, script)
        # the dry run calls forward on a copy of its own: the translation and the replay get the module as
        # the file holds it (a forward that changed some state on that call would be refused anyway)
        width = _input_width(path, script_module(data), dtype)
        translation = _JitFrontend(path)._translate(script, width, dtype)
        try:  # the dry run has run it on a batch: each row must be computed on its own
            wide = _JitFrontend(path, batch=ROWS_CHECKED)._translate(script, width, dtype).network
        except ModelLoadError as exc:
            why = str(exc).removeprefix(f"{path}: ")
            raise UnsupportedLayerError(
                path, f"forward() runs on a batch of {ROWS_CHECKED}, but its translation fails ({why})"
            ) from None
        refuse_mixed_rows(path, wide, (ROWS_CHECKED, width), 0)
        return translation, script
    try:
        obj = quiet_load(torch.load, data, weights_only=True)
    except Exception as exc:
        classes = _pickled_classes(data, exc)
        if classes:
            raise ModelLoadError(
                path,
                f"a pickled module (torch.save(module); classes {', '.join(classes[:4])}) is not a closed "
                "artifact: what it computes lives in Python code, not in this file; export what module(x) "
                f"computes, then check the ONNX file: {_export_fix(path)}",
            ) from None
        raise ModelLoadError(path, f"not a readable PyTorch file ({exc.__class__.__name__})") from None
    if state_dict_of(obj) is not None:
        raise ModelLoadError(
            path,
            "a state_dict (weights by name) is not a closed artifact: it does not state the activation "
            "between its layers, so no verdict can be about what it computes; export it with the activation "
            f"the network uses, then check the ONNX file: {_export_fix(path, 'relu')}",
        )
    raise ModelLoadError(
        path,
        f"contains a {type(obj).__name__}, expected a TorchScript model (torch.jit.save; a pickled module or "
        f"a state_dict goes through colonverify export first)",
    )


def torch_runtime(path: Path, module: Any) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``x (N, n_in) float64 -> y (N, n_out) float64`` running the TorchScript module."""
    torch = _torch()
    dtype = getattr(torch, _check_dtypes(path, module).name)  # the dtype the translation was made for

    def run(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        try:
            with torch.no_grad():  # a copy: a forward that writes into its input must not change ``x``
                y = module(torch.tensor(x, dtype=dtype))
        except Exception as exc:  # the file's own code failing on a batch is the file's problem
            raise ModelLoadError(
                path, f"forward() fails on a batch of {len(x)} inputs ({type(exc).__name__})"
            ) from None
        if not isinstance(y, torch.Tensor) or y.ndim == 0 or y.shape[0] != len(x):
            shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise ModelLoadError(
                path, f"forward() maps a batch of {len(x)} inputs to {shape}, not {len(x)} rows"
            )
        return y.detach().cpu().double().numpy().reshape(len(x), -1)

    return run
