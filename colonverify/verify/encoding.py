"""The one linear encoding of a ReLU network over a box, for HiGHS: exact (big-M) or relaxed (triangle).

An unstable neuron ``h = max(z, 0)``, ``z`` in ``[l, u]``: ``h >= z, h >= 0`` and either ``h <= z - l (1 - d),
h <= u d``, ``d`` binary (Tjeng, Xiao, Tedrake, ICLR 2019), or ``h <= u (z - l) / (u - l)`` (Ehlers, ATVA
2017). HiGHS gets the model scaled (``LinearModel.compile``): weights span more than its tolerances keep.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from colonverify.bounds import LayerBounds
from colonverify.errors import SolverUnavailable
from colonverify.network import Affine, Network
from colonverify.properties.property import Box
from colonverify.verify.common import relu_masks

INF = float("inf")


def highs():
    """The highspy module, or SolverUnavailable."""
    try:
        import highspy
    except ImportError:  # pragma: no cover - declared dependency
        raise SolverUnavailable("the milp engine needs HiGHS: pip install highspy") from None
    return highspy


KEEP = 1e-11
"""A scaled coefficient below this is not passed to HiGHS (which would drop it silently at
``small_matrix_value``); its row is relaxed by ``|a'|`` instead (scaled columns lie in [-1, 1])."""
FEASIBILITY = 1e-9
"""HiGHS's feasibility tolerances (``new_solver``): relative, on rows and columns scaled to at most 1."""
RELAX_LIMIT = FEASIBILITY
"""A row relaxed by more than this makes the model ill-conditioned (``Compiled.numerics``): no "infeasible"
or dual bound of it is used."""


def _pow2_at_least(v: np.ndarray) -> np.ndarray:
    """The least power of two ``>= v`` (1 where ``v`` is 0 or not finite): dividing by it is exact."""
    v = np.asarray(v, dtype=np.float64)
    ok = np.isfinite(v) & (v > 0)
    mant, exp = np.frexp(np.where(ok, v, 1.0))  # v = mant * 2**exp, mant in [0.5, 1)
    exp = np.where(mant == 0.5, exp - 1, exp)  # v a power of two already
    return np.where(ok, np.ldexp(1.0, exp), 1.0)


@dataclass(frozen=True)
class Compiled:
    """A LinearModel as HiGHS gets it: every column divided by ``col_scale``, every row by ``row_scale``.

    Both scales are powers of two, so the scaled model means exactly what the original does (barring
    underflow): HiGHS's ``x'`` is ``x / col_scale``, its objective times ``obj_scale`` the original's.
    """

    col_scale: np.ndarray
    row_scale: np.ndarray
    lp: object
    """The ``highspy.HighsLp``."""
    obj_scale: float
    relaxed: int
    """Rows relaxed by dropped terms (each below ``KEEP`` of its row's largest)."""
    numerics: str
    """Why the solver cannot resolve the model ("" when it can): its answers then bound nothing."""
    coo: tuple[np.ndarray, np.ndarray, np.ndarray]
    """The original (unscaled) rows as ``(row, col, value)``, for ``lower_bound``."""
    row_lo: np.ndarray
    row_hi: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray

    def to_solver(self, values: np.ndarray) -> np.ndarray:
        """Original column values in HiGHS's scaled units."""
        return np.asarray(values, dtype=np.float64) / self.col_scale

    def from_solver(self, values: np.ndarray | list[float]) -> np.ndarray:
        """HiGHS's column values in the original units."""
        return np.asarray(values, dtype=np.float64) * self.col_scale

    def scaled_cost(self, cost: np.ndarray) -> tuple[np.ndarray, float]:
        """HiGHS's cost vector for the original ``cost``, normalised to a largest entry in (0.5, 1], and
        that normalisation (objective values times it are the original objective)."""
        c = np.asarray(cost, dtype=np.float64) * self.col_scale
        scale = float(_pow2_at_least(np.max(np.abs(c), initial=0.0)))
        return c / scale, scale

    def lower_bound(self, cost: np.ndarray, row_dual: np.ndarray) -> float:
        """A bound ``<= min cost . x`` over the model (continuous columns), from any row multipliers ``y``.

        ``cost . x = y . (A x) + (cost - A^T y) . x``, each term bounded by the row and column bounds
        (Neumaier and Shcherbina, Math. Program. 2004), over the ORIGINAL coefficients: it holds whatever
        HiGHS did to ``y``, with an explicit float64 error term. ``-inf``: a needed column is unbounded.
        """
        r, c, v = self.coo
        row_lo, row_hi, col_lo, col_hi = self.row_lo, self.row_hi, self.col_lo, self.col_hi
        n_col, n_row = col_lo.size, row_lo.size
        y = np.array(row_dual, dtype=np.float64)
        y = np.where((y > 0) & ~np.isfinite(row_lo), 0.0, y)  # a multiplier whose row side is open: drop it
        y = np.where((y < 0) & ~np.isfinite(row_hi), 0.0, y)
        y = np.where(np.isfinite(y), y, 0.0)
        rows_part = np.where(y > 0, y * np.where(np.isfinite(row_lo), row_lo, 0.0), 0.0) + np.where(
            y < 0, y * np.where(np.isfinite(row_hi), row_hi, 0.0), 0.0
        )
        reduced = np.asarray(cost, dtype=np.float64) - np.bincount(c, weights=v * y[r], minlength=n_col)
        side = np.where(reduced > 0, col_lo, col_hi)
        if np.any((reduced != 0) & ~np.isfinite(side)):
            return -INF
        cols_part = np.where(reduced != 0, reduced * np.where(np.isfinite(side), side, 0.0), 0.0)
        value = float(np.sum(rows_part) + np.sum(cols_part))
        # float64 rounding of the sums and of ``reduced``: gamma_n times the magnitudes involved
        reach = np.maximum(np.abs(col_lo), np.abs(col_hi))
        reach = np.where(np.isfinite(reach), reach, 0.0)
        size = np.sum(np.abs(rows_part)) + np.sum(np.abs(cols_part))
        size += float(np.bincount(c, weights=np.abs(v * y[r]), minlength=n_col) @ reach)
        n = n_row + n_col + (int(np.bincount(c, minlength=n_col).max(initial=0)) if n_col else 0) + 4
        return value - 2.0 * n * np.finfo(np.float64).eps * size


