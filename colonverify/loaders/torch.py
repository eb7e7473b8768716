"""PyTorch model files -> Network, by translating what the file computes.

Three kinds of file are read, each through the shared symbolic tracer (``colonverify.loaders.affine``):

* a pickled ``nn.Module`` (``torch.save(model)``): its ``forward`` is captured with ``torch.fx`` and the
  fx graph is translated node by node. A ``forward`` that fx cannot trace (data-dependent control flow)
  is refused. Pickles are loaded with ``weights_only=False``: only open model files you trust.
* a TorchScript file (``torch.jit.save``, scripted or traced): its inlined graph is translated node by
  node; ``prim::If`` on constants (shape checks, ``self.training``) takes the branch the runtime takes.
* a ``state_dict`` (a dict of tensors, optionally under ``"state_dict"``): Linear layers in key order
  (the dict's insertion order), a ReLU between consecutive ones.

Both graph frontends share one set of operator rules (``_Ops``), named after the aten operators.
Constants stay torch tensors and are folded by torch itself, so they hold the values the runtime uses;
operations on input-dependent tensors (``Sym``) go to the tracer. The network input is one sample
``(1, n)`` of the ``(N, n)`` batch the runtime receives; ``n`` is the width the model's first layer
accepts. Every construct that cannot be translated exactly is reported at once, with where it is.
"""

from __future__ import annotations

import builtins
import functools
import io
import operator
import re
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.affine import AffineTracer, Sym, TranslationError
from colonverify.loaders.translation import Translation
from colonverify.rounding import UNIT_ROUNDOFF


def _torch() -> Any:
    import torch

    return torch


class _Unsupported(TranslationError):
    """An operator or module outside the translated subset (the message names it)."""


class _Poison:
    """The value of a node that could not be translated; nodes that use it are skipped silently."""


POISON = _Poison()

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
    if dtype == torch.float32:
        return np.dtype(np.float32)
    if dtype == torch.float64:
        return np.dtype(np.float64)
    raise TranslationError(
        f"arithmetic in {str(dtype).removeprefix('torch.')} is not supported (float32/float64 only)"
    )


def _torch_of(sym: Sym) -> Any:
    return getattr(_torch(), sym.dtype.name)


def _is_sym(v: Any) -> bool:
    return isinstance(v, Sym)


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


def _viewing(rule: Callable) -> Callable:
    """Mark a rule whose result shares memory with its input (as torch's views do)."""

    @functools.wraps(rule)
    def wrapped(self: _Ops, input: Any, *args: Any, **kwargs: Any) -> Any:
        out = rule(self, input, *args, **kwargs)
        self._view(out, input)
        return out

    return wrapped


