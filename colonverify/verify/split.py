"""Complete input-splitting branch and bound on CROWN/alpha-CROWN bounds (the default engine).

Per region the polytopes are folded into the network (outputs: slacks ``b_k - A_k y``). A box is safe when
every polytope has a slack below ``-(tolerance + r)``, ``r`` its own rounding bound; unsafe when some
polytope has every slack's lower bound ``>= 0``; else bisected along the input carrying most of its bound's
looseness (``influence``, ReluVal's "smear"). Falsification runs on every batch; the safe/unsafe volume is
exact bookkeeping (ProVe, UAI 2021); boxes too small to split go to the MILP. See benchmarks/README.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from colonverify.bounds import BoundMethod, LayerBounds, LinearBounds, compute_bounds, interval_bounds
from colonverify.bounds.alpha import Slopes, optimise_rows
from colonverify.bounds.backward import lambda_weights
from colonverify.network import FloatArray, Network
from colonverify.proof.certificate import RegionProof
from colonverify.properties.property import Box, HalfSpaces, Property, Region, region_weights
from colonverify.rounding import RoundingModel
from colonverify.verify.attack import Groups, margins, pgd, piece_ascent
from colonverify.verify.common import Deadline, VerifyOptions
from colonverify.verify.engine_result import EngineResult, timeout_reason
from colonverify.verify.milp import solve_polytope
from colonverify.verify.verdict import Stats, Status

BATCH_ELEMENTS = 1 << 26
"""Most float64 entries of a batch's per-box branching data (hidden neurons x inputs per box): 512 MiB."""
WARM_ELEMENTS = 1 << 12
"""Most slopes a queued box keeps for its children (polytopes x hidden neurons); wider networks start cold."""


@dataclass(frozen=True)
class SplitConfig:
    """Knobs of the split engine (defaults measured on ACAS Xu and colon policies: benchmarks/README.md)."""

    batch: int = 1024
    """Boxes bounded per numpy call."""
    split_rule: str = "influence"
    """``influence``: the input carrying the largest share of the bound's looseness (``influence``);
    ``coef``: ``|coefficient| x width`` only; ``widest``: largest relative width; ``mixed``: ``coef`` on
    even depths, ``widest`` on odd ones."""
    intermediate: str = "backward"
    """Hidden-layer bounds: ``backward`` (CROWN on unstable rows) or ``forward`` (symbolic intervals only)."""
    root_samples: int = 2048
    """Uniform random samples of each region before the search."""
    pgd_points: int = 16
    """Gradient-ascent starts per batch (the boxes with the best sampled margins)."""
    pgd_steps: int = 12
    """Gradient steps per start."""
    linear_ascent_steps: int = 12
    """Supergradient steps per open box on its linear slack bounds: thin wedges of violations (0: off)."""
    alpha_steps: int = 10
    """Gradient steps on every open box's lower ReLU slopes and slack weights (0: CROWN's slopes only)."""
    alpha_warm_steps: int = 5
    """Steps for a box that starts from its parent's optimised slopes and weights (``WARM_ELEMENTS``)."""
    min_rel_width: float = 2.0**-40
    """A box whose every side is below this fraction of the region's goes to the exact engine."""
    min_batch: int = 64
    """While fewer boxes are open, each is split along several inputs at once (``_bisect``)."""
    max_fan_out: int = 6
    """At most this many halvings of one box at once (``2**6`` children)."""
    exact_fallback_depth: int | None = None
    """If set, boxes this many bisections deep go to the exact engine instead of being split."""
    count_resolution: float = 1e-3
    """Counting stops once the undecided volume fraction is below this."""
    count_max_depth: int = 60
    """Counting leaves boxes deeper than this undecided."""
    piece_ascent_after: int | None = 1024
    """Once this many boxes are bounded with no violation found, the best points sampled so far are
    climbed exactly, linear piece by linear piece (``attack.piece_ascent``; None disables)."""
    piece_ascent_starts: int = 4
    """Points climbed (the best distinct ones sampled so far)."""
    piece_ascent_rounds: int = 8
    """Pieces climbed at most from each point."""
    near_zero_depth: int = 16
    """Near-zero boxes (unprovable: a sampled margin within the tolerance plus rounding) are still searched
    for a violation, this many bisections below the first of them."""


@dataclass
class _Tally:
    """Volume bookkeeping and work counters of one property."""

    safe: float = 0.0
    unsafe: float = 0.0
    near_zero: float = 0.0
    boxes: int = 0
    bound_evals: int = 0
    splits: int = 0
    exact_calls: int = 0
    max_depth: int = 0
    attack_points: int = 0
    alpha_rows: int = 0
    best_sampled: float = -np.inf
    best_x: FloatArray | None = None
    """The input with the largest float64 margin seen so far (``best_sampled``)."""

    def sampled(self, X: FloatArray, m: FloatArray) -> None:
        """Remember the best of the evaluated inputs ``X`` (N, n_in) with margins ``m`` (N,)."""
        if m.size == 0:
            return
        i = int(np.argmax(m))
        if m[i] > self.best_sampled:
            self.best_sampled, self.best_x = float(m[i]), np.array(X[i], dtype=np.float64)


@dataclass
class _Found:
    x: FloatArray
    margin: float