@dataclass
class LinearModel:
    """Columns and rows of a (mixed-integer) linear program under construction."""

    col_lo: list[float] = field(default_factory=list)
    col_hi: list[float] = field(default_factory=list)
    integer: list[int] = field(default_factory=list)
    rows: list[tuple[dict[int, float], float, float]] = field(default_factory=list)
    neurons: list[list[tuple[int, int, int | None]]] = field(default_factory=list)
    """Per hidden layer, per neuron: (z column, h column, d column or None), to build MIP starts."""

    def add_col(self, lo: float, hi: float, integer: bool = False) -> int:
        """Append a column with bounds; returns its index."""
        self.col_lo.append(lo)
        self.col_hi.append(hi)
        if integer:
            self.integer.append(len(self.col_lo) - 1)
        return len(self.col_lo) - 1

    def add_row(self, coeffs: dict[int, float], lo: float, hi: float) -> None:
        """Append ``lo <= sum coeffs[c] * col_c <= hi``."""
        self.rows.append((coeffs, lo, hi))

    def affine_row(self, target: int | None, W_row: np.ndarray, inputs: list[int]) -> dict[int, float]:
        """Coefficients of ``target - W_row . inputs`` (``target`` omitted when None)."""
        coeffs: dict[int, float] = {} if target is None else {target: 1.0}
        for i, w in zip(inputs, W_row):
            if w != 0.0:
                coeffs[i] = coeffs.get(i, 0.0) - float(w)
        return coeffs

    def matrix(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows as coordinate arrays ``(row, col, value)`` of the original (unscaled) coefficients."""
        r = np.fromiter((i for i, (c, _, _) in enumerate(self.rows) for _ in c), dtype=np.int64)
        col = np.fromiter((j for c, _, _ in self.rows for j in c), dtype=np.int64)
        val = np.fromiter((v for c, _, _ in self.rows for v in c.values()), dtype=np.float64)
        return r, col, val

    def compile(self, cost: dict[int, float], maximize: bool) -> Compiled:
        """The scaled ``highspy.HighsLp`` with the given objective, and how to read HiGHS's answers back.

        Columns are scaled to ``|x'| <= 1`` by their bounds (unbounded ones keep scale 1), rows to a largest
        ``|a'|`` in (0.5, 1]; terms under ``KEEP`` are dropped here and their row relaxed.
        """
        hp = highs()
        n_col, n_row = len(self.col_lo), len(self.rows)
        col_lo, col_hi = np.array(self.col_lo, dtype=np.float64), np.array(self.col_hi, dtype=np.float64)
        col_scale = _pow2_at_least(np.maximum(np.abs(col_lo), np.abs(col_hi)))
        coo = r, c, v = self.matrix()
        orig_lo = np.array([row[1] for row in self.rows], dtype=np.float64)
        orig_hi = np.array([row[2] for row in self.rows], dtype=np.float64)
        nonzero = v != 0.0
        v = v * col_scale[c]
        row_max = np.zeros(n_row)
        np.maximum.at(row_max, r, np.abs(v))
        row_scale = _pow2_at_least(row_max)
        v = v / row_scale[r]
        row_lo, row_hi = orig_lo / row_scale, orig_hi / row_scale
        lost = (np.abs(v) < KEEP) & nonzero
        numerics, relaxed = "", 0
        if lost.any():
            reach = np.maximum(np.abs(col_lo), np.abs(col_hi))[c] / col_scale[c]  # <= 1, inf if unbounded
            slack = np.zeros(n_row)
            np.add.at(slack, r[lost], np.where(np.isfinite(reach[lost]), np.abs(v[lost]) * reach[lost], INF))
            relaxed = int(np.count_nonzero(slack))
            row_lo, row_hi = row_lo - slack, row_hi + slack
            worst = int(np.argmax(slack))
            if slack[worst] > RELAX_LIMIT:
                numerics = (
                    f"row {worst} has terms below {KEEP:g} of its largest that move it by up to "
                    f"{slack[worst]:.3g} of it, beyond the solver's tolerance {FEASIBILITY:g}"
                )
            r, c, v = r[~lost], c[~lost], v[~lost]
        c_full = np.zeros(n_col)
        for i, w in cost.items():
            c_full[i] += w
        compiled_cost = c_full * col_scale
        obj_scale = float(_pow2_at_least(np.max(np.abs(compiled_cost), initial=0.0)))
        inf = hp.kHighsInf
        lp = _rowwise_lp(
            compiled_cost / obj_scale, np.maximum(col_lo / col_scale, -inf),
            np.minimum(col_hi / col_scale, inf), np.maximum(row_lo, -inf), np.minimum(row_hi, inf), (r, c, v),
            maximize,
        )  # fmt: skip
        if self.integer:
            integrality = [hp.HighsVarType.kContinuous] * n_col
            for d in self.integer:
                integrality[d] = hp.HighsVarType.kInteger
            lp.integrality_ = integrality
        return Compiled(
            col_scale, row_scale, lp, obj_scale, relaxed, numerics, coo, orig_lo, orig_hi, col_lo, col_hi
        )


def encode_hidden(
    model: LinearModel, layers: tuple[Affine, ...], box: Box, lb: LayerBounds, exact: bool
) -> list[int]:
    """Add the input columns and every hidden layer in ``layers`` (each followed by a ReLU, bounded by
    ``lb.hidden``); returns the last layer's value columns."""
    prev = [model.add_col(float(lo), float(hi)) for lo, hi in zip(box.lo, box.hi)]
    for layer, (z_lo, z_hi), (active, inactive, _) in zip(layers, lb.hidden, relu_masks(lb)):
        cur = []
        cols: list[tuple[int, int, int | None]] = []
        for j in range(layer.out_dim):
            l, u = float(z_lo[j]), float(z_hi[j])
            z = model.add_col(l, u)
            model.add_row(model.affine_row(z, layer.W[j], prev), float(layer.b[j]), float(layer.b[j]))
            d = None
            if inactive[j]:
                h = model.add_col(0.0, 0.0)
            elif active[j]:
                h = z
            else:
                h = model.add_col(0.0, u)
                model.add_row({h: 1.0, z: -1.0}, 0.0, INF)  # h >= z
                if exact:
                    d = model.add_col(0.0, 1.0, integer=True)
                    model.add_row({h: 1.0, z: -1.0, d: -l}, -INF, -l)  # h <= z - l (1 - d)
                    model.add_row({h: 1.0, d: -u}, -INF, 0.0)  # h <= u d
                else:
                    slope = u / (u - l)
                    model.add_row({h: 1.0, z: -slope}, -INF, -slope * l)  # h <= u (z - l) / (u - l)
            cur.append(h)
            cols.append((z, h, d))
        model.neurons.append(cols)
        prev = cur
    return prev


def start_values(model: LinearModel, layers: tuple[Affine, ...], x: np.ndarray) -> np.ndarray:
    """Column values of the exact encoding at input ``x`` (a feasible MIP start; extra columns left 0)."""
    values = np.zeros(len(model.col_lo))
    values[: len(x)] = x
    h = np.asarray(x, dtype=np.float64)
    for layer, cols in zip(layers, model.neurons):
        z = layer.W @ h + layer.b
        h = np.maximum(z, 0.0)
        for j, (zc, hc, dc) in enumerate(cols):
            values[zc] = z[j]
            if hc != zc:
                values[hc] = h[j] if model.col_hi[hc] > 0 else 0.0
            if dc is not None:
                values[dc] = 1.0 if z[j] > 0 else 0.0
    return values


def _rowwise_lp(
    cost: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray, row_lo: np.ndarray, row_hi: np.ndarray,
    coo: tuple[np.ndarray, np.ndarray, np.ndarray], maximize: bool,
) -> Any:  # fmt: skip
    """The ``highspy.HighsLp`` of these columns and rows, its matrix given as sorted ``(row, col, value)``."""
    hp = highs()
    r, c, v = coo
    n_col, n_row = cost.size, row_lo.size
    lp = hp.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, n_row
    lp.col_cost_ = cost
    lp.col_lower_, lp.col_upper_ = col_lo, col_hi
    lp.row_lower_, lp.row_upper_ = row_lo, row_hi
    lp.sense_ = hp.ObjSense.kMaximize if maximize else hp.ObjSense.kMinimize
    lp.a_matrix_.format_ = hp.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=n_row))]).astype(np.int32)
    lp.a_matrix_.index_ = c.astype(np.int32)
    lp.a_matrix_.value_ = v
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n_col, n_row
    return lp