class _Ops:
    """Operator rules shared by the fx and TorchScript frontends (aten names and argument order).

    ``x`` arguments may be a ``Sym`` or a constant (a torch tensor or Python number); rules are only
    called when at least one tensor operand is a ``Sym``.
    """

    tracer: AffineTracer

    # ---- helpers --------------------------------------------------------------------------------
    def _relu_closing(self, x: Sym) -> Sym:  # implemented by the frontend (it knows what is live)
        raise NotImplementedError

    def _sym(self, x: Any, what: str = "this operand") -> Sym:
        if not isinstance(x, Sym):
            raise TranslationError(f"{what} must depend on the network input")
        return x

    def _const(self, c: Any, what: str = "this operand") -> Any:
        if isinstance(c, Sym):
            raise TranslationError(f"{what} must be a constant, but it depends on the network input")
        return c

    def _view(self, out: Any, of: Any) -> None:
        """Record that ``out`` shares memory with ``of`` (the frontend tracks it for in-place ops)."""

    def _promote(self, *operands: Any) -> tuple[Any, list[Any]]:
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
        return rt, out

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
            raise _Unsupported("unsupported construct addmm with beta/alpha other than 1")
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
            raise _Unsupported("unsupported construct add/sub with alpha other than 1")
        _, (a, b) = self._promote(input, other)
        if isinstance(a, Sym):
            return self.tracer.add(a, b)
        return self.tracer.add(b, a)

    def sub(self, input: Any, other: Any, alpha: Any = 1) -> Sym:
        """``input - alpha * other``."""
        if alpha != 1:
            raise _Unsupported("unsupported construct add/sub with alpha other than 1")
        _, (a, b) = self._promote(input, other)
        if isinstance(b, Sym):
            b = self.tracer.neg(b)
        else:
            b = -b
        return self.tracer.add(a, b) if isinstance(a, Sym) else self.tracer.add(b, a)

    def rsub(self, input: Any, other: Any, alpha: Any = 1) -> Sym:
        """``other - alpha * input``."""
        return self.sub(other, input, alpha)

    def mul(self, input: Any, other: Any) -> Sym:
        """``input * other`` with one constant operand."""
        if isinstance(input, Sym) and isinstance(other, Sym):
            raise TranslationError("product of two input-dependent tensors is not linear")
        _, (a, b) = self._promote(input, other)
        return self.tracer.mul(a, b) if isinstance(a, Sym) else self.tracer.mul(b, a)

    def div(self, input: Any, other: Any, rounding_mode: Any = None) -> Sym:
        """``input / other`` for a constant divisor (true division only)."""
        if rounding_mode is not None:
            raise _Unsupported(f"unsupported construct div with rounding_mode={rounding_mode!r}")
        if isinstance(other, Sym):
            raise TranslationError("division by an input-dependent tensor is not linear")
        _, (a, b) = self._promote(input, other)
        return self.tracer.div(a, b)

    def neg(self, input: Any) -> Sym:
        """``-input``."""
        return self.tracer.neg(self._sym(input))

    def relu(self, input: Any) -> Sym:
        """``max(input, 0)``: closes a layer."""
        return self._relu_closing(self._sym(input))

    def clamp(self, input: Any, min: Any = None, max: Any = None) -> Sym:
        """``max(input, min)`` without an upper bound: ``relu(x - m) + m`` (a ReLU when ``m == 0``)."""
        torch = _torch()
        if max is not None:
            raise _Unsupported("unsupported construct clamp with max (only clamp(min=...) is a ReLU)")
        if min is None:
            return self._sym(input)
        m = self._const(min, "the bound of clamp")
        if isinstance(m, torch.Tensor) and m.numel() != 1:
            raise _Unsupported("unsupported construct clamp with a tensor bound")
        if float(m) == 0.0:
            return self.relu(input)
        return self.add(self.relu(self.sub(input, m)), m)

    def clamp_min(self, input: Any, min: Any) -> Sym:
        """``clamp(input, min=min)``."""
        return self.clamp(input, min)

    def dropout(self, input: Any, p: Any = 0.5, train: Any = False) -> Any:
        """Identity when not training; training-mode dropout is random and refused."""
        if train and p != 0:
            raise _Unsupported("dropout in training mode (random); call model.eval() before saving the model")
        return input

    feature_dropout = alpha_dropout = feature_alpha_dropout = dropout

    def batch_norm(
        self,
        input: Any,
        weight: Any,
        bias: Any,
        running_mean: Any,
        running_var: Any,
        training: Any,
        momentum: Any = 0.1,
        eps: Any = 1e-5,
        cudnn_enabled: Any = False,
    ) -> Sym:
        """Inference batch norm ``x * alpha + beta`` per channel (axis 1), as torch's CPU kernel does it.

        The kernel precomputes ``alpha = w / sqrt(var + eps)`` and ``beta = b - mean * alpha`` in the
        parameters' dtype; ``beta`` is taken from torch itself (the norm of a zero input) and ``alpha``
        carries one extra rounding in the model, in case a kernel computes it differently.
        """
        torch = _torch()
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
    def identity(self, input: Any, *args: Any, **kwargs: Any) -> Any:
        """The input itself."""
        return input

    contiguous = detach = identity  # the same tensor in torch too: an in-place change shows through both

    def clone(self, input: Any, *args: Any, **kwargs: Any) -> Any:
        """A copy: a new tensor, which later in-place operations on ``input`` leave as it was."""
        return self.tracer.reshape(input, input.shape) if isinstance(input, Sym) else input

    @_viewing
    def reshape(self, input: Any, shape: Any) -> Sym:
        """Row-major reshape (one ``-1`` allowed)."""
        return self.tracer.reshape(self._sym(input), _dims(shape))

    view = reshape

    @_viewing
    def flatten(self, input: Any, start_dim: Any = 0, end_dim: Any = -1) -> Sym:
        """Merge axes ``start_dim..end_dim``."""
        x = self._sym(input)
        shape = list(x.shape)
        if not shape:
            return self.tracer.reshape(x, (1,))
        s, e = self.tracer._axis(x, _as_int(start_dim)), self.tracer._axis(x, _as_int(end_dim))
        if s > e:
            raise TranslationError("flatten: start_dim is after end_dim")
        return self.tracer.reshape(x, shape[:s] + [int(np.prod(shape[s : e + 1]))] + shape[e + 1 :])

    @_viewing
    def unsqueeze(self, input: Any, dim: Any) -> Sym:
        """Insert an axis of size 1."""
        x = self._sym(input)
        shape = list(x.shape)
        d = _as_int(dim)
        d = d + len(shape) + 1 if d < 0 else d
        if not 0 <= d <= len(shape):
            raise TranslationError(f"unsqueeze: dim {dim} out of range for rank {len(shape)}")
        return self.tracer.reshape(x, shape[:d] + [1] + shape[d:])

    @_viewing
    def squeeze(self, input: Any, dim: Any = None) -> Sym:
        """Remove axes of size 1 (all of them, or those in ``dim``)."""
        x = self._sym(input)
        shape = list(x.shape)
        axes = range(len(shape)) if dim is None else [self.tracer._axis(x, d) for d in _dims(dim)]
        drop = {a for a in axes if shape[a] == 1}
        return self.tracer.reshape(x, [s for i, s in enumerate(shape) if i not in drop])

    @_viewing
    def permute(self, input: Any, dims: Any) -> Sym:
        """Permute the axes."""
        x = self._sym(input)
        return self.tracer.transpose(x, [self.tracer._axis(x, d) for d in _dims(dims)])

    @_viewing
    def transpose(self, input: Any, dim0: Any, dim1: Any) -> Sym:
        """Swap two axes."""
        x = self._sym(input)
        perm = list(range(len(x.shape)))
        a, b = self.tracer._axis(x, _as_int(dim0)), self.tracer._axis(x, _as_int(dim1))
        perm[a], perm[b] = perm[b], perm[a]
        return self.tracer.transpose(x, perm)

    @_viewing
    def t(self, input: Any) -> Sym:
        """Transpose of a rank <= 2 tensor."""
        x = self._sym(input)
        if len(x.shape) > 2:
            raise TranslationError("t() expects a tensor of rank <= 2")
        return x if len(x.shape) < 2 else self.tracer.transpose(x, [1, 0])

    @_viewing
    def numpy_T(self, input: Any) -> Sym:  # noqa: N802 -- the aten name of Tensor.T
        """All axes reversed (``Tensor.T``)."""
        x = self._sym(input)
        return self.tracer.transpose(x, list(reversed(range(len(x.shape)))))

    @_viewing
    def expand(self, input: Any, size: Any, implicit: Any = False) -> Sym:
        """Broadcast to ``size`` (``-1`` keeps an axis)."""
        x = self._sym(input)
        size = _dims(size)
        shape = list(x.shape)
        lead = len(size) - len(shape)
        out = [shape[i - lead] if s == -1 and i >= lead else s for i, s in enumerate(size)]
        return self.tracer.expand(x, out)

    @_viewing
    def select(self, input: Any, dim: Any, index: Any) -> Sym:
        """``x.select(dim, index)``: the axis is removed."""
        x = self._sym(input)
        axis = self.tracer._axis(x, _as_int(dim))
        out = self.tracer.take(x, np.array([_as_int(index)]), axis)
        return self.tracer.reshape(out, [s for i, s in enumerate(out.shape) if i != axis])

    @_viewing
    def slice(self, input: Any, dim: Any = 0, start: Any = None, end: Any = None, step: Any = 1) -> Sym:
        """Python slicing along ``dim``."""
        x = self._sym(input)
        to = lambda v: None if v is None else _as_int(v)  # noqa: E731
        return self.tracer.slice(x, _as_int(dim), to(start), to(end), _as_int(step))

    def _take(self, x: Sym, idx: Any, axis: int) -> Sym:
        torch = _torch()
        idx = self._const(idx, "an index")
        arr = idx.detach().numpy() if isinstance(idx, torch.Tensor) else np.asarray(idx)
        if arr.dtype == np.bool_:
            if arr.ndim != 1 or arr.shape[0] != x.shape[axis]:
                raise TranslationError("a boolean index must be a 1-D mask over one axis")
            arr = np.flatnonzero(arr)
        if arr.dtype.kind not in "iu":
            raise TranslationError(f"index of type {arr.dtype} is not an integer index")
        return self.tracer.take(x, arr.astype(np.int64), axis)

    def index(self, input: Any, indices: Any) -> Sym:
        """Advanced indexing ``x[..., idx, ...]`` with exactly one index tensor."""
        x = self._sym(input)
        given = [(i, v) for i, v in enumerate(indices) if v is not None]
        if len(given) != 1:
            raise _Unsupported("unsupported construct indexing with several index tensors")
        axis, idx = given[0]
        return self._take(x, idx, self.tracer._axis(x, axis))

    def cat(self, tensors: Any, dim: Any = 0) -> Sym:
        """Concatenate along ``dim``."""
        _, vals = self._promote(*tensors)
        return self.tracer.concat(vals, _as_int(dim))

    concat = concatenate = cat

    @_viewing
    def to(self, input: Any, dtype: Any) -> Sym:
        """Conversion to another float dtype."""
        x = self._sym(input)
        dtype = _np_dtype(dtype)
        return x if dtype == x.dtype else self.tracer.cast(x, dtype)

    # ---- Python indexing (fx) -------------------------------------------------------------------
    def getitem(self, x: Sym, idx: Any) -> Sym:
        """``x[idx]`` with ints, slices, None, Ellipsis and at most one integer list/tensor index."""
        torch = _torch()
        items = list(idx) if isinstance(idx, tuple) else [idx]
        if sum(i is Ellipsis for i in items) > 1:
            raise TranslationError("an index can have only one Ellipsis")
        consumed = sum(i is not None and i is not Ellipsis for i in items)
        if Ellipsis in items:
            k = items.index(Ellipsis)
            items[k : k + 1] = [builtins.slice(None)] * (len(x.shape) - consumed)
        if sum(isinstance(i, (list, torch.Tensor, np.ndarray)) for i in items) > 1:
            raise _Unsupported("unsupported construct indexing with several index tensors")
        axis = 0
        for item in items:
            if item is None:
                x = self.unsqueeze(x, axis)
                axis += 1
            elif isinstance(item, builtins.slice):
                x = self.slice(x, axis, item.start, item.stop, 1 if item.step is None else item.step)
                axis += 1
            elif isinstance(item, (list, torch.Tensor, np.ndarray)):
                if isinstance(item, torch.Tensor) and item.ndim == 0 and not item.dtype.is_floating_point:
                    x = self.select(x, axis, item)
                    continue
                x = self._take(x, item, self.tracer._axis(x, axis))
                axis += np.asarray(item).ndim if not isinstance(item, torch.Tensor) else item.ndim
            else:
                x = self.select(x, axis, item)
        return x


