"""Symbolic affine tracing: the one translator from a framework graph to a Network and its arithmetic.

Frontends (ONNX, TorchScript) walk their graph in execution order and call ``AffineTracer`` on the
tensors that depend on the input (``Sym``); constants stay arrays, folded by the framework itself. A
``Sym`` is an affine function of the current layer's input, a stack ``(1 + d, *shape)`` (``stack[0]``
the offset, ``stack[1 + i]`` input ``i``'s coefficient), with what bounds the runtime's rounding of the
unfolded chain (``colonverify.rounding``): ``abs`` (the stack of the constants' magnitudes), ``gamma``
(summed relative rounding), ``tiny`` (subnormal error) and, per layer, ``peak`` (closeness to overflow).
A ``relu`` closes a layer; tensors used after it are carried exactly as ``relu(v) - relu(-v)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from colonverify.network import Affine, Network
from colonverify.rounding import FLOAT_MAX, SUBNORMAL, UNIT_ROUNDOFF, LayerRounding, RoundingModel, gamma

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))

_CONST_OP = 2.0
"""Roundings charged to an operation with a constant: its own, plus one because runtimes fold constant
chains ahead of time in the model's dtype (onnxruntime turns ``x / c`` into ``x * fl(1/c)``)."""


FOLD_U = UNIT_ROUNDOFF["float64"]
"""Unit roundoff of the fold itself: the Network's weights are the file's constant chain multiplied out in
float64, so each folding step's own rounding is charged too (or a float64 model's chain of hundreds of
constants hides an error the runtime's roundings alone do not cover)."""


def chain_factor(g: float, *factors: float) -> float:
    """The relative error factor of a chain with factor ``g`` followed by steps with ``factors``:
    ``(1 + g) prod (1 + f) - 1`` (the product, not the sum: Higham's lemma 3.3)."""
    out = 1.0 + g
    for f in factors:
        out *= 1.0 + f
    return out - 1.0


def _with_const_op(g: float, dtype: np.dtype) -> float:
    """``g`` followed by an operation with a constant: the runtime's roundings and the fold's own."""
    return chain_factor(g, _CONST_OP * UNIT_ROUNDOFF[dtype.name], FOLD_U)


class TranslationError(Exception):
    """A construct that cannot be translated exactly; the frontend adds the file and node name."""