Phases = Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``phases(k, W_z, b_z)``: layer ``k``'s active mask and each neuron's fixed phase (``+1`` active, ``-1``
inactive, ``0`` free), given its pre-activations ``z = W_z x + b_z`` on the piece."""


def piece_lp(
    folded: Network, lo: np.ndarray, hi: np.ndarray, phases: Phases, cols: list[int] | None = None
) -> tuple[Any, list[tuple[int, int]]]:
    """``max t  s.t.  t <= s_k(x)`` (``k`` in ``cols``, default all), the fixed phases and ``lo <= x <= hi``
    on one linear piece of ``folded``, as a dense row-wise HiGHS LP (columns ``x``, then ``t``); and the
    ``(layer, neuron)`` of each phase row (a fixed phase ``s`` is ``-s (W_z x + b_z) <= 0``)."""
    hp = highs()
    n = lo.size
    rows, rhs, where = [np.zeros((0, n))], [], []
    W_x, b_x = np.eye(n), np.zeros(n)  # the current layer's input as an affine function of x
    for k, layer in enumerate(folded.layers[:-1]):
        W_z, b_z = layer.W @ W_x, layer.W @ b_x + layer.b
        active, sign = phases(k, W_z, b_z)
        fixed = np.flatnonzero(sign != 0)
        rows.append(-sign[fixed, None] * W_z[fixed])
        rhs.append(sign[fixed] * b_z[fixed])
        where += [(k, int(j)) for j in fixed]
        W_x, b_x = W_z * active[:, None], b_z * active
    last = folded.layers[-1]
    S, c = last.W @ W_x, last.W @ b_x + last.b
    if cols is not None:
        S, c = S[cols], c[cols]
    phase_rows = np.vstack(rows)
    A = np.block([[phase_rows, np.zeros((phase_rows.shape[0], 1))], [-S, np.ones((S.shape[0], 1))]])
    r_idx, c_idx = np.nonzero(A)
    lp = _rowwise_lp(
        np.concatenate([np.zeros(n), [1.0]]), np.concatenate([lo, [-hp.kHighsInf]]),
        np.concatenate([hi, [hp.kHighsInf]]), np.full(A.shape[0], -hp.kHighsInf),
        np.concatenate([*rhs, c]).astype(np.float64), (r_idx, c_idx, A[r_idx, c_idx]), True,
    )  # fmt: skip
    return lp, where


def new_solver(time_limit: float, seed: int = 0):
    """A quiet, single-threaded, tight-tolerance HiGHS instance."""
    hp = highs()
    saved = os.dup(1)  # HiGHS prints a banner on construction; keep stdout clean for --json output
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
        h = hp.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    for name, value in (
        ("output_flag", False),
        ("log_to_console", False),
        ("threads", 1),
        ("random_seed", int(seed) % (2**31 - 1)),
        ("time_limit", max(float(time_limit), 1e-3)),
        # HiGHS deletes |a| <= small_matrix_value silently: 1e-12 is the least it accepts, and ``compile``
        # passes nothing below KEEP; above large_matrix_value it refuses the model (compiled rows stay <= 1)
        ("small_matrix_value", 1e-12),
        ("large_matrix_value", 1e15),
        # relative tolerances on scaled rows (``FEASIBILITY``): a row holds to 1e-9 of its largest term
        ("mip_feasibility_tolerance", FEASIBILITY),
        ("primal_feasibility_tolerance", FEASIBILITY),
        ("dual_feasibility_tolerance", FEASIBILITY),
        ("mip_rel_gap", 1e-6),
        ("mip_abs_gap", 1e-9),
    ):
        h.setOptionValue(name, value)
    return h