class _Frontend(_Ops):
    """State shared by the two graph walkers: values, liveness, aliasing and collected errors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.tracer = AffineTracer()
        self.env: dict[Any, Any] = {}
        self.last_use: dict[Any, int] = {}
        self.pos = 0
        self.errors: list[tuple[str, TranslationError]] = []
        self._base: dict[int, int] = {}  # id(Sym) -> id of the tensor whose memory it views
        self._keep: list[Sym] = []  # keeps the ids in _base alive

    # ---- liveness and the ReLU carry ------------------------------------------------------------
    def _live(self) -> list[Sym]:
        seen: dict[int, Sym] = {}
        for key, value in self.env.items():
            if self.last_use.get(key, -1) > self.pos:
                for leaf in _leaves(value):
                    if isinstance(leaf, Sym) and leaf.layer == self.tracer.layer:
                        seen.setdefault(id(leaf), leaf)
        return list(seen.values())

    def _relu_closing(self, x: Sym) -> Sym:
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

    def _view(self, out: Any, of: Any) -> None:
        """Record that ``out`` shares memory with ``of`` (for in-place operations)."""
        if isinstance(out, Sym) and isinstance(of, Sym) and out is not of:
            self._base[id(out)] = self._base.get(id(of), id(of))
            self._keep += [out, of]

    def _inplace(self, key: Any, target: Any, result: Any, out_key: Any) -> None:
        """Apply an in-place result: ``target`` (env key ``key``) now holds ``result``."""
        old = self.env.get(key)
        if isinstance(old, Sym):
            base = self._base.get(id(old), id(old))
            for k, v in self.env.items():
                if k in (key, out_key) or self.last_use.get(k, -1) <= self.pos:
                    continue
                for leaf in _leaves(v):
                    # another name for the same tensor (``h.detach()``, ``nn.Identity``, ``.to(same dtype)``
                    # return it, sharing its storage) or a view of it, still used: it would change too
                    if isinstance(leaf, Sym) and self._base.get(id(leaf), id(leaf)) == base:
                        raise _Unsupported(
                            "unsupported construct in-place operation on a tensor whose view or alias is "
                            "used later"
                        )
        if key is not None:
            self.env[key] = result

    # ---- errors ---------------------------------------------------------------------------------
    def _fail(self) -> None:
        if not self.errors:
            return
        unsupported = any(isinstance(e, _Unsupported) for _, e in self.errors)
        parts: list[str] = []
        for where, err in self.errors:
            text = str(err).removeprefix("unsupported construct ")
            part = f"{text} ({where})" if where else text
            if part not in parts:
                parts.append(part)
        if unsupported:
            message = "unsupported constructs: " if len(parts) > 1 else "unsupported construct "
        else:
            message = ""
        message += "; ".join(parts)
        if unsupported:
            message += (
                "; supported: ReLU networks of Linear, BatchNorm1d (eval), Dropout (eval), Flatten and "
            )
            message += "affine tensor operations (or export the model to ONNX)"
        raise (UnsupportedLayerError if unsupported else ModelLoadError)(self.path, message)

    def _finish(self, out: Any, width: int) -> Translation:
        self._fail()
        if isinstance(out, (list, tuple)):
            raise ModelLoadError(self.path, f"forward() returns {len(out)} values; expected one tensor")
        if not isinstance(out, Sym):
            raise ModelLoadError(self.path, "the model's output does not depend on its input")
        if not out.shape or out.shape[0] != 1:
            raise ModelLoadError(
                self.path,
                f"forward() turns one sample (1, {width}) into shape {out.shape}, not (1, m): the model "
                "must map a batch (N, n) to (N, m) without mixing or selecting samples",
            )
        try:
            net, rounding = self.tracer.finish(out)
        except TranslationError as exc:
            raise ModelLoadError(self.path, f"output: {exc}") from None
        except ValueError as exc:
            raise ModelLoadError(self.path, str(exc)) from None
        return Translation(net, rounding, [None, width], self.tracer.input_dtype)


# ---- torch.fx (pickled modules) ---------------------------------------------------------------


def _fx_tables() -> tuple[dict[Any, Callable], dict[str, Callable], dict[type, Callable]]:
    """fx call_function targets, call_method names and leaf modules -> rules (Python signatures)."""
    torch = _torch()
    F = torch.nn.functional
    nn = torch.nn

    def relu(f, input, inplace=False):  # noqa: ANN001, ANN202
        return f.relu(input), bool(inplace)

    def dropout(f, input, p=0.5, training=True, inplace=False):  # noqa: ANN001, ANN202
        return f.dropout(input, p, training)

    def bn(
        f, input, running_mean, running_var, weight=None, bias=None, training=False, momentum=0.1, eps=1e-5
    ):  # noqa: ANN001, ANN202, E501
        return f.batch_norm(input, weight, bias, running_mean, running_var, training, momentum, eps)

    def flatten(f, input, start_dim=0, end_dim=-1):  # noqa: ANN001, ANN202
        return f.flatten(input, start_dim, end_dim)

    def clamp(f, input, min=None, max=None):  # noqa: ANN001, ANN202
        return f.clamp(input, min, max)

    def shape_args(rule):  # noqa: ANN001, ANN202
        def bound(f, input, *shape, **kwargs):  # noqa: ANN001, ANN202
            shape = shape[0] if len(shape) == 1 and isinstance(shape[0], (list, tuple)) else shape
            return rule(f, input, list(shape), **kwargs)

        return bound

    def to(f, input, *args, **kwargs):  # noqa: ANN001, ANN202
        dtypes = [a for a in [*args, kwargs.get("dtype")] if isinstance(a, torch.dtype)]
        dtypes += [a.dtype for a in args if isinstance(a, torch.Tensor)]
        dtypes += [a.dtype for a in args if isinstance(a, Sym)]
        return f.to(input, dtypes[0]) if dtypes else input

    def as_type(dtype):  # noqa: ANN001, ANN202
        return lambda f, input, *a, **k: f.to(input, dtype)

    def inplace(rule):  # noqa: ANN001, ANN202
        return lambda f, *a, **k: (rule(f, *a, **k), True)

    def op(name):  # noqa: ANN001, ANN202
        return lambda f, *a, **k: getattr(f, name)(*a, **k)

    functions: dict[Any, Callable] = {
        torch.relu: relu, F.relu: relu, torch.relu_: inplace(op("relu")), F.relu_: inplace(op("relu")),
        operator.add: op("add"), torch.add: op("add"), operator.sub: op("sub"), torch.sub: op("sub"),
        torch.subtract: op("sub"), torch.rsub: op("rsub"), operator.mul: op("mul"), torch.mul: op("mul"),
        torch.multiply: op("mul"), operator.truediv: op("div"), torch.div: op("div"),
        torch.true_divide: op("div"), torch.divide: op("div"), operator.neg: op("neg"), torch.neg: op("neg"),
        torch.negative: op("neg"), operator.pos: op("identity"),
        operator.iadd: inplace(op("add")), operator.isub: inplace(op("sub")),
        operator.imul: inplace(op("mul")), operator.itruediv: inplace(op("div")),
        operator.getitem: op("getitem"), torch.cat: op("cat"), torch.concat: op("cat"),
        torch.concatenate: op("cat"), torch.flatten: flatten, torch.reshape: op("reshape"),
        operator.matmul: op("matmul"), torch.matmul: op("matmul"), torch.mm: op("matmul"),
        F.linear: op("linear"), torch.addmm: op("addmm"), torch.clamp: clamp, torch.clip: clamp,
        torch.clamp_min: op("clamp_min"), F.dropout: dropout, F.alpha_dropout: dropout,
        F.batch_norm: bn, torch.t: op("t"), torch.transpose: op("transpose"), torch.permute: op("permute"),
        torch.unsqueeze: op("unsqueeze"), torch.squeeze: op("squeeze"), torch.select: op("select"),
    }  # fmt: skip

    def type_as(f, input, other):  # noqa: ANN001, ANN202
        return f.to(input, getattr(torch, other.dtype.name) if isinstance(other, Sym) else other.dtype)

    methods: dict[str, Callable] = {
        "relu": relu, "relu_": inplace(op("relu")), "add": op("add"), "add_": inplace(op("add")),
        "sub": op("sub"), "sub_": inplace(op("sub")), "mul": op("mul"), "mul_": inplace(op("mul")),
        "div": op("div"), "div_": inplace(op("div")), "neg": op("neg"), "neg_": inplace(op("neg")),
        "matmul": op("matmul"), "mm": op("matmul"), "clamp": clamp, "clamp_min": op("clamp_min"),
        "clamp_": lambda f, *a, **k: (clamp(f, *a, **k), True), "flatten": flatten,
        "view": shape_args(op("reshape")), "reshape": shape_args(op("reshape")),
        "permute": shape_args(op("permute")), "expand": shape_args(op("expand")),
        "__getitem__": op("getitem"), "t": op("t"), "transpose": op("transpose"),
        "unsqueeze": op("unsqueeze"), "squeeze": op("squeeze"), "select": op("select"),
        "contiguous": op("identity"), "detach": op("identity"), "clone": op("clone"), "to": to,
        "float": as_type(torch.float32), "double": as_type(torch.float64), "half": as_type(torch.float16),
        "bfloat16": as_type(torch.bfloat16), "type_as": type_as,
    }  # fmt: skip

    def linear_mod(f, m, x):  # noqa: ANN001, ANN202
        return f.linear(x, m.weight, m.bias)

    def relu_mod(f, m, x):  # noqa: ANN001, ANN202
        return f.relu(x), bool(m.inplace)

    def bn_mod(f, m, x):  # noqa: ANN001, ANN202
        return f.batch_norm(x, m.weight, m.bias, m.running_mean, m.running_var, m.training, m.momentum, m.eps)

    def dropout_mod(f, m, x):  # noqa: ANN001, ANN202
        return f.dropout(x, m.p, m.training)

    modules: dict[type, Callable] = {
        nn.Linear: linear_mod, nn.ReLU: relu_mod, nn.BatchNorm1d: bn_mod, nn.Dropout: dropout_mod,
        nn.AlphaDropout: dropout_mod, nn.Identity: lambda f, m, x: x,
        nn.Flatten: lambda f, m, x: f.flatten(x, m.start_dim, m.end_dim),
    }  # fmt: skip
    return functions, methods, modules


_FX_METADATA = {"size", "dim", "numel"}
_FX_ATTRS = {"shape", "dtype", "ndim", "device"}


def _fx_is_metadata(node: Any) -> bool:
    if node.op == "call_method":
        return node.target in _FX_METADATA
    if node.op == "call_function" and node.target is builtins.getattr:
        return len(node.args) > 1 and node.args[1] in _FX_ATTRS
    return node.op == "call_function" and node.target is _torch().numel


class _FxFrontend(_Frontend):
    """Translates a ``torch.fx`` graph of a module's forward."""

    def run(self, module: Any, gm: Any, width: int, dtype: np.dtype) -> Translation:
        torch = _torch()
        self.module = gm
        self.functions, self.methods, self.modules = _fx_tables()
        nodes = list(gm.graph.nodes)
        for i, node in enumerate(nodes):
            if _fx_is_metadata(node):
                continue
            for inp in node.all_input_nodes:
                self.last_use[inp] = i
        placeholders = [n for n in nodes if n.op == "placeholder" and not n.args]
        if len(placeholders) != 1:
            raise ModelLoadError(
                self.path, f"forward() takes {len(placeholders)} tensor arguments; expected exactly one"
            )
        out: Any = None
        for i, node in enumerate(nodes):
            self.pos = i
            if node.op == "placeholder":
                self.env[node] = self.tracer.input((1, width), dtype) if not node.args else node.args[0]
                continue
            if node.op == "output":
                out = self._arg(node.args[0])
                break
            args, kwargs = self._arg(node.args), self._arg(node.kwargs)
            if any(isinstance(v, _Poison) for v in _leaves([args, kwargs])):
                unknown = self._unknown(node)
                if unknown:  # list every unsupported construct at once
                    self.errors.append((self._where(node), _Unsupported(f"unsupported construct {unknown}")))
                self.env[node] = POISON
                continue
            try:
                with torch.no_grad():
                    self.env[node] = self._eval(node, args, kwargs)
            except TranslationError as exc:
                self.errors.append((self._where(node), exc))
                self.env[node] = POISON
            except Exception as exc:  # torch errors while folding constants
                self.errors.append((self._where(node), TranslationError(f"{type(exc).__name__}: {exc}")))
                self.env[node] = POISON
        return self._finish(out, width)

    def _unknown(self, node: Any) -> str | None:
        """The name of the construct if this frontend has no rule for it."""
        if node.op == "call_module":
            mod = self.module.get_submodule(node.target)
            return None if type(mod) in self.modules else type(mod).__name__
        if node.op == "call_function" and node.target not in self.functions:
            return None if node.target is builtins.getattr else self._function_name(node.target)
        if node.op == "call_method" and node.target not in self.methods and node.target not in _FX_METADATA:
            return f"Tensor.{node.target}"
        return None

    @staticmethod
    def _function_name(fn: Any) -> str:
        name = getattr(fn, "__name__", str(fn))
        mod = getattr(fn, "__module__", None) or ""
        return f"{mod}.{name}" if mod else name

    def _where(self, node: Any) -> str:
        if node.op == "call_module":
            return f"module {node.target!r}"
        return f"node {node.name!r}"

    def _arg(self, a: Any) -> Any:
        fx = _torch().fx
        if isinstance(a, fx.Node):
            return self.env[a]
        if isinstance(a, (list, tuple)):
            return type(a)(self._arg(i) for i in a)
        if isinstance(a, dict):
            return {k: self._arg(v) for k, v in a.items()}
        if isinstance(a, slice):
            return slice(self._arg(a.start), self._arg(a.stop), self._arg(a.step))
        return a

    def _eval(self, node: Any, args: tuple, kwargs: dict) -> Any:
        torch = _torch()
        if node.op == "get_attr":
            obj: Any = self.module
            for part in node.target.split("."):
                obj = getattr(obj, part)
            return obj.detach().clone() if isinstance(obj, torch.Tensor) else obj
        if node.op in ("call_function", "call_method"):
            name = node.target if isinstance(node.target, str) else getattr(node.target, "__name__", "")
            if _random_op(name):
                raise _Unsupported(f"unsupported construct random operator {name} (a new draw on every call)")
        symbolic = any(isinstance(v, Sym) for v in _leaves([args, kwargs]))
        if node.op == "call_module":
            mod = self.module.get_submodule(node.target)
            if not symbolic:
                return mod(*args, **kwargs)
            rule = self.modules.get(type(mod))
            if rule is None:
                raise _Unsupported(f"unsupported construct {type(mod).__name__}")
            return self._apply(node, rule(self, mod, *args, **kwargs), args)
        if node.op == "call_function":
            if node.target is builtins.getattr and isinstance(args[0], Sym):
                return self._attr(args[0], args[1])
            if not symbolic:
                return node.target(*args, **kwargs)
            rule = self.functions.get(node.target)
            if rule is None:
                raise _Unsupported(f"unsupported construct {self._function_name(node.target)}")
            return self._apply(node, rule(self, *args, **kwargs), args)
        if node.op == "call_method":
            name = node.target
            if not isinstance(args[0], Sym):
                if not symbolic:
                    return getattr(args[0], name)(*args[1:], **kwargs)
            elif name in _FX_METADATA:
                return self._metadata(args[0], name, *args[1:], **kwargs)
            rule = self.methods.get(name)
            if rule is None:
                raise _Unsupported(f"unsupported construct Tensor.{name}")
            return self._apply(node, rule(self, *args, **kwargs), args)
        raise _Unsupported(f"unsupported construct fx {node.op}")

    def _apply(self, node: Any, result: Any, args: tuple) -> Any:
        inplace = False
        if isinstance(result, tuple) and len(result) == 2 and isinstance(result[1], bool):
            result, inplace = result
        src = args[0] if args else None
        if inplace:
            first = node.args[0] if node.args else None
            self._inplace(first, src, result, node)
        return result

    def _metadata(self, x: Sym, name: str, *args: Any, **kwargs: Any) -> Any:
        torch = _torch()
        if name == "size":
            dim = args[0] if args else kwargs.get("dim")
            return torch.Size(x.shape) if dim is None else x.shape[self.tracer._axis(x, dim)]
        if name == "dim":
            return len(x.shape)
        return x.size

    def _attr(self, x: Sym, name: str) -> Any:
        torch = _torch()
        if name == "shape":
            return torch.Size(x.shape)
        if name == "dtype":
            return getattr(torch, x.dtype.name)
        if name == "ndim":
            return len(x.shape)
        if name == "device":
            return torch.device("cpu")
        if name == "T":
            return self.numpy_T(x)
        raise _Unsupported(f"unsupported construct Tensor.{name}")