class Sym:
    """A tensor that is an affine function of the current layer input (see the module docstring)."""

    __slots__ = ("stack", "abs", "gamma", "tiny", "dtype", "layer")

    def __init__(
        self, stack: np.ndarray, abs_: np.ndarray, gamma_: float, dtype: np.dtype, layer: int,
        tiny: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        self.stack = stack
        self.abs = abs_
        self.gamma = float(gamma_)
        self.tiny = np.zeros(stack.shape[1:]) if tiny is None else np.broadcast_to(tiny, stack.shape[1:])
        """Per element, the absolute error underflow can have added in this layer's chain."""
        self.dtype = np.dtype(dtype)
        self.layer = layer

    @property
    def shape(self) -> tuple[int, ...]:
        """The tensor's shape (without the stack dimension)."""
        return tuple(self.stack.shape[1:])

    @property
    def size(self) -> int:
        return int(self.stack[0].size)


def _spread(stack: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """A stack ``(d, *s)`` broadcast to ``(d, *shape)`` (a read-only view): new axes go in front of ``s``,
    behind the stack axis (numpy would align the stack axis with a new one)."""
    d, s = stack.shape[0], stack.shape[1:]
    return np.broadcast_to(stack.reshape(d, *(1,) * (len(shape) - len(s)), *s), (d, *shape))


def _is_exact_scale(c: np.ndarray) -> bool:
    """Multiplying by powers of two (and 0) rounds nothing away from under/overflow (``Sym.tiny`` and the
    tracer's ``peak`` account for those)."""
    mant, _ = np.frexp(np.asarray(c, dtype=np.float64))
    return bool(np.all((mant == 0) | (np.abs(mant) == 0.5)))


class AffineTracer:
    """Builds a Network and its RoundingModel from calls in execution order."""

    def __init__(self) -> None:
        self.layers: list[Affine] = []
        self.rounding: list[LayerRounding] = []
        self.layer = 0
        self.input_dtype: np.dtype | None = None
        self._peak = (0.0, 0.0)  # this layer's (offset, coefficient) magnitudes over the dtype's maximum

    # ---- helpers --------------------------------------------------------------------------------
    def _check(self, *xs: Sym) -> None:
        for x in xs:
            if x.layer != self.layer:
                raise TranslationError("uses a tensor from before a ReLU that was not carried (internal)")
            if x.dtype not in FLOAT_DTYPES:
                raise TranslationError(f"arithmetic in {x.dtype} is not supported (float32/float64 only)")

    def _new(
        self, stack: np.ndarray, abs_: np.ndarray, g: float, dtype: np.dtype, tiny: np.ndarray | None = None
    ) -> Sym:
        """A new tensor of this layer; its magnitudes raise the layer's ``peak`` (overflow check). An empty
        one is refused: an input-dependent tensor with no elements (a slice past the batch of one, such as
        ``x[2:]``) would hold rows in a larger batch that the translation never sees."""
        if 0 in stack.shape[1:]:
            raise TranslationError(
                f"an input-dependent tensor of shape {tuple(stack.shape[1:])} has no elements (a slice past "
                "the batch of one, whose rows a larger batch would have)"
            )
        dtype = np.dtype(dtype)
        if dtype in FLOAT_DTYPES and abs_.size:
            top = float(FLOAT_MAX[dtype.name])
            with np.errstate(over="ignore", invalid="ignore"):
                off = float(np.max(abs_[0])) / top
                coef = float(np.max(abs_[1:].sum(axis=0))) / top if abs_.shape[0] > 1 else 0.0
            self._peak = (max(self._peak[0], off), max(self._peak[1], coef))
        return Sym(stack, abs_, g, dtype, self.layer, tiny)

    def constant(self, c: np.ndarray, like: Sym) -> Sym:
        """A constant as a Sym of the current layer (zero coefficients), for concatenations."""
        c = np.asarray(c, dtype=np.float64)
        stack = np.zeros((like.stack.shape[0], *c.shape))
        stack[0] = c
        return Sym(stack, np.abs(stack), 0.0, like.dtype, self.layer)

    # ---- graph boundary -------------------------------------------------------------------------
    def input(self, shape: Sequence[int], dtype: np.dtype) -> Sym:
        """The network input, of a concrete ``shape``; only float32/float64 inputs are accepted."""
        dtype = np.dtype(dtype)
        if dtype not in FLOAT_DTYPES:
            raise TranslationError(
                f"input of type {dtype} is not supported: only float32 and float64 models can be verified "
                "in their own arithmetic (export the model with a float32 input)"
            )
        self.input_dtype = dtype
        return self._identity(tuple(int(s) for s in shape), dtype)

    def _identity(self, shape: tuple[int, ...], dtype: np.dtype) -> Sym:
        n = int(np.prod(shape))
        stack = np.zeros((1 + n, *shape))
        stack[1:] = np.eye(n).reshape(n, *shape)
        return self._new(stack, np.abs(stack), 0.0, dtype)

    def _close(self, rows: list[Sym]) -> None:
        S = np.concatenate([r.stack.reshape(r.stack.shape[0], -1) for r in rows], axis=1)
        A = np.concatenate([r.abs.reshape(r.abs.shape[0], -1) for r in rows], axis=1)
        tiny = np.concatenate([np.asarray(r.tiny, dtype=np.float64).reshape(-1) for r in rows])
        if not np.all(np.isfinite(S)):
            raise TranslationError("the model has non-finite (NaN or infinite) weights or offsets")
        self.layers.append(Affine(S[1:].T, S[0]))
        peak = self._peak if np.all(np.isfinite(self._peak)) else (np.inf, np.inf)
        self.rounding.append(LayerRounding(A[1:].T, A[0], max(r.gamma for r in rows), tiny, peak))
        self._peak = (0.0, 0.0)

    def relu(self, x: Sym, carry: Sequence[Sym] = ()) -> tuple[Sym, list[Sym]]:
        """``max(x, 0)``, closing a layer; ``carry`` are other tensors still used later (returned anew)."""
        self._check(x, *carry)
        rows = [x]
        for c in carry:
            rows += [c, self.neg(c)]
        self._close(rows)
        self.layer += 1
        h = self._identity((sum(r.size for r in rows),), x.dtype)
        out_stack = h.stack[:, : x.size].reshape(h.stack.shape[0], *x.shape)
        out = self._new(out_stack, np.abs(out_stack), 0.0, x.dtype)
        carried, start = [], x.size
        for c in carry:
            n = c.size
            pos = h.stack[:, start : start + n]
            neg = h.stack[:, start + n : start + 2 * n]
            stack = (pos - neg).reshape(h.stack.shape[0], *c.shape)
            abs_ = (np.abs(pos) + np.abs(neg)).reshape(stack.shape)
            carried.append(self._new(stack, abs_, 0.0, c.dtype))
            start += 2 * n
        return out, carried

    def finish(self, out: Sym) -> tuple[Network, RoundingModel]:
        """Close the last layer; the Network and the arithmetic it is deployed in."""
        self._check(out)
        self._close([out])
        dtype = self.input_dtype or np.dtype(np.float32)
        u_in = 0.0 if dtype == np.float64 else UNIT_ROUNDOFF[dtype.name]
        tiny_in = 0.0 if dtype == np.float64 else SUBNORMAL[dtype.name]
        return Network(tuple(self.layers)), RoundingModel(dtype.name, u_in, tuple(self.rounding), tiny_in)

    # ---- linear operations ----------------------------------------------------------------------
    def neg(self, x: Sym) -> Sym:
        """``-x`` (exact)."""
        return self._new(-x.stack, x.abs, x.gamma, x.dtype, x.tiny)

    def add(self, x: Sym, y: Sym | np.ndarray) -> Sym:
        """``x + y`` with numpy broadcasting; ``y`` a Sym of the same layer or a constant."""
        if isinstance(y, Sym):
            self._check(x, y)
            shape = np.broadcast_shapes(x.shape, y.shape)
            sx, sy = _spread(x.stack, shape), _spread(y.stack, shape)
            ax, ay = _spread(x.abs, shape), _spread(y.abs, shape)
            dtype = np.promote_types(x.dtype, y.dtype)
            tiny = x.tiny + y.tiny  # a sum in the subnormal range is exact
            g = chain_factor(max(x.gamma, y.gamma), UNIT_ROUNDOFF[dtype.name], FOLD_U)
            return self._new(sx + sy, ax + ay, g, dtype, tiny)
        c, stack, abs_ = self._with_constant(x, y)
        stack, abs_ = np.array(stack), np.array(abs_)
        stack[0] = stack[0] + c
        abs_[0] = abs_[0] + np.abs(c)
        exact = not np.any(c)
        g = x.gamma if exact else _with_const_op(x.gamma, x.dtype)
        return self._new(stack, abs_, g, x.dtype, np.broadcast_to(x.tiny, stack.shape[1:]))

    def _with_constant(self, x: Sym, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``c`` as float64 and ``x``'s stacks broadcast to the common shape (read-only views)."""
        self._check(x)
        c = np.asarray(c, dtype=np.float64)
        try:
            shape = np.broadcast_shapes(x.shape, c.shape)
        except ValueError:
            raise TranslationError(f"constant of shape {c.shape} does not broadcast to {x.shape}") from None
        return c, _spread(x.stack, shape), _spread(x.abs, shape)

    def mul(self, x: Sym, c: np.ndarray, extra_u: float = 0.0) -> Sym:
        """``x * c`` for a constant ``c`` (broadcasting); ``extra_u``: relative error of ``c`` itself."""
        c, stack, abs_ = self._with_constant(x, c)
        stack, abs_ = stack * c, abs_ * np.abs(c)
        g = chain_factor(x.gamma, extra_u)  # c's own error
        if not _is_exact_scale(c):
            g = _with_const_op(g, x.dtype)
        # even a power of two loses digits when the product is subnormal (x * 2**-140 * 2**140 != x)
        tiny = x.tiny * np.abs(c) + np.where(c != 0, _CONST_OP * SUBNORMAL[x.dtype.name], 0.0)
        return self._new(stack, abs_, g, x.dtype, tiny)

    def div(self, x: Sym, c: np.ndarray) -> Sym:
        """``x / c`` for a constant ``c`` (one rounding, like the runtime's division)."""
        c = np.asarray(c, dtype=np.float64)
        if np.any(c == 0):
            raise TranslationError("division by zero")
        c, stack, abs_ = self._with_constant(x, c)
        stack, abs_ = stack / c, abs_ * np.abs(1.0 / c)
        g = x.gamma if _is_exact_scale(c) else _with_const_op(x.gamma, x.dtype)
        tiny = x.tiny * np.abs(1.0 / c) + _CONST_OP * SUBNORMAL[x.dtype.name]
        return self._new(stack, abs_, g, x.dtype, tiny)

    def matmul(self, x: Sym, w: np.ndarray) -> Sym:
        """``x @ w`` (numpy/ONNX MatMul semantics) for a constant ``w``."""
        self._check(x)
        w = np.asarray(w, dtype=np.float64)
        if w.ndim == 0 or len(x.shape) == 0:
            raise TranslationError("MatMul needs operands of rank >= 1")
        k = w.shape[0] if w.ndim == 1 else w.shape[-2]
        if x.shape[-1] != k:
            raise TranslationError(f"MatMul shapes {x.shape} and {w.shape} do not match")
        if len(x.shape) == 1 and w.ndim > 2:  # numpy: a 1-D x is a row (1, k), its axis removed after
            out = self.matmul(self.reshape(x, (1, k)), w)
            return self.reshape(out, out.shape[:-2] + out.shape[-1:])
        if w.ndim > 2 and w.ndim > len(x.shape):
            x = self.reshape(x, (1,) * (w.ndim - len(x.shape)) + x.shape)
        if len(x.shape) == 1 and w.ndim == 2:
            stack = np.matmul(x.stack[:, None, :], w)[..., 0, :]
            abs_ = np.matmul(x.abs[:, None, :], np.abs(w))[..., 0, :]
        else:
            stack = np.matmul(x.stack, w)
            abs_ = np.matmul(x.abs, np.abs(w))
        tiny = np.matmul(x.tiny, np.abs(w)) + 2 * k * SUBNORMAL[x.dtype.name]  # each product may underflow
        g = chain_factor(x.gamma, gamma(k, UNIT_ROUNDOFF[x.dtype.name]), gamma(k, FOLD_U))
        return self._new(stack, abs_, g, x.dtype, tiny)

    def rmatmul(self, c: np.ndarray, x: Sym) -> Sym:
        """``c @ x`` (numpy/ONNX MatMul semantics) for a constant ``c``."""
        self._check(x)
        c = np.asarray(c, dtype=np.float64)
        if c.ndim == 0 or len(x.shape) == 0:
            raise TranslationError("MatMul needs operands of rank >= 1")
        k = c.shape[-1]
        xk = x.shape[0] if len(x.shape) == 1 else x.shape[-2]
        if xk != k:
            raise TranslationError(f"MatMul shapes {c.shape} and {x.shape} do not match")
        if len(x.shape) == 1:
            if c.ndim == 1:
                stack, abs_, tiny = x.stack @ c, x.abs @ np.abs(c), x.tiny @ np.abs(c)
            elif c.ndim == 2:
                stack, abs_, tiny = x.stack @ c.T, x.abs @ np.abs(c).T, np.abs(c) @ x.tiny
            else:
                raise TranslationError("MatMul of a batched matrix with a vector is not supported")
        else:
            if c.ndim > len(x.shape):
                x = self.reshape(x, (1,) * (c.ndim - len(x.shape)) + x.shape)
            if c.ndim == 1:
                stack = np.matmul(c[None, :], x.stack)[..., 0, :]
                abs_ = np.matmul(np.abs(c)[None, :], x.abs)[..., 0, :]
                tiny = np.matmul(np.abs(c)[None, :], x.tiny)[..., 0, :]
            else:
                stack, abs_ = np.matmul(c, x.stack), np.matmul(np.abs(c), x.abs)
                tiny = np.matmul(np.abs(c), x.tiny)
        tiny = tiny + 2 * k * SUBNORMAL[x.dtype.name]  # each product may underflow
        g = chain_factor(x.gamma, gamma(k, UNIT_ROUNDOFF[x.dtype.name]), gamma(k, FOLD_U))
        return self._new(stack, abs_, g, x.dtype, tiny)

    def cast(self, x: Sym, dtype: np.dtype) -> Sym:
        """Conversion to float32/float64 (narrowing rounds once); any other type is refused."""
        self._check(x)
        dtype = np.dtype(dtype)
        if dtype not in FLOAT_DTYPES:
            raise TranslationError(f"cast of an input-dependent tensor to {dtype} is not supported")
        narrow = dtype.itemsize < x.dtype.itemsize
        g = chain_factor(x.gamma, UNIT_ROUNDOFF[dtype.name]) if narrow else x.gamma
        return self._new(x.stack, x.abs, g, dtype, x.tiny + (SUBNORMAL[dtype.name] if narrow else 0.0))

    # ---- exact rearrangements -------------------------------------------------------------------
    def reshape(self, x: Sym, shape: Sequence[int]) -> Sym:
        """Row-major reshape to a concrete ``shape`` (one ``-1`` allowed)."""
        self._check(x)
        d = x.stack.shape[0]
        try:
            stack, abs_ = x.stack.reshape(d, *shape), x.abs.reshape(d, *shape)
        except ValueError:
            raise TranslationError(f"cannot reshape {x.shape} to {tuple(shape)}") from None
        return self._new(stack, abs_, x.gamma, x.dtype, np.reshape(x.tiny, stack.shape[1:]))

    def transpose(self, x: Sym, perm: Sequence[int]) -> Sym:
        """Permute the axes."""
        self._check(x)
        perm = [int(p) for p in perm]
        if sorted(perm) != list(range(len(x.shape))):
            raise TranslationError(f"perm {perm} is not a permutation of the {len(x.shape)} axes")
        axes = [0] + [p + 1 for p in perm]
        stack, abs_ = np.transpose(x.stack, axes), np.transpose(x.abs, axes)
        return self._new(stack, abs_, x.gamma, x.dtype, np.transpose(x.tiny, perm))

    def take(self, x: Sym, indices: np.ndarray, axis: int) -> Sym:
        """Gather along ``axis`` with integer ``indices`` (negative ones count from the end)."""
        self._check(x)
        axis = self._axis(x, axis)
        n = x.shape[axis]
        idx = np.asarray(indices)
        if idx.dtype.kind not in "iu":
            raise TranslationError("gather indices must be integers")
        if np.any(idx < -n) or np.any(idx >= n):
            raise TranslationError(f"gather index out of range for an axis of size {n}")
        idx = np.where(idx < 0, idx + n, idx)
        stack, abs_ = np.take(x.stack, idx, axis=axis + 1), np.take(x.abs, idx, axis=axis + 1)
        return self._new(stack, abs_, x.gamma, x.dtype, np.take(x.tiny, idx, axis=axis))

    def slice(self, x: Sym, axis: int, start: int | None, stop: int | None, step: int) -> Sym:
        """Python slicing ``[start:stop:step]`` along ``axis`` (Python's clamping: ONNX's differs for negative
        steps, ``onnx_slice_indices``)."""
        self._check(x)
        if step == 0:
            raise TranslationError("slice step must not be 0")
        axis = self._axis(x, axis)
        sl = [slice(None)] * (len(x.shape) + 1)
        sl[axis + 1] = slice(start, stop, step)
        return self._new(x.stack[tuple(sl)], x.abs[tuple(sl)], x.gamma, x.dtype, x.tiny[tuple(sl[1:])])

    def reduce(self, x: Sym, axes: Sequence[int] | None, keepdims: bool, mean: bool) -> Sym:
        """The sum (or mean) over ``axes`` (None: all), as one sum of all the reduced elements: the axes are
        moved last and joined, then multiplied by ones (``matmul``: the rounding of a K-term sum in any
        order, not of sums of sums), then divided by K for a mean (``div``: one more rounding)."""
        self._check(x)
        rank = len(x.shape)
        picked = sorted({self._axis(x, a) for a in axes}) if axes is not None else list(range(rank))
        kept = [a for a in range(rank) if a not in picked]
        count = int(np.prod([x.shape[a] for a in picked]))
        if count == 0:
            raise TranslationError("a reduction over no elements")
        moved = self.transpose(x, kept + picked) if picked != list(range(rank - len(picked), rank)) else x
        joined = self.reshape(moved, tuple(x.shape[a] for a in kept) + (count,))
        out = self.matmul(joined, np.ones(count))  # (..., K) @ (K,): the kept axes
        if mean:
            out = self.div(out, np.asarray(float(count)))
        if keepdims:
            out = self.reshape(out, tuple(1 if a in picked else d for a, d in enumerate(x.shape)))
        return out

    def onnx_slice(self, x: Sym, axis: int, start: int, end: int, step: int) -> Sym:
        """ONNX ``Slice`` of one axis: ``start``/``end`` made non-negative, then clamped to ``[0, n]`` for a
        positive step and to ``[0, n - 1]`` / ``[-1, n - 1]`` for a negative one (where Python slicing
        clamps a start below ``-n`` to "before the first element", ONNX takes the first)."""
        self._check(x)
        if step == 0:
            raise TranslationError("slice step must not be 0")
        axis = self._axis(x, axis)
        n = x.shape[axis]
        start, end = (v + n if v < 0 else v for v in (start, end))
        if step > 0:
            start, end = min(max(start, 0), n), min(max(end, 0), n)
        else:
            start, end = min(max(start, 0), n - 1), min(max(end, -1), n - 1)
        return self.take(x, np.arange(start, end, step, dtype=np.int64), axis)

    def concat(self, xs: Sequence[Sym | np.ndarray], axis: int) -> Sym:
        """Concatenate Syms and constants along ``axis``."""
        like = next(v for v in xs if isinstance(v, Sym))
        syms = [v if isinstance(v, Sym) else self.constant(v, like) for v in xs]
        self._check(*syms)
        rank = len(like.shape)
        if any(len(s.shape) != rank for s in syms):
            raise TranslationError("concatenated tensors have different ranks")
        axis = self._axis(like, axis)
        try:
            stack = np.concatenate([s.stack for s in syms], axis=axis + 1)
        except ValueError:
            raise TranslationError("concatenated tensors have mismatched shapes") from None
        abs_ = np.concatenate([s.abs for s in syms], axis=axis + 1)
        tiny = np.concatenate([s.tiny for s in syms], axis=axis)
        dtype = np.result_type(*[s.dtype for s in syms])
        return self._new(stack, abs_, max(s.gamma for s in syms), dtype, tiny)

    def expand(self, x: Sym, shape: Sequence[int]) -> Sym:
        """Broadcast to ``shape`` (numpy rules)."""
        self._check(x)
        try:
            out = np.broadcast_shapes(x.shape, tuple(shape))
        except ValueError:
            raise TranslationError(f"cannot broadcast {x.shape} to {tuple(shape)}") from None
        stack, abs_ = np.array(_spread(x.stack, out)), np.array(_spread(x.abs, out))
        return self._new(stack, abs_, x.gamma, x.dtype, np.broadcast_to(x.tiny, out))

    def _axis(self, x: Sym, axis: int) -> int:
        rank = len(x.shape)
        a = int(axis)
        if not -rank <= a < rank:
            raise TranslationError(f"axis {axis} is out of range for a tensor of rank {rank}")
        return a + rank if a < 0 else a