def influence(
    pre: LayerBounds, lin: LinearBounds, lo: FloatArray, hi: FloatArray, boxes: np.ndarray | None = None
) -> FloatArray:
    """How much of each output upper bound's looseness each input's width accounts for, (B, m, n_in).

    The linear term's spread ``|coef| x width``, plus each unstable ReLU's relaxation gap shared out among
    the inputs in proportion to that neuron's symbolic spread on each (``lin`` must come from
    ``linear_output_bounds(..., trace=True)``). ``boxes``: only those boxes of the batch.
    """
    trace = lin.trace
    if trace is None:
        raise ValueError("influence needs the bounds' trace: compute_bounds(..., trace=True)")
    pick = slice(None) if boxes is None else boxes
    coef = lin.upper_coef[pick]
    gap_share = np.zeros(coef.shape)
    for k in range(len(trace.relax) - 1, -1, -1):
        mu, spread = trace.mus[k][pick], trace.spread[k][pick]
        z_lo, z_hi = pre.pre[k][0][pick], pre.pre[k][1][pick]
        low_gap = np.where((z_lo < 0) & (z_hi > 0), np.minimum(z_hi, -z_lo), 0.0)
        up_gap = trace.relax[k].up_bias[pick]
        gap = np.maximum(mu, 0.0) * up_gap[:, None, :] + np.maximum(-mu, 0.0) * low_gap[:, None, :]
        # dividing the (B, m, n_k) gaps by the spread's sums, not the (B, n_k, n_in) spread: one pass less
        total = np.maximum(spread.sum(axis=2), 1e-300)  # (B, n_k)
        gap_share += np.matmul(gap / total[:, None, :], spread)
    return np.abs(coef) * (hi - lo)[pick][:, None, :] + gap_share


def _fold(region: Region, net: Network) -> tuple[Network, Groups, list[HalfSpaces]]:
    """The network whose outputs are the slacks of every polytope of ``region``, and their columns."""
    polys = [hs for hs in region.unsafe if hs.n_constraints > 0]
    A = np.vstack([hs.A for hs in polys])
    b = np.concatenate([hs.b for hs in polys])
    ends = np.cumsum([hs.n_constraints for hs in polys]).tolist()
    groups = tuple(tuple(range(end - hs.n_constraints, end)) for end, hs in zip(ends, polys, strict=True))
    return net.then(-A, b), groups, polys


@dataclass(frozen=True, eq=False)
class _Warm:
    """Per queued box and polytope, the optimised slopes and ``lambda`` parameters it inherits (float32:
    only the optimiser's starting point, any slope in [0, 1] is sound)."""

    alpha: list[np.ndarray]
    """Per hidden layer (B, P, n_k)."""
    theta: np.ndarray
    """(B, P, m); ``-inf`` outside each polytope's slacks."""
    have: np.ndarray
    """(B, P): which rows hold optimised values (the rest start cold)."""

    @staticmethod
    def empty(n_boxes: int, n_polys: int, hidden: tuple[int, ...], n_out: int) -> _Warm:
        return _Warm(
            [np.zeros((n_boxes, n_polys, n), dtype=np.float32) for n in hidden],
            np.zeros((n_boxes, n_polys, n_out), dtype=np.float32),
            np.zeros((n_boxes, n_polys), dtype=bool),
        )

    def take(self, idx: np.ndarray | slice) -> _Warm:
        return _Warm([a[idx] for a in self.alpha], self.theta[idx], self.have[idx])

    @staticmethod
    def concat(parts: list[_Warm]) -> _Warm:
        return _Warm(
            [np.concatenate([p.alpha[k] for p in parts]) for k in range(len(parts[0].alpha))],
            np.concatenate([p.theta for p in parts]),
            np.concatenate([p.have for p in parts]),
        )