# ---- TorchScript ------------------------------------------------------------------------------

_JIT_METADATA = {"aten::size", "aten::dim", "aten::numel", "prim::dtype", "prim::device", "aten::len"}
_JIT_OPS = {"linear", "addmm", "matmul", "mm", "add", "sub", "rsub", "mul", "div", "neg", "relu", "clamp",
            "clamp_min", "dropout", "feature_dropout", "alpha_dropout", "feature_alpha_dropout", "batch_norm",
            "contiguous", "detach", "clone", "reshape", "view", "flatten", "unsqueeze", "squeeze", "permute",
            "transpose", "t", "numpy_T", "expand", "select", "slice", "index", "cat", "concat",
            "concatenate"}  # fmt: skip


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


class _JitFrontend(_Frontend):
    """Translates the inlined TorchScript graph of a ``ScriptModule``."""

    def run(self, module: Any, width: int, dtype: np.dtype) -> Translation:
        graph = module.inlined_graph
        inputs = list(graph.inputs())
        if len(inputs) != 2:
            raise ModelLoadError(
                self.path, f"forward() takes {len(inputs) - 1} arguments; expected exactly one tensor"
            )
        entries, _ = self._index_block(graph, 0)
        self.env[inputs[0].unique()] = module
        self.env[inputs[1].unique()] = self.tracer.input((1, width), dtype)
        self._run_block(entries)
        outs = [self.env.get(v.unique(), POISON) for v in graph.outputs()]
        self._fail()
        return self._finish(outs[0] if len(outs) == 1 else outs, width)

    def _index_block(self, block: Any, pos: int) -> tuple[list[tuple], int]:
        """Number the nodes depth first and record each value's last use (its position).

        Returns ``[(node, pos, [(entries, block) per sub-block]), ...]``: the walk keeps the node
        objects, so execution meets the same ones (Python wrappers of graph nodes are not stable).
        """
        entries = []
        for node in block.nodes():
            pos += 1
            here = pos
            if node.kind() not in _JIT_METADATA:
                for v in node.inputs():
                    self.last_use[v.unique()] = pos
            subs = []
            for b in node.blocks():
                sub, pos = self._index_block(b, pos)
                subs.append((sub, b))
            entries.append((node, here, subs))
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
            if kind.startswith("aten::") and _random_op(kind):
                err = _Unsupported(f"unsupported construct random operator {kind} (a new draw on every call)")
                self.errors.append((self._where(node), err))
                for out in node.outputs():
                    self.env[out.unique()] = POISON
                continue
            if kind == "prim::If":
                cond = values[0]
                if isinstance(cond, (Sym, _Poison)):
                    err = _Unsupported("unsupported construct control flow that depends on the input")
                    self.errors.append((self._where(node), err))
                    self._fail()
                sub, block = subs[0 if cond else 1]
                self._run_block(sub)
                for out, v in zip(node.outputs(), block.outputs()):
                    self.env[out.unique()] = self.env.get(v.unique(), POISON)
                continue
            if any(isinstance(v, _Poison) for v in _leaves(values)):
                name = kind.removeprefix("aten::").rstrip("_")
                known = name in _JIT_OPS or name in ("size", "dim", "numel", "to", "type_as")
                if kind.startswith("aten::") and not known:  # list every unsupported operator at once
                    self.errors.append((self._where(node), _Unsupported(f"unsupported construct {kind}")))
                for out in node.outputs():
                    self.env[out.unique()] = POISON
                continue
            try:
                results = self._eval(node, kind, values)
            except TranslationError as exc:
                self.errors.append((self._where(node), exc))
                results = [POISON] * len(list(node.outputs()))
            except Exception as exc:  # torch errors while folding constants
                err = TranslationError(f"{kind}: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                self.errors.append((self._where(node), err))
                results = [POISON] * len(list(node.outputs()))
            for out, r in zip(node.outputs(), results):
                self.env[out.unique()] = r

    def _eval(self, node: Any, kind: str, values: list[Any]) -> list[Any]:
        torch = _torch()
        if kind == "prim::Constant":
            v = node.output().toIValue()
            return [v.clone() if isinstance(v, torch.Tensor) else v]
        if kind == "prim::GetAttr":
            v = getattr(values[0], node.s("name"))
            return [v.detach().clone() if isinstance(v, torch.Tensor) else v]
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
            return [torch.scalar_tensor(values[0])]
        if kind == "aten::warn":
            return []
        ns, _, name = kind.partition("::")
        schema = torch._C.parse_schema(node.schema()) if node.schema() != "(no schema)" else None
        symbolic = any(isinstance(v, Sym) for v in _leaves(values))
        if ns == "aten" and symbolic:
            return [self._symbolic(node, name, schema, values)]
        if ns == "aten" and schema is not None:
            args, kwargs = [], {}
            for a, v in zip(schema.arguments, values):
                if a.kwarg_only:
                    kwargs[a.name] = v
                else:
                    args.append(v)
            done, out = _jit_fold_python(name, args, kwargs)
            if not done:
                overload = getattr(getattr(torch.ops.aten, name), schema.overload_name or "default")
                with torch.no_grad():
                    out = overload(*args, **kwargs)
            outs = list(out) if len(list(node.outputs())) > 1 else [out]
            return outs
        raise _Unsupported(f"unsupported construct {kind}")

    def _symbolic(self, node: Any, name: str, schema: Any, values: list[Any]) -> Any:
        torch = _torch()
        x = values[0]
        if name == "size":
            return list(x.shape) if len(values) == 1 else x.shape[self.tracer._axis(x, _as_int(values[1]))]
        if name == "dim":
            return len(x.shape)
        if name == "numel":
            return x.size
        inplace = name.endswith("_") and not name.startswith("_")
        base = name[:-1] if inplace else name
        overload = schema.overload_name if schema is not None else ""
        if base == "to" or base == "type_as":
            target = next(
                (
                    v
                    for v, a in zip(values[1:], schema.arguments[1:])
                    if "ScalarType" in str(a.type) and v is not None
                ),
                None,
            )
            if base == "type_as" or overload == "other":
                other = values[1]
                target = other.dtype if isinstance(other, torch.Tensor) else getattr(torch, other.dtype.name)
            result = x if target is None else self.to(x, target)
        elif base in _JIT_OPS:
            n_args = len(values)
            if base in ("dropout", "feature_dropout", "alpha_dropout", "feature_alpha_dropout"):
                n_args = 3
            result = getattr(self, base)(*values[:n_args])
        else:
            raise _Unsupported(f"unsupported construct aten::{name}")
        if inplace:
            self._inplace(next(iter(node.inputs())).unique(), x, result, None)
        return result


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


_HOOK_DICTS = ("_forward_hooks", "_forward_pre_hooks")


def _check_hooks(path: Path, module: Any) -> None:
    """Refuse forward hooks: ``module(x)`` runs them, but neither fx nor a TorchScript graph shows them.

    A hook may rewrite any layer's input or output (pickled with the module), so the translated forward
    would not be what the file computes. TorchScript compiles a submodule's hooks into its parent's
    graph (translated like the rest); only the root's are run outside it.
    """
    torch = _torch()
    if isinstance(module, torch.jit.ScriptModule):
        c = module._c
        hooks = [("the model", h) for h in (*c._get_forward_hooks(), *c._get_forward_pre_hooks())]
    else:
        hooks = [
            (f"module {name!r}" if name else "the model", h)
            for name, m in module.named_modules()
            for attr in _HOOK_DICTS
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
    for n in dict.fromkeys(candidates):
        try:
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module(torch.zeros(2, n, dtype=getattr(torch, dtype.name)))
            return n
        except Exception as exc:  # noqa: PERF203  -- any failure means "not this width"
            tried.append(str(n))
            last = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if not tried:
        raise ModelLoadError(path, "cannot infer the input width: the model has no Linear layer")
    raise ModelLoadError(
        path,
        f"cannot infer the input width: forward() fails on a batch of inputs of width "
        f"{', '.join(tried)} ({last})",
    )


def _check_random_calls(path: Path, module: Any, width: int, dtype: np.dtype) -> None:
    """Refuse a forward that draws random numbers (``torch.rand(1) < 0.02``): fx bakes the one draw made
    while tracing into the graph as a constant. Found by running forward once under a function mode that
    sees every torch call, factories included (the caller's random generator is left as it was)."""
    torch = _torch()
    from torch.overrides import TorchFunctionMode

    class Calls(TorchFunctionMode):
        def __init__(self) -> None:
            super().__init__()
            self.random: list[str] = []

        def __torch_function__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
            name = getattr(func, "__name__", "")
            if _random_op(name):
                self.random.append(name)
            return func(*args, **(kwargs or {}))

    calls = Calls()
    try:
        with torch.no_grad(), torch.random.fork_rng(), warnings.catch_warnings(), calls:
            warnings.simplefilter("ignore")
            module(torch.zeros(2, width, dtype=getattr(torch, dtype.name)))
    except Exception:  # noqa: BLE001 -- a failing forward is reported by the translation itself
        return
    if calls.random:
        raise UnsupportedLayerError(
            path, f"forward() calls the random operator {calls.random[0]} (a new draw on every call): it "
            "cannot be verified",
        )  # fmt: skip


def _check_augmented_assignments(path: Path, module: Any) -> None:
    """Refuse ``h += t`` in a user-written forward: torch.fx records it as an out-of-place ``h + t``, while
    eager torch adds into ``h`` in place, changing every alias of it (``g = h; g += t`` changes ``h``)."""
    import ast
    import inspect
    import textwrap

    for m in module.modules():
        cls = type(m)
        if cls.__module__.startswith("torch."):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(cls.forward)))
        except (OSError, TypeError, SyntaxError):  # no source (the runtime self-check remains)
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.AugAssign):
                raise UnsupportedLayerError(
                    path,
                    f"{cls.__name__}.forward uses an augmented assignment ({ast.unparse(node)}), which "
                    "torch.fx records as out-of-place while torch runs it in place: write it as h = h + t "
                    "(or save the model as TorchScript)",
                )


def _translate_module(path: Path, module: Any) -> Translation:
    """A pickled nn.Module: translate its forward as captured by torch.fx."""
    torch = _torch()
    _check_hooks(path, module)
    _check_augmented_assignments(path, module)
    dtype = _check_dtypes(path, module)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm = torch.fx.symbolic_trace(module)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UnsupportedLayerError(
            path, f"cannot trace forward(): {first}; make it a straight-line function or export to ONNX"
        ) from None
    width = _input_width(path, module, dtype)
    _check_random_calls(path, module, width, dtype)
    return _FxFrontend(path).run(module, gm, width, dtype)


def _translate_script(path: Path, module: Any) -> Translation:
    """A TorchScript module: translate its inlined graph."""
    _check_hooks(path, module)
    dtype = _check_dtypes(path, module)
    width = _input_width(path, module, dtype)
    return _JitFrontend(path).run(module, width, dtype)


def _translate_state_dict(path: Path, sd: dict[str, Any]) -> tuple[Translation, Any]:
    """Linear layers in the dict's key order, a ReLU between consecutive ones; the replay Sequential."""
    torch = _torch()
    groups: dict[str, dict[str, Any]] = {}
    for key, value in sd.items():
        if not isinstance(value, torch.Tensor):
            raise ModelLoadError(path, f"state_dict entry {key!r} is not a tensor")
        if value.layout != torch.strided:
            raise UnsupportedLayerError(path, f"state_dict entry {key!r} is {value.layout}: save it dense")
        if value.numel() == 0:
            raise ModelLoadError(path, f"state_dict entry {key!r} is empty (shape {tuple(value.shape)})")
        if value.dtype not in (torch.float32, torch.float64):  # as ``_check_dtypes`` says of a module's
            raise UnsupportedLayerError(
                path,
                f"parameter {key!r} is {str(value.dtype).removeprefix('torch.')}: only float32 and float64 "
                "models can be verified in their own arithmetic (convert with model.float() before saving)",
            )
        prefix, _, leaf = key.rpartition(".")
        groups.setdefault(prefix, {})[leaf] = value
    layers = []
    for prefix, params in groups.items():
        W, b = params.get("weight"), params.get("bias")
        if set(params) - {"weight", "bias"} or W is None or W.ndim != 2:
            raise UnsupportedLayerError(
                path,
                f"state_dict group {prefix!r} ({', '.join(params)}) is not a Linear layer (weight, bias)",
            )
        if b is not None and tuple(b.shape) != (W.shape[0],):
            raise ModelLoadError(
                path, f"layer {prefix!r}: bias of shape {tuple(b.shape)} does not fit weight {tuple(W.shape)}"
            )
        if layers and layers[-1][1].shape[0] != W.shape[1]:
            raise ModelLoadError(
                path,
                f"layer {prefix!r} takes {W.shape[1]} inputs but layer {layers[-1][0]!r} gives "
                f"{layers[-1][1].shape[0]} outputs (layers are taken in key order)",
            )
        layers.append((prefix, W, b))
    if not layers:
        raise ModelLoadError(path, "empty state_dict")
    if len({t.dtype for _, W, b in layers for t in (W, b) if t is not None}) > 1:
        raise UnsupportedLayerError(  # a Linear would silently cast its bias to the weight's dtype
            path, "the model mixes float32 and float64 parameters; convert it to one dtype"
        )
    mods = []
    for i, (_, W, b) in enumerate(layers):
        lin = torch.nn.Linear(W.shape[1], W.shape[0], bias=b is not None, dtype=W.dtype)
        with torch.no_grad():
            lin.weight.copy_(W)
            if b is not None:
                lin.bias.copy_(b)
        mods += [lin, torch.nn.ReLU()] if i < len(layers) - 1 else [lin]
    module = torch.nn.Sequential(*mods).eval()
    return _translate_module(path, module), module


def read_torch(path: str | Path, data: bytes | None = None) -> tuple[Translation, Any]:
    """Translate a .pt/.pth file into a Network; also returns the torch module used for replay."""
    torch = _torch()
    path = Path(path)
    if data is None:
        data = path.read_bytes()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit is deprecated but TorchScript files are still common
            script = torch.jit.load(io.BytesIO(data), map_location="cpu")
    except Exception:
        script = None
    if script is not None:
        return _translate_script(path, script), script
    try:
        obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ModelLoadError(path, f"not a readable PyTorch file ({exc.__class__.__name__})") from None
    if isinstance(obj, torch.jit.ScriptModule):
        return _translate_script(path, obj), obj
    if isinstance(obj, torch.nn.Module):
        return _translate_module(path, obj), obj
    if isinstance(obj, dict) and obj and all(isinstance(k, str) for k in obj):
        sd = obj["state_dict"] if isinstance(obj.get("state_dict"), dict) else obj
        return _translate_state_dict(path, sd)
    raise ModelLoadError(path, f"contains a {type(obj).__name__}, expected an nn.Module or a state_dict")


def torch_runtime(path: Path, module: Any) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``x (N, n_in) float64 -> y (N, n_out) float64`` running the torch module."""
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