@dataclass(frozen=True, eq=False)
class _Open:
    """Boxes still to bound (B, n_in), their bisection depths and the slopes they inherit (or None)."""

    lo: FloatArray
    hi: FloatArray
    depth: np.ndarray
    warm: _Warm | None = None
    ub: FloatArray | None = None
    """Each box's inherited proved upper bound on the margin (its parent's; None for the root)."""

    def __len__(self) -> int:
        return int(self.lo.shape[0])

    def take(self, idx: slice) -> _Open:
        warm = None if self.warm is None else self.warm.take(idx)
        ub = None if self.ub is None else self.ub[idx]
        return _Open(self.lo[idx], self.hi[idx], self.depth[idx], warm, ub)

    @staticmethod
    def concat(parts: list[_Open]) -> _Open:
        """One batch of the boxes of ``parts``, in order (their inherited slopes too, where all have them)."""
        if len(parts) == 1:
            return parts[0]
        warms = [p.warm for p in parts if p.warm is not None]
        warm = _Warm.concat(warms) if len(warms) == len(parts) else None
        ubs = [p.ub for p in parts if p.ub is not None]
        ub = np.concatenate(ubs) if len(ubs) == len(parts) else None
        return _Open(
            np.concatenate([p.lo for p in parts]), np.concatenate([p.hi for p in parts]),
            np.concatenate([p.depth for p in parts]), warm, ub,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Batch:
    """One batch of boxes (B, n_in) and what bounding it found, per box."""

    lo: FloatArray
    hi: FloatArray
    depth: np.ndarray
    frac: FloatArray
    """Each box's share of the precondition volume."""
    pre: LayerBounds
    lin: LinearBounds
    box_ub: FloatArray
    """Proved upper bound of the margin (max over polytopes of the smallest slack's optimised bound)."""
    box_lb: FloatArray
    r_box: FloatArray
    """How far rounding can move the margin on the box (``_margin_rounding``)."""
    p_star: np.ndarray
    """The binding polytope (largest upper bound) and, ``k_star``, its binding slack (smallest)."""
    k_star: np.ndarray
    warm: _Warm | None
    """The slopes of this batch's alpha-optimised rows, for its children."""
    proofs: _Proofs
    """Per box and polytope, what proves it empty (for the certificate of the boxes proved safe)."""


@dataclass(frozen=True, eq=False)
class _Proofs:
    """Per box and polytope of one batch: CROWN's per-slack bounds and the alpha-optimised rows' proof
    (a certificate entry is CROWN's binding slack where that alone proves it, else the optimised rows)."""

    crown: FloatArray
    """(B, P): the smallest CROWN slack bound of each polytope."""
    binding: np.ndarray
    """(B, P): the column of that slack."""
    lam: list[FloatArray]
    """Per polytope (B, k_p): optimised ``lambda`` (NaN where no row was optimised)."""
    alpha: list[list[FloatArray]]
    """Per polytope, per hidden layer (B, n_k): optimised lower slopes (NaN where none)."""


class _RegionSearch:
    """Branch and bound over one region's box; shares the tally and the deadline of the property.

    Counting (``options.count``): a violation does not end the search, which refines breadth first until
    at most ``count_resolution`` of the volume is undecided, leaving boxes past ``count_max_depth`` undecided.
    """

    def __init__(
        self, net: Network, region: Region, weight: float, options: VerifyOptions, config: SplitConfig,
        deadline: Deadline, tally: _Tally, rng: np.random.Generator, rounding: RoundingModel,
    ) -> None:  # fmt: skip
        self.net = net
        self.box = region.box
        self.folded, self.groups, self.polys = _fold(region, net)
        self.weight = weight
        self.tol = options.tolerance
        self.rounding = rounding.plus(RoundingModel.plain(net, "float64"))  # deployed plus our own float64
        self.abs_A = np.abs(np.vstack([hs.A for hs in self.polys]))  # (K, n_out): slack error = |A| e
        self.count = options.count
        self.cfg = config
        self.deadline = deadline
        self.tally = tally
        self.rng = rng
        self.root_width = np.where(region.box.hi > region.box.lo, region.box.hi - region.box.lo, 1.0)
        self.degenerate = region.box.hi <= region.box.lo
        self.found: _Found | None = None
        self.undecided_exact = False  # a box the exact engine could not settle (time or near zero)
        self.decided = 0.0  # volume fraction of the precondition proved safe or unsafe in this region
        self.root_upper = np.inf  # proved upper bound on the region's margin over the whole box
        self.root_rounding = np.inf  # and the rounding bound of the whole box
        self.near_depth: int | None = None  # depth of the first near-zero box
        self.leaf_upper = -np.inf  # the largest proved bound of the boxes that were not split further
        self.leaf_deployed = -np.inf  # the largest of their bound plus rounding: the deployed model's bound
        self.searched_upper = np.inf  # on a timeout: the proved bound over the closed and the open boxes
        # a batch keeps (boxes, hidden neurons, inputs) arrays for branching: fewer boxes on wide networks
        per_box_elements = sum(net.hidden_sizes) * net.input_dim
        self.batch = max(8, min(config.batch, BATCH_ELEMENTS // max(per_box_elements, 1)))
        self.keep_warm = 0 < len(self.groups) * sum(net.hidden_sizes) <= WARM_ELEMENTS
        self.elite_x = np.empty((0, net.input_dim))  # the best distinct points sampled (piece ascent starts)
        self.elite_m = np.empty(0)
        self.climbed = False
        self.leaves: list[tuple[FloatArray, FloatArray, list[FloatArray], list[list[FloatArray]]]] = []
        """Per batch, the boxes proved safe and their proof per polytope (``lambda``, slopes)."""
        self.uncertified = False  # a box the exact engine proved safe (its infeasibility is no certificate)

    def ends(self) -> bool:
        """Whether a violation found ends the search (unless counting)."""
        return self.found is not None and not self.count

    def _offer(self, X: FloatArray, m: FloatArray, lo: FloatArray, hi: FloatArray) -> None:
        """Keep the best violating point; push it deeper with a few more gradient steps."""
        i = int(np.argmax(m))
        if m[i] < 0 or (self.found is not None and self.found.margin >= m[i]):
            return
        x, mx = pgd(self.folded, self.groups, X[i : i + 1], lo[i : i + 1], hi[i : i + 1], self.cfg.pgd_steps)
        self.tally.attack_points += self.cfg.pgd_steps
        if mx[0] < m[i]:
            x, mx = X[i : i + 1], m[i : i + 1]
        self.found = _Found(x[0].copy(), float(mx[0]))

    def _remember(self, X: FloatArray, m: FloatArray) -> None:
        """Keep the ``piece_ascent_starts`` best distinct points of ``X`` (N, n_in) and those kept so far."""
        k = self.cfg.piece_ascent_starts
        if self.cfg.piece_ascent_after is None or k <= 0 or m.size == 0:
            return
        top = np.argsort(-m, kind="stable")[: 4 * k]
        X_all = np.vstack([self.elite_x, X[top]])
        m_all = np.concatenate([self.elite_m, m[top]])
        _, first = np.unique(X_all, axis=0, return_index=True)
        keep = first[np.argsort(-m_all[first], kind="stable")[:k]]
        self.elite_x, self.elite_m = X_all[keep], m_all[keep]

    def climb(self) -> None:
        """Exact ascent over linear pieces from the best points sampled so far (``attack.piece_ascent``)."""
        self.climbed = True
        if self.elite_m.size == 0:
            return
        lo, hi = self.box.lo, self.box.hi
        seconds = self.deadline.left() / 10  # a falsification heuristic: never most of the time left
        X, m = piece_ascent(
            self.folded, self.groups, self.elite_x, lo, hi, self.cfg.piece_ascent_rounds, seconds
        )
        self.tally.attack_points += X.shape[0] * self.cfg.piece_ascent_rounds
        self.tally.sampled(X, m)
        n = X.shape[0]
        self._offer(X, m, np.broadcast_to(lo, (n, lo.size)), np.broadcast_to(hi, (n, lo.size)))

    def root_attack(self) -> None:
        """Random samples over the region, then gradient ascent from the best of them."""
        lo, hi = self.box.lo, self.box.hi
        n = self.cfg.root_samples
        X = lo + self.rng.random((n, lo.size)) * (hi - lo)
        X = np.vstack([self.box.center[None, :], X])
        m, _ = margins(self.folded, self.groups, X)
        top = np.argsort(-m)[: max(1, 4 * self.cfg.pgd_points)]
        L = np.broadcast_to(lo, (top.size, lo.size))
        H = np.broadcast_to(hi, (top.size, lo.size))
        Xp, mp = pgd(self.folded, self.groups, X[top], L, H, 3 * self.cfg.pgd_steps)
        self.tally.attack_points += n + 1 + top.size * 3 * self.cfg.pgd_steps
        self.tally.sampled(np.vstack([X[top], Xp]), np.concatenate([m[top], mp]))
        self._remember(np.vstack([X[top], Xp]), np.concatenate([m[top], mp]))
        n_all = n + 1 + top.size
        self._offer(np.vstack([X, Xp]), np.concatenate([m, mp]), np.broadcast_to(lo, (n_all, lo.size)),
                    np.broadcast_to(hi, (n_all, lo.size)))  # fmt: skip

    def _margin_rounding(
        self, lo: FloatArray, hi: FloatArray, pre: LayerBounds, decides: FloatArray | None = None
    ) -> FloatArray:
        """Per box (B,): how far rounding can move the margin (``verify.common.margin_rounding``).

        The cheap forward bound first; the tight one only where ``decides`` (the margin value compared
        with it) is below ``-tol`` and the cheap bound leaves ``decides + r >= -tol``.
        """
        pre_l = list(pre.pre)
        r = self._slack_rounding(self.rounding.output_error(self.net, lo, hi, pre_l, tight=False))
        redo = np.ones(len(r), dtype=bool)
        if decides is not None:
            redo = (decides < -self.tol) & (decides + r >= -self.tol)
        if np.any(redo):
            sub_pre = [(a[redo], b[redo]) for a, b in pre_l]
            e_t = self.rounding.output_error(self.net, lo[redo], hi[redo], sub_pre)
            r[redo] = np.minimum(r[redo], self._slack_rounding(e_t))
        return r

    def _slack_rounding(self, e: FloatArray) -> FloatArray:
        terms = np.where(self.abs_A[None] != 0, self.abs_A[None] * e[:, None, :], 0.0)  # no 0 * inf
        return terms.sum(axis=2).max(axis=1)

    def _exact(self, lo: FloatArray, hi: FloatArray, rounding: float) -> tuple[str, float]:
        """Settle one small box with the MILP: ``safe``, ``sat`` (candidate recorded) or ``undecided``, and
        the MILP's upper bound on the box's margin (largest dual bound over the polytopes)."""
        box = Box(lo, hi)
        verdict, upper = "safe", -np.inf
        for hs in self.polys:
            self.tally.exact_calls += 1
            state, x, primal, dual, _ = solve_polytope(self.net, box, hs, self.deadline)
            upper = max(upper, dual if not state.startswith("error") else np.inf)
            if x is not None:
                X = np.clip(np.asarray(x, dtype=np.float64), lo, hi)[None, :]
                m, _ = margins(self.folded, self.groups, X)
                self.tally.sampled(X, m)
                if primal >= 0:
                    self._offer(X, m, lo[None, :], hi[None, :])
                    if self.found is not None:
                        return "sat", upper
            if state != "optimal" or dual >= -(self.tol + rounding):
                verdict = "undecided"
        return verdict, upper

    def _per_poly(self, S: FloatArray) -> FloatArray:
        """``min_{k in p} S[:, k]`` per row and polytope ``p`` (B, P)."""
        return np.stack([S[:, list(g)].min(axis=1) for g in self.groups], axis=1)

    def _linear_argmax(
        self, lines: list[tuple[FloatArray, FloatArray]], p_star: np.ndarray, live_i: np.ndarray,
        lo: FloatArray, hi: FloatArray,
    ) -> list[FloatArray]:  # fmt: skip
        """Per ``(coef, const)`` of ``lines`` (the batch's linear upper or lower slack bounds), an approximate
        maximiser over box ``live_i[j]`` of ``min_k`` of polytope ``p_star[j]``'s lines.

        Projected supergradient ascent, no network calls: only a candidate point for ``margins``.
        """
        n_sets = len(lines)
        x = np.tile((lo + hi) / 2, (n_sets, 1))
        w = np.tile(hi - lo, (n_sets, 1))
        lo_all, hi_all = np.tile(lo, (n_sets, 1)), np.tile(hi, (n_sets, 1))
        best_x = x.copy()
        L = live_i.size
        for p, g in enumerate(self.groups):
            sel1 = np.flatnonzero(p_star == p)
            if sel1.size == 0:
                continue
            sel = np.concatenate([sel1 + j * L for j in range(n_sets)])
            gi = np.array(g)
            C = np.concatenate([coef[live_i[sel1]][:, gi] for coef, _ in lines])  # (b, K, n)
            d = np.concatenate([const[live_i[sel1]][:, gi] for _, const in lines])
            xs, ws, ls, hs = x[sel], w[sel], lo_all[sel], hi_all[sel]
            bx, bf = xs.copy(), np.full(xs.shape[0], -np.inf)
            r = np.arange(xs.shape[0])
            for it in range(self.cfg.linear_ascent_steps):
                vals = np.matmul(C, xs[:, :, None])[:, :, 0] + d
                k = vals.argmin(axis=1)
                f = vals[r, k]
                better = f > bf
                bf = np.where(better, f, bf)
                bx[better] = xs[better]
                gr = C[r, k] * ws
                gr /= np.maximum(np.abs(gr).max(axis=1, keepdims=True), 1e-300)
                xs = np.clip(xs + ws * gr * (0.5 * 0.8**it), ls, hs)
            best_x[sel] = bx
        return [best_x[j * L : (j + 1) * L] for j in range(n_sets)]

    def _tighten(
        self, pre: LayerBounds, lo: FloatArray, hi: FloatArray, poly_ub: FloatArray, limit: FloatArray,
        start: _Warm | None, proofs: _Proofs,
    ) -> _Warm | None:  # fmt: skip
        """Lower ``poly_ub`` in place with optimised slopes and slack weights where CROWN cannot prove it
        (``poly_ub >= limit``, per box); returns the optimised rows' slopes (``start``'s elsewhere). Rows
        with their parent's slopes in ``start`` begin there (``alpha_warm_steps``)."""
        warm = None
        n_out = self.folded.output_dim
        if self.keep_warm:  # a copy: ``start`` may be a view of boxes still queued
            base = start or _Warm.empty(len(lo), len(self.groups), self.net.hidden_sizes, n_out)
            warm = _Warm([a.copy() for a in base.alpha], base.theta.copy(), base.have.copy())
        for p, g in enumerate(self.groups):
            if self.deadline.expired():  # thousands of polytopes: the rest keep CROWN's (sound) bounds
                break
            rows_p = np.flatnonzero(poly_ub[:, p] >= limit)  # column p is still CROWN's here
            if rows_p.size == 0:
                continue
            has = np.zeros(rows_p.size, dtype=bool) if start is None else start.have[rows_p, p]
            gi = np.array(g)
            for inherit in (False, True):
                rows = rows_p[has == inherit]
                if rows.size == 0:
                    continue
                weights = np.zeros((rows.size, n_out))
                weights[np.arange(rows.size), proofs.binding[rows, p]] = 1.0
                mask = np.zeros_like(weights, dtype=bool)
                mask[:, gi] = True
                begin, steps = None, self.cfg.alpha_steps
                if inherit:
                    assert start is not None
                    begin = Slopes([a[rows, p] for a in start.alpha], start.theta[rows, p])
                    steps = self.cfg.alpha_warm_steps
                tight, slopes = optimise_rows(
                    self.folded, pre, lo, hi, rows, weights, mask, steps, start=begin
                )
                poly_ub[rows, p] = np.minimum(poly_ub[rows, p], tight)
                self.tally.alpha_rows += rows.size
                proofs.lam[p][rows] = lambda_weights(slopes.theta)[:, gi]
                for k, a in enumerate(slopes.alpha):
                    proofs.alpha[p][k][rows] = a
                if warm is not None:
                    for k, a in enumerate(slopes.alpha):
                        warm.alpha[k][rows, p] = a
                    warm.theta[rows, p] = slopes.theta
                    warm.have[rows, p] = True
        return warm

    def _bound(self, boxes: _Open) -> _Batch:
        """Bound a batch: per box the margin's proved upper and lower bounds, rounding and binding slack."""
        lo, hi, depth = boxes.lo, boxes.hi, boxes.depth
        method = BoundMethod.CROWN if self.cfg.intermediate == "backward" else BoundMethod.FORWARD
        found = compute_bounds(self.folded, lo, hi, method, trace=self.cfg.split_rule == "influence")
        pre, lin = found.layers, found.linear
        assert lin is not None
        ub = lin.upper
        poly_ub = self._per_poly(ub)  # (B, P)
        binding = np.stack([np.array(g)[ub[:, list(g)].argmin(axis=1)] for g in self.groups], axis=1)
        # a proof needs the margin below -tolerance in the deployed arithmetic: below -(tol + rounding)
        r_box = self._margin_rounding(lo, hi, pre, decides=np.full(lo.shape[0], np.inf))  # cheap bound
        warm = None
        lams = [np.full((len(lo), len(g)), np.nan) for g in self.groups]
        slopes = [[np.full((len(lo), n), np.nan) for n in self.net.hidden_sizes] for _ in self.groups]
        proofs = _Proofs(poly_ub.copy(), binding, lams, slopes)
        if self.cfg.alpha_steps > 0:
            warm = self._tighten(pre, lo, hi, poly_ub, -(self.tol + r_box), boxes.warm, proofs)
        box_ub = poly_ub.max(axis=1)
        close = (box_ub < -self.tol) & (box_ub >= -(self.tol + r_box))  # the cheap rounding bound blocks it
        if np.any(close):
            sub_pre = LayerBounds(tuple((a[close], b[close]) for a, b in pre.pre))
            r_box[close] = self._margin_rounding(lo[close], hi[close], sub_pre)
        p_star = poly_ub.argmax(axis=1)  # the hardest polytope, and its binding slack
        k_star = binding[np.arange(lo.shape[0]), p_star]
        frac = self.weight * np.exp2(-depth.astype(np.float64))
        box_lb = self._per_poly(lin.lower).max(axis=1)
        return _Batch(lo, hi, depth, frac, pre, lin, box_ub, box_lb, r_box, p_star, k_star, warm, proofs)

    def _falsify(self, b: _Batch, safe: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """Look for a violation in the boxes not proved safe; returns per box the best margin found and its
        rounding bound (no sub-box can be proved below it)."""
        lo, hi, lin = b.lo, b.hi, b.lin
        m_box = np.full(lo.shape[0], -np.inf)
        r_point = np.zeros(lo.shape[0])
        if self.found is not None or np.all(safe):  # proved boxes cannot hold a violation
            return m_box, r_point
        t = self.tally
        live_i = np.flatnonzero(~safe)
        coef = lin.upper_coef[live_i, b.k_star[live_i]]
        cands = [(lo[live_i] + hi[live_i]) / 2, np.where(coef > 0, hi[live_i], lo[live_i])]
        if self.cfg.linear_ascent_steps > 0:  # where the linear bounds say the wedge of violations is
            lines = [(lin.upper_coef, lin.upper_const), (lin.lower_coef, lin.lower_const)]
            cands += self._linear_argmax(lines, b.p_star[live_i], live_i, lo[live_i], hi[live_i])
        X = np.vstack(cands)
        m, _ = margins(self.folded, self.groups, X)
        t.attack_points += X.shape[0]
        L = live_i.size
        mc = m.reshape(len(cands), L)
        pick = mc.argmax(axis=0)
        m_live = mc[pick, np.arange(L)]
        x_box = np.stack(cands)[pick, np.arange(L)]
        if self.cfg.pgd_points > 0:
            order = np.argsort(-m_live)[: self.cfg.pgd_points]
            sel = live_i[order]
            Xp, mp = pgd(self.folded, self.groups, x_box[order], lo[sel], hi[sel], self.cfg.pgd_steps)
            t.attack_points += order.size * self.cfg.pgd_steps
            better = mp > m_live[order]
            m_live[order[better]] = mp[better]
            x_box[order[better]] = Xp[better]
        m_box[live_i] = m_live
        r_point[live_i] = self._margin_rounding(
            x_box, x_box, interval_bounds(self.folded, x_box, x_box), decides=m_live
        )
        t.sampled(x_box, m_live)
        self._remember(x_box, m_live)
        self._offer(x_box, m_live, lo[live_i], hi[live_i])
        return m_box, r_point

    def _hold_near_zero(
        self, b: _Batch, open_: np.ndarray, m_box: FloatArray, r_point: FloatArray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The open boxes still to search and the near-zero ones among them.

        Near zero: a sampled point is within the tolerance (plus its rounding bound), so UNSAT can never be
        claimed; such a box is still searched for a violation, behind the rest, ``near_zero_depth`` deep.
        """
        near = open_ & (m_box >= -(self.tol + r_point)) & (m_box < 0)
        if self.found is None and np.any(near):
            self.tally.near_zero += float(b.frac[near].sum())
            if self.near_depth is None:
                self.near_depth = int(b.depth[near].min())
            open_ = open_ & ~(near & (b.depth >= self.near_depth + self.cfg.near_zero_depth))  # too deep
        return open_, near

    def _settle_small(self, b: _Batch, open_: np.ndarray, leaf_ub: FloatArray) -> np.ndarray | None:
        """Hand the open boxes too small (or deep) to split to the exact engine; returns them, or None
        once a violation ends the search. ``leaf_ub`` takes the exact engine's bounds."""
        rel = (b.hi - b.lo) / self.root_width
        rel[:, self.degenerate] = 0.0
        too_small = open_ & (rel.max(axis=1) < self.cfg.min_rel_width)
        if self.cfg.exact_fallback_depth is not None:
            too_small |= open_ & (b.depth >= self.cfg.exact_fallback_depth)
        if self.count and self.found is not None:
            too_small |= open_ & (b.depth >= self.cfg.count_max_depth)
        for i in np.flatnonzero(too_small):
            if self.found is not None:  # counting only: leave it undecided
                continue
            outcome, exact_ub = self._exact(b.lo[i], b.hi[i], float(b.r_box[i]))
            leaf_ub[i] = min(leaf_ub[i], exact_ub)
            if outcome == "safe":
                self.uncertified = True
                self.tally.safe += float(b.frac[i])
                self.decided += float(b.frac[i])
            elif outcome == "undecided":
                self.undecided_exact = True
            if self.ends():
                return None
        return too_small

    def _split_scores(self, b: _Batch, idx: np.ndarray) -> FloatArray:
        """Per open box ``idx`` and input, how much bisecting it is worth (``SplitConfig.split_rule``)."""
        lo, hi, depth = b.lo[idx], b.hi[idx], b.depth[idx]
        rel = (hi - lo) / self.root_width
        if self.cfg.split_rule in ("coef", "mixed"):
            score = np.abs(b.lin.upper_coef[idx, b.k_star[idx]]) * (hi - lo)
            score = score / np.maximum(score.max(axis=1, keepdims=True), 1e-300) + 1e-9 * rel  # ties: widest
            if self.cfg.split_rule == "mixed":  # every other level bisects the widest side
                odd = depth % 2 == 1
                score[odd] = rel[odd]
        elif self.cfg.split_rule == "influence":
            # the looseness of the bound alpha minimised: its slacks' influence weighted by its lambda
            # (the binding slack's alone where no lambda was optimised)
            every = influence(b.pre, b.lin, b.lo, b.hi, boxes=idx)  # (boxes, slacks, inputs)
            infl = every[np.arange(idx.size), b.k_star[idx]]
            if b.warm is not None:
                p = b.p_star[idx]
                lam = lambda_weights(b.warm.theta[idx, p].astype(np.float64))
                infl = np.where(b.warm.have[idx, p][:, None], np.einsum("bm,bmn->bn", lam, every), infl)
            score = infl / np.maximum(infl.max(axis=1, keepdims=True), 1e-300) + 1e-9 * rel
        elif self.cfg.split_rule == "widest":
            score = rel
        else:
            raise ValueError(f"unknown split_rule {self.cfg.split_rule!r}")
        score[:, self.degenerate] = -np.inf
        score[rel < self.cfg.min_rel_width] = -np.inf  # a side at the exact engine's resolution is done
        return score

    def _bisect(self, b: _Batch, idx: np.ndarray, near: np.ndarray) -> _Open:
        """Split each open box ``idx`` along its best-scored inputs; the children in queue order.

        Each box is halved ``d`` times at once (``2**d`` children, ``depth + d``), ``d`` the fewest halvings
        that make at least ``SplitConfig.min_batch`` children. Children inherit their parent's slopes.
        """
        scores = self._split_scores(b, idx)
        want = int(np.ceil(np.log2(max(self.cfg.min_batch / idx.size, 1.0))))
        d = max(1, min(want, self.cfg.max_fan_out))
        # greedy: the best-scored input, then its score halved (a halving halves its width, and the
        # |coefficient| x width part of its share with it), and again; an input may be chosen twice
        dims = np.empty((idx.size, d), dtype=np.int64)
        r = np.arange(idx.size)
        for j in range(d):
            dims[:, j] = scores.argmax(axis=1)
            scores[r, dims[:, j]] /= 2
        # most promising boxes (largest margin bound) last: the LIFO queue bounds them next; near-zero boxes
        # (unprovable, searched only for a violation) first, so they are bounded after the others
        order = np.lexsort((b.box_ub[idx], ~near[idx]))
        parents = idx[order]
        lo, hi, depth, dims = b.lo[parents], b.hi[parents], b.depth[parents], dims[order]
        for j in range(d):  # each halving doubles every box, children kept next to their siblings
            dim = dims[:, j]
            mid = (lo[r, dim] + hi[r, dim]) / 2
            left_hi = hi.copy()
            left_hi[r, dim] = mid
            right_lo = lo.copy()
            right_lo[r, dim] = mid
            n_in = lo.shape[1]
            lo = np.stack([lo, right_lo], axis=1).reshape(-1, n_in)
            hi = np.stack([left_hi, hi], axis=1).reshape(-1, n_in)
            dims = np.repeat(dims, 2, axis=0)
            r = np.arange(lo.shape[0])
        self.tally.splits += idx.size * (2**d - 1)
        warm = None if b.warm is None else b.warm.take(np.repeat(parents, 2**d))
        return _Open(lo, hi, np.repeat(depth + d, 2**d), warm, np.repeat(b.box_ub[parents], 2**d))

    def _record(self, b: _Batch, safe: np.ndarray) -> None:
        """Keep the boxes proved safe with their proof per polytope, for the certificate."""
        idx = np.flatnonzero(safe)
        if idx.size == 0:
            return
        lams, alphas = [], []
        by_crown = b.proofs.crown[idx] < -(self.tol + b.r_box[idx, None])  # (n, P)
        for p, g in enumerate(self.groups):
            unit = np.zeros((idx.size, len(g)))
            unit[np.arange(idx.size), b.proofs.binding[idx, p] - g[0]] = 1.0  # a group: consecutive columns
            crown = by_crown[:, p]
            lams.append(np.where(crown[:, None], unit, b.proofs.lam[p][idx]))
            alphas.append([np.where(crown[:, None], np.nan, a[idx]) for a in b.proofs.alpha[p]])
        self.leaves.append((b.lo[idx].copy(), b.hi[idx].copy(), lams, alphas))

    def proof(self) -> RegionProof:
        """The region's leaves and their proofs, for the checker (``colonverify.proof``)."""
        n_polys, hidden = len(self.groups), self.net.hidden_sizes
        cat = lambda arrays, width: np.concatenate(arrays) if arrays else np.empty((0, width))  # noqa: E731
        return RegionProof(
            cat([lf[0] for lf in self.leaves], self.net.input_dim),
            cat([lf[1] for lf in self.leaves], self.net.input_dim),
            tuple(cat([lf[2][p] for lf in self.leaves], len(self.groups[p])) for p in range(n_polys)),
            tuple(
                tuple(cat([lf[3][p][k] for lf in self.leaves], n) for k, n in enumerate(hidden))
                for p in range(n_polys)
            ),
        )

    def step(self, boxes: _Open) -> _Open:
        """Bound, falsify and prune one batch; return the children still to be searched."""
        lo, depth = boxes.lo, boxes.depth
        t = self.tally
        t.boxes += lo.shape[0]
        t.bound_evals += 1
        t.max_depth = max(t.max_depth, int(depth.max()))
        none = boxes.take(slice(0, 0))
        b = self._bound(boxes)
        safe = b.box_ub < -(self.tol + b.r_box)
        m_box, r_point = self._falsify(b, safe)
        if depth.max() == 0:  # the root box
            self.root_upper, self.root_rounding = float(b.box_ub.max()), float(b.r_box.max())
        self._record(b, safe)
        unsafe = ~safe & (b.box_lb >= 0)
        t.safe += float(b.frac[safe].sum())
        t.unsafe += float(b.frac[unsafe].sum())
        self.decided += float(b.frac[safe].sum() + b.frac[unsafe].sum())
        if self.ends():
            return none
        open_, near = self._hold_near_zero(b, ~safe & ~unsafe, m_box, r_point)
        leaf_ub = b.box_ub.copy()  # per box, the best proved bound (the exact engine may lower it)
        too_small = self._settle_small(b, open_, leaf_ub)
        if too_small is None:
            return none
        open_ &= ~too_small
        if np.any(~open_):  # boxes not split further: their bounds cover them for good
            self.leaf_upper = max(self.leaf_upper, float(leaf_ub[~open_].max()))
            self.leaf_deployed = max(self.leaf_deployed, float((leaf_ub + b.r_box)[~open_].max()))
        idx = np.flatnonzero(open_)
        return self._bisect(b, idx, near) if idx.size else none

    def run(self) -> str:
        """Search until proved, a candidate is found (unless counting) or time runs out."""
        # bound the root first: a property the root bounds prove needs no attack at all
        root = _Open(self.box.lo[None, :].copy(), self.box.hi[None, :].copy(), np.zeros(1, dtype=np.int64))
        t_root = time.perf_counter()
        children = self.step(root)
        # seconds per box, first from the root alone (pessimistic: a batch shares its fixed costs), so that
        # the first batch of children already fits the time left
        per_box = time.perf_counter() - t_root
        if self.ends():
            return "sat"
        if len(children) == 0 and self.root_upper < -(self.tol + self.root_rounding):  # proved at the root
            m, _ = margins(self.folded, self.groups, self.box.center[None, :])
            self.tally.sampled(self.box.center[None, :], m)  # the witness of the verdict's margin_lower
            return "done"
        # also when the root is closed as near zero (a wide rounding bound): SAT may still be found
        self.root_attack()
        if self.ends():
            return "sat"
        if len(children) == 0:
            return "done"
        queue: list[_Open] = [children]
        pending = len(children)
        while pending:
            if self.deadline.expired():
                # the proved bound left: the closed boxes' and each open box's (its parent's bound)
                left = [float(p.ub.max()) if p.ub is not None else self.root_upper for p in queue if len(p)]
                self.searched_upper = min(self.root_upper, max([self.leaf_upper, *left]))
                return "timeout"
            fifo = self.count and self.found is not None  # counting past a violation: breadth first
            if fifo and self.weight - self.decided <= self.cfg.count_resolution * self.weight:
                return "counted"
            # near the deadline, a batch no larger than the time left allows (measured seconds per box)
            size = int(min(self.batch, max(8, self.deadline.left() / max(per_box, 1e-9))))
            # a full batch from the queue's end (or front): children of one step are often far fewer
            # than a batch, and a batch's fixed costs (attacks, alpha steps) then dominate
            parts, n_parts = [], 0
            while queue and n_parts < size:
                parts.append(queue.pop(0) if fifo else queue.pop())
                n_parts += len(parts[-1])
            boxes = _Open.concat(parts if fifo else parts[::-1])
            if len(boxes) > size:
                if fifo:
                    queue.insert(0, boxes.take(slice(size, None)))
                    boxes = boxes.take(slice(0, size))
                else:
                    queue.append(boxes.take(slice(0, -size)))
                    boxes = boxes.take(slice(-size, None))
            pending -= len(boxes)
            t_step = time.perf_counter()
            children = self.step(boxes)
            seconds = (time.perf_counter() - t_step) / len(boxes)
            per_box = max(seconds, 0.8 * per_box)  # pessimistic average
            if self.ends():
                return "sat"
            after = self.cfg.piece_ascent_after
            if not self.climbed and self.found is None and after is not None and self.tally.boxes >= after:
                self.climb()
                if self.ends():
                    return "sat"
            if len(children):
                queue.append(children)
                pending += len(children)
        return "done"


def _root_upper(net: Network, region: Region) -> float:
    """A proved upper bound on ``region``'s margin from one bound call on its whole box."""
    if any(hs.n_constraints == 0 for hs in region.unsafe):
        return np.inf
    folded, groups, _ = _fold(region, net)
    lin = compute_bounds(folded, region.box.lo[None, :], region.box.hi[None, :]).linear
    assert lin is not None
    return float(max(lin.upper[0, list(g)].min() for g in groups))


def verify_split(
    net: Network, prop: Property, options: VerifyOptions, deadline: Deadline,
    config: SplitConfig | None = None, rounding: RoundingModel | None = None,
) -> EngineResult:  # fmt: skip
    """Decide ``prop`` by input splitting; ``options.count`` also measures the violation rate.

    ``rounding`` is the deployed arithmetic (default: ``net`` in float64), bounded per box. ``margin_upper``
    is, per region, the largest proved bound over the leaves of a completed search (else the root box's);
    the largest over regions. For a completed search, ``margin_upper + rounding`` (the result's) is the
    largest leaf bound plus its rounding bound: a proved bound on the deployed model's margin.
    """
    config = config or SplitConfig()
    rng = np.random.default_rng(options.seed)
    tally = _Tally()
    weights = region_weights(prop)
    best: _Found | None = None
    timed_out = undecided = False
    left_upper, r_stop = np.inf, -1  # on a timeout: the proved bound over what the stopped search left
    deployed = rounding or RoundingModel.plain(net, "float64")
    upper = [np.inf] * len(prop.regions)  # per region; unsearched regions get their root bound below
    leaf_deployed: list[float | None] = [None] * len(prop.regions)
    proofs: list[RegionProof | None] = [None] * len(prop.regions)
    r = -1  # the last region searched
    for r, (region, weight) in enumerate(zip(prop.regions, weights, strict=True)):
        if any(hs.n_constraints == 0 for hs in region.unsafe):  # every output is unsafe
            best = best or _Found(region.box.center.copy(), float("inf"))
            tally.unsafe += weight
        else:
            search = _RegionSearch(net, region, weight, options, config, deadline, tally, rng, deployed)
            outcome = search.run()
            upper[r] = search.leaf_upper if outcome == "done" else search.root_upper
            leaf_deployed[r] = search.leaf_deployed if outcome == "done" else None
            undecided |= search.undecided_exact
            if outcome == "done" and not search.uncertified:
                proofs[r] = search.proof()
            if search.found is not None and (best is None or search.found.margin > best.margin):
                best = search.found
            if outcome == "timeout":
                timed_out, left_upper, r_stop = True, search.searched_upper, r
                break
        if best is not None and not options.count:
            break
    for unsearched in range(r + 1, len(prop.regions)):
        upper[unsearched] = _root_upper(net, prop.regions[unsearched])
    margin_upper = max(upper)
    done = [v for v in leaf_deployed if v is not None]
    covered = max(done) - margin_upper if len(done) == len(leaf_deployed) else None
    violation = _violation(tally)
    stats = _stats(tally)
    if best is not None:
        return EngineResult(Status.SAT, best.x, margin_upper, stats=stats, violation=violation)
    if timed_out:
        bound = max([left_upper, *(u for r, u in enumerate(upper) if r != r_stop)])  # the others' bounds
        return EngineResult(
            Status.TIMEOUT, tally.best_x, margin_upper, timeout_reason(tally.boxes, "box", bound), stats,
            violation,
        )  # fmt: skip
    # every proved leaf is below -(tol + its rounding), so margin_upper + covered < -tol (a guard)
    beyond = covered is not None and margin_upper < -(options.tolerance + covered)
    if tally.near_zero > 0 or undecided or tally.unsafe > 0 or not beyond:
        why = _unknown_reason(tally, undecided)
        return EngineResult(Status.UNKNOWN, tally.best_x, margin_upper, why, stats, violation, covered)
    violation = {"violated": 0.0, "holds": 1.0, "undecided": 0.0}
    done_proofs = [pr for pr in proofs if pr is not None]
    proof = done_proofs if len(done_proofs) == len(proofs) else None
    return EngineResult(Status.UNSAT, tally.best_x, margin_upper, "", stats, violation, covered, proof)


def _violation(tally: _Tally) -> dict[str, float]:
    """The shares of the precondition proved violated, proved to hold and left undecided."""
    unsafe = min(tally.unsafe, 1.0)
    safe = min(tally.safe, 1.0 - unsafe)
    return {"violated": unsafe, "holds": safe, "undecided": max(0.0, 1.0 - unsafe - safe)}


def _stats(t: _Tally) -> Stats:
    """What the search did, as the verdict's statistics."""
    extra = {"max_depth": t.max_depth, "attack_points": t.attack_points, "alpha_rows": t.alpha_rows}
    return Stats(t.boxes, t.bound_evals, t.exact_calls, t.splits, extra)


def _unknown_reason(tally: _Tally, undecided: bool) -> str:
    """Why a completed search with no counterexample proves nothing (the first reason that applies)."""
    if tally.near_zero > 0:
        return f"near-zero margin: a sampled input has margin {tally.best_sampled:.3g} (within tolerance)"
    if undecided:
        return "the exact engine could not settle a small box"
    if tally.unsafe > 0:  # bounds say violated but no float64 point confirmed it
        return "bounds prove a violation but no sampled input confirmed it"
    # unreachable up to float rounding of the sum
    return "the proved margin is not below the tolerance plus the rounding bound"
