"""Complete engine: branch and bound over unstable ReLUs with beta-CROWN bounds (method ``relu-split``).

The box stays whole; a domain fixes the phase of some ReLUs (Wang et al., "Beta-CROWN", NeurIPS 2021). Per
(region, polytope) pair: root bounds and an attack, then best-first batches of domains split by
``branching``; a domain below ``-tolerance`` is closed, one with every phase fixed is an LP, and past
``max_domains`` the pair goes to the exact MILP. Measurements: benchmarks/README.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from colonverify.bounds.backward import (
    Domains,
    backward,
    lambda_weights,
    optimise,
    tighten_intermediate,
)
from colonverify.bounds.deployed import deployed_bound, runtime_bounds
from colonverify.bounds.interval import affine_interval
from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.bounds.symbolic import linear_output_bounds
from colonverify.network import FloatArray, Network
from colonverify.proof.certificate import RegionProof
from colonverify.properties.property import Box, HalfSpaces, Property
from colonverify.rounding import RoundingModel
from colonverify.verify.attack import margins, sample_and_climb
from colonverify.verify.common import Deadline, VerifyOptions, engine_options, margin_rounding
from colonverify.verify.encoding import highs, new_solver, piece_lp
from colonverify.verify.engine_result import EngineResult, timeout_reason
from colonverify.verify.milp import solve_polytope
from colonverify.verify.verdict import Stats, Status

BRANCHING = ("fsb", "babsr")


@dataclass(frozen=True)
class ReluSplitConfig:
    """Branch-and-bound settings (measured in ``benchmarks/relu_split_bench.py``)."""

    branching: str = "fsb"
    """``fsb`` (filtered smart branching) or ``babsr`` (largest intercept score)."""
    fsb_candidates: int = 4
    """Neurons per domain whose children FSB bounds before choosing."""
    batch: int = 64
    """Domains split per step."""
    steps: int = 20
    """Optimisation steps per batch of children (root: twice as many)."""
    max_domains: int = 20_000
    """Open domains beyond which the pair is handed to the exact MILP."""
    attack_samples: int = 256
    """Random starts of the root falsification."""
    intermediate_steps: int = 20
    """Optimisation steps for the root's hidden-layer bounds (0: CROWN's only)."""


@dataclass
class _Pair:
    """The outcome of one (region, polytope) pair."""

    status: str  # "unsat", "sat", "timeout", "undecided"
    upper: float | None
    best_x: FloatArray | None
    best_margin: float
    leaves: list[_Leaves] | None = None
    """With "unsat": the closed domains, for the certificate (None: some were closed by an LP or the
    MILP, whose answers are no checked proof)."""
    rows: list | None = None
    """The root's optimised hidden rows (``tighten_intermediate``'s ``record``)."""
    deployed: float | None = None
    """With "unsat" proved in the deployed arithmetic at the root: that proved bound on the deployed
    margin (None: ``upper`` plus the rounding bound the tolerance was widened by)."""


@dataclass(frozen=True, eq=False)
class _Leaves:
    """Closed domains of one pair: per hidden layer their phases, slopes and multipliers, and ``lambda``."""

    sign: list[np.ndarray]
    alpha: list[FloatArray]
    beta: list[FloatArray]
    lam: FloatArray

    @staticmethod
    def of(dom: Domains, idx: np.ndarray) -> _Leaves:
        return _Leaves(
            [dom.sign[k][idx].copy() for k in range(len(dom.lo))], [a[idx].copy() for a in dom.alpha],
            [b[idx].copy() for b in dom.beta], lambda_weights(dom.theta[idx]),
        )  # fmt: skip


def _lp_dual(
    folded: Network, dom: Domains, i: int, box: Box, deadline: Deadline
) -> tuple[float, FloatArray] | None:
    """Domain ``i`` with every ReLU's phase fixed is one LP in the inputs, ``max t  s.t.  t <= s_k(x),
    the split phases, the box``. Its optimal dual multipliers are the domain's ``lambda`` (on the slacks)
    and ``beta`` (on the split phases), written into ``dom``: with them the backward bound is the LP's
    optimum (strong duality), so the checker can re-derive it. Returns that optimum and the LP's maximiser
    (the domain's exact margin and where it is reached), or None."""
    hp = highs()

    def phases(k: int, W_z: FloatArray, b_z: FloatArray) -> tuple[np.ndarray, np.ndarray]:
        sign = dom.sign[k][i]  # the split phases; an unsplit neuron is active where its bound says so
        return (sign > 0) | ((sign == 0) & (dom.lo[k][i] >= 0)), sign

    lp, where = piece_lp(folded, box.lo, box.hi, phases)
    n_phases = len(where)
    # one thread, as every HiGHS of this process: a HiGHS thread pool started here would be broken in
    # the exact engines' forked children ("Not Set")
    solver = new_solver(max(deadline.left(), 1e-3))  # within the query's time
    solver.passModel(lp)
    solver.run()
    if solver.getModelStatus() != hp.HighsModelStatus.kOptimal:
        return None
    duals = np.abs(np.asarray(solver.getSolution().row_dual, dtype=np.float64))
    lam = duals[n_phases:]
    if lam.sum() <= 0:
        return None
    dom.theta[i] = np.where(lam > 0, np.log(np.maximum(lam / lam.sum(), 1e-300)), -np.inf)
    for (k, j), y in zip(where, duals[:n_phases], strict=True):
        dom.beta[k][i, j] = y / lam.sum()
    x = box.clip(np.asarray(solver.getSolution().col_value[: box.lo.size], dtype=np.float64))
    return float(solver.getInfo().objective_function_value), x


def _pair_proof(
    box: Box, parts: list[_Leaves], region: int, poly: int, tightened: list, hidden: tuple[int, ...]
) -> RegionProof:
    """The pair's closed domains as one proof for the checker (every leaf on the pair's whole box), with
    the root's optimised hidden rows (per hidden layer: neurons, sides, slopes of the layers before)."""

    def joined(field: str) -> tuple[np.ndarray, ...]:
        return tuple(np.concatenate(x) for x in zip(*[getattr(p, field) for p in parts]))

    n = sum(len(p.lam) for p in parts)
    sign = tuple(c.astype(np.int8) for c in joined("sign"))
    lam = (np.concatenate([p.lam for p in parts]),)
    box_lo, box_hi = np.tile(box.lo, (n, 1)), np.tile(box.hi, (n, 1))
    rows = []
    for k in range(len(hidden)):
        no_rows = (k, np.zeros(0, dtype=np.int64), np.zeros(0), [np.zeros((0, n)) for n in hidden[:k]])
        blocks = [no_rows, *(t for t in tightened if t[0] == k)]
        slopes = tuple(np.concatenate([t[3][i] for t in blocks]) for i in range(k))
        rows.append((np.concatenate([t[1] for t in blocks]), np.concatenate([t[2] for t in blocks]), slopes))
    return RegionProof(
        box_lo, box_hi, lam, (joined("alpha"),), region, (poly,), sign, (joined("beta"),), tuple(rows)
    )


class _Deployed(NamedTuple):
    """The deployed arithmetic of a search whose tolerance was widened by ``rounding``."""

    model: RoundingModel
    """The deployed arithmetic plus this process's own float64."""
    tolerance: float
    """The plain tolerance: a bound on the deployed margin must be below ``-tolerance``."""
    rounding: float
    """The whole box's rounding bound the search's tolerance was widened by."""


class _RuntimeErrors(NamedTuple):
    """The deployed arithmetic's errors on one box (``RoundingModel.layer_errors``)."""

    fresh: list[FloatArray]
    """The input cast's rounding, then each layer's own (``bounds.deployed``'s ``fresh``)."""
    hidden: list[FloatArray]
    """Per hidden layer, a bound on ``|runtime z_k - exact z_k|``."""


class _Tally:
    def __init__(self) -> None:
        self.domains = self.batches = self.splits = self.lps = self.fallbacks = self.intermediate_rows = 0
        self.deployed_closed = 0  # domains closed by their bound in the deployed arithmetic


def _scores(dom: Domains, mu: list[FloatArray]) -> list[FloatArray]:
    """BaBSR-style score per unstable, unsplit neuron (``-inf`` elsewhere): how much its relaxation
    loosens the bound, the chord intercept ``-u l / (u - l)`` times its positive coefficient, plus the
    lower line's worst gap ``min(u, -l)`` times a negative one (a quarter weight: it is not all lost)."""
    out = []
    for k in range(len(dom.lo)):
        lo, hi = dom.lo[k], dom.hi[k]
        unstable = (lo < 0) & (hi > 0) & (dom.sign[k] == 0)
        width = np.where(unstable, hi - lo, 1.0)
        intercept = np.where(unstable, -hi * lo / width, 0.0)
        score = np.maximum(mu[k], 0.0) * intercept + 0.25 * np.maximum(-mu[k], 0.0) * np.minimum(hi, -lo)
        out.append(np.where(unstable, score + 1e-12, -np.inf))
    return out


def _children(net: Network, dom: Domains, layer: np.ndarray, neuron: np.ndarray) -> Domains:
    """Both children of every domain (active halves first), later layers re-tightened by intervals."""
    n_layers, D = len(dom.lo), len(dom)
    kids = Domains.concat([dom.take(np.arange(D)), dom.take(np.arange(D))])
    rows = np.arange(2 * D)
    lay = np.concatenate([layer, layer])
    neu = np.concatenate([neuron, neuron])
    side = np.concatenate([np.ones(D, dtype=np.int8), -np.ones(D, dtype=np.int8)])
    for k in range(n_layers):
        sel = lay == k
        r, j = rows[sel], neu[sel]
        act = side[sel] > 0
        kids.lo[k][r[act], j[act]] = 0.0
        kids.hi[k][r[~act], j[~act]] = 0.0
        kids.sign[k][r, j] = side[sel]
        kids.beta[k][r, j] = 0.0
    for k in range(1, n_layers):  # intervals from the (clamped) previous layer, intersected
        W, b = net.layers[k].W, net.layers[k].b
        z_lo, z_hi = affine_interval(W, b, np.maximum(kids.lo[k - 1], 0.0), np.maximum(kids.hi[k - 1], 0.0))
        kids.lo[k] = np.maximum(kids.lo[k], z_lo)
        kids.hi[k] = np.minimum(kids.hi[k], z_hi)
        split = kids.sign[k] != 0  # split neurons keep their clamp (an interval cannot undo it)
        kids.lo[k] = np.where(split & (kids.sign[k] > 0), np.maximum(kids.lo[k], 0.0), kids.lo[k])
        kids.hi[k] = np.where(split & (kids.sign[k] < 0), np.minimum(kids.hi[k], 0.0), kids.hi[k])
    return kids


def _infeasible(dom: Domains) -> np.ndarray:
    """Domains whose bounds cross (some ``lo > hi``): empty, nothing to prove there."""
    bad = np.zeros(len(dom), dtype=bool)
    for lo, hi in zip(dom.lo, dom.hi):  # by more than rounding: z = 0 exactly lies in both children
        bad |= np.any(lo > hi + 1e-9 * (1.0 + np.abs(hi)), axis=1)
    return bad


def _choose(
    net: Network, dom: Domains, mu: list[FloatArray], x_lo: FloatArray, x_hi: FloatArray,
    config: ReluSplitConfig,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The (layer, neuron) to split in each domain."""
    scores = _scores(dom, mu)
    flat = np.concatenate(scores, axis=1)
    offsets = np.cumsum([0, *(s.shape[1] for s in scores)])
    D = len(dom)
    if config.branching == "babsr" or config.fsb_candidates <= 1:
        pick = flat.argmax(axis=1)
    else:
        K = min(config.fsb_candidates, flat.shape[1])
        top = np.argsort(-flat, axis=1)[:, :K]  # (D, K)
        valid = np.isfinite(np.take_along_axis(flat, top, axis=1))
        cand = top.reshape(-1)
        layer = np.searchsorted(offsets, cand, side="right") - 1
        neuron = cand - offsets[layer]
        rep = dom.take(np.repeat(np.arange(D), K))
        kids = _children(net, rep, layer, neuron)
        bound = backward(net, kids, x_lo, x_hi).bound
        bound = np.where(_infeasible(kids), -np.inf, bound)
        worst = np.maximum(bound[: D * K], bound[D * K :]).reshape(D, K)
        worst = np.where(valid, worst, np.inf)
        pick = top[np.arange(D), worst.argmin(axis=1)]
    layer = np.searchsorted(offsets, pick, side="right") - 1
    return layer, pick - offsets[layer]


def _root_domain(pre: list[tuple[FloatArray, FloatArray]], m: int) -> Domains:
    lo = [np.array(z_lo)[None, :] for z_lo, _ in pre]
    hi = [np.array(z_hi)[None, :] for _, z_hi in pre]
    alpha = [np.where(h >= -l, 1.0, 0.0) for l, h in zip(lo, hi)]
    return Domains(
        lo, hi, [np.zeros(l.shape, dtype=np.int8) for l in lo], alpha, [np.zeros(l.shape) for l in lo],
        np.zeros((1, m)),
    )  # fmt: skip


def _n_unstable(dom: Domains) -> np.ndarray:
    """Unstable ReLUs per domain: an array of ``len(dom)`` counts, zeros when the network has no hidden
    layer (one affine map: the root is already the exact LP leaf)."""
    count = np.zeros(len(dom), dtype=np.int64)
    for lo, hi in zip(dom.lo, dom.hi):
        count += np.sum((lo < 0) & (hi > 0), axis=1)
    return count


class _PairSearch:
    """The search of one (region, polytope) pair and what it has found so far: the input with the largest
    margin seen (``best_x``, ``best_m``), the largest bound of the domains closed (``closed_upper``), their
    leaves for the certificate (``None`` once one is closed by an LP: no checked proof) and whether an
    exact margin fell within the tolerance (``undecided``)."""

    def __init__(
        self, net: Network, box: Box, hs: HalfSpaces, options: VerifyOptions, deadline: Deadline,
        config: ReluSplitConfig, tally: _Tally, deployed: _Deployed | None = None,
    ) -> None:  # fmt: skip
        self.net, self.box, self.hs = net, box, hs
        self.deployed = deployed  # the deployed arithmetic and the plain tolerance
        self.root: list[tuple[FloatArray, FloatArray]] | None = None  # the root's hidden bounds
        self.runtime: list[tuple[FloatArray, FloatArray]] = []  # the runtime's hidden bounds on the box
        self.r = 0.0 if deployed is None else deployed.rounding
        self.closed_runtime = -np.inf  # the largest proved deployed margin bound of the domains closed
        self.options, self.deadline, self.config, self.tally = options, deadline, config, tally
        self.tol = options.tolerance
        # a candidate violation is one past the plain tolerance (the facade replays it on the deployed model);
        # the widened one is for proofs only
        self.sat_tol = deployed.tolerance if deployed is not None else options.tolerance
        self.folded = net.then(-hs.A, hs.b)
        self.groups = (tuple(range(hs.n_constraints)),)
        self.x_lo, self.x_hi = box.lo[None, :], box.hi[None, :]
        self.best_x = box.center.copy()
        self.best_m = float(margins(self.folded, self.groups, box.center[None, :])[0][0])
        self.out_hi: FloatArray = np.empty(0)  # the root's upper bounds of the slacks (set by run)
        self.tightened: list = []  # the root's optimised hidden rows, which every domain's bounds start from
        self.leaves: list[_Leaves] | None = []
        self.closed_upper = -np.inf
        self.undecided = False

    def pair(
        self, status: str, upper: float | None, leaves: list[_Leaves] | None = None, rows: list | None = None
    ) -> _Pair:
        """The pair's outcome, with the best point seen so far."""
        return _Pair(status, upper, self.best_x, self.best_m, leaves, rows)

    def violated(self) -> bool:
        return self.best_m >= self.sat_tol

    def consider(self, X: FloatArray) -> None:
        """Keep the row of ``X`` with the largest margin if it beats the best seen."""
        m, _ = margins(self.folded, self.groups, X)
        i = int(np.argmax(m))
        if m[i] > self.best_m:
            self.best_x, self.best_m = X[i].copy(), float(m[i])

    def run(self, attacked: FloatArray) -> _Pair:
        """Decide the pair: the root's bounds and the pair's attack (done for every pair before any search),
        the root's optimised bound (once more after tightening the hidden bounds, where that may help), then
        ReLU-splitting branch and bound."""
        folded, config, deadline, tol = self.folded, self.config, self.deadline, self.tol
        x_lo, x_hi = self.x_lo, self.x_hi
        lb, _ = linear_output_bounds(folded, x_lo, x_hi)
        pre = [(z_lo[0], z_hi[0]) for z_lo, z_hi in lb.hidden]
        self.out_hi = out_hi = lb.output[1][0]
        self.consider(attacked)
        upper = float(np.min(out_hi))  # interval/CROWN bound of the smallest slack
        if self.violated():
            return self.pair("sat", upper)
        m = folded.output_dim
        dom = _root_domain(pre, m)
        if upper < -tol:  # CROWN's bound of the smallest slack proves it alone, with adaptive slopes
            unit = _Leaves.of(dom, np.array([0]))
            lam = np.zeros((1, m))
            lam[0, int(np.argmin(out_hi))] = 1.0
            nan = [np.full_like(a, np.nan) for a in unit.alpha]
            return self.pair("unsat", upper, [_Leaves(unit.sign, nan, unit.beta, lam)])
        bound, cand, last = optimise(folded, dom, x_lo, x_hi, steps=2 * config.steps, deadline=deadline)
        self.tally.domains += 1
        self.consider(np.vstack([cand, last.x_star]))
        upper = min(upper, float(bound[0]))
        if upper >= -tol and config.intermediate_steps and len(pre) > 1:  # tighter hidden bounds, once
            self.tally.intermediate_rows += tighten_intermediate(
                folded, dom, x_lo, x_hi, config.intermediate_steps, deadline=deadline, record=self.tightened
            )
            bound, cand, last = optimise(folded, dom, x_lo, x_hi, steps=2 * config.steps, deadline=deadline)
            self.consider(np.vstack([cand, last.x_star]))
            upper = min(upper, float(bound[0]))
        if self.violated():
            return self.pair("sat", upper)
        if upper < -tol:
            return self.pair("unsat", upper, [_Leaves.of(dom, np.array([0]))], self.tightened)
        self.root = [(lo[0].copy(), hi[0].copy()) for lo, hi in zip(dom.lo, dom.hi)]
        proved = self._deployed_root(dom, upper)
        if proved is not None:
            return proved
        if _n_unstable(dom)[0] == 0:
            return self._one_lp(dom, upper)
        return self._branch_and_bound(dom, upper, last.mu)

    @cached_property
    def runtime_errors(self) -> _RuntimeErrors | None:
        """The deployed arithmetic's errors on the pair's box (``RoundingModel.layer_errors``, from the root's
        hidden bounds: they hold in every domain), computed once and with them ``runtime``, the runtime's own
        hidden bounds on the box (tighter than the exact ones widened); None where a value may overflow."""
        assert self.deployed is not None and self.root is not None
        out = (np.full(self.net.output_dim, -np.inf), np.full(self.net.output_dim, np.inf))  # unused
        box = self.box
        fresh, totals = self.deployed.model.layer_errors(self.net, box.lo, box.hi, [*self.root, out])
        if not all(np.all(np.isfinite(v)) for v in fresh + totals):
            return None
        pre = [(lo[None], hi[None]) for lo, hi in self.root]
        self.runtime = runtime_bounds(self.net, self.x_lo, self.x_hi, pre, fresh, totals[:-1])
        return _RuntimeErrors(fresh, totals[:-1])

    def _widened(self, dom: Domains) -> Domains | None:
        """``dom`` with bounds that hold for the runtime's pre-activations: each widened by its error, within
        the runtime's own bounds on the box."""
        errors = self.runtime_errors
        if errors is None:
            return None
        wide = dom.take(np.arange(len(dom)))
        wide.lo = [np.maximum(lo - e, r_lo) for lo, e, (r_lo, _) in zip(wide.lo, errors.hidden, self.runtime)]
        wide.hi = [np.minimum(hi + e, r_hi) for hi, e, (_, r_hi) in zip(wide.hi, errors.hidden, self.runtime)]
        return wide

    def _deployed_bounds(self, wide: Domains) -> FloatArray:
        """Per widened domain (``_widened``: its errors exist), a proved bound on the deployed model's margin
        (``deployed_bound``)."""
        errors = self.runtime_errors
        assert errors is not None
        x_lo, x_hi = self.x_lo, self.x_hi
        return deployed_bound(self.folded, wide, x_lo, x_hi, errors.fresh, errors.hidden, -self.hs.A)

    def _deployed_one(self, kids: Domains, i: int) -> float | None:
        """Domain ``i``'s deployed bound if it proves the domain (counted), else None."""
        if self.deployed is None:
            return None
        wide = self._widened(kids.take(np.array([i])))
        bound = None if wide is None else float(self._deployed_bounds(wide)[0])
        if bound is None or not bound < -self.sat_tol:
            return None
        self.tally.deployed_closed += 1
        return bound

    def _deployed_root(self, dom: Domains, upper: float) -> _Pair | None:
        """The root proved in the deployed arithmetic itself, when the tolerance widened by the whole box's
        rounding bound blocks it: its slopes re-optimised on bounds widened by their errors (the lines must
        hold for the runtime's values) and each layer's rounding entered through the bound's coefficient on
        that layer (``bounds.deployed``). None if that does not prove it."""
        if self.deployed is None or upper >= -self.deployed.tolerance or self.deadline.expired():
            return None
        wide = self._widened(dom)
        if wide is None:
            return None
        optimise(self.folded, wide, self.x_lo, self.x_hi, steps=2 * self.config.steps, deadline=self.deadline)
        bound = float(self._deployed_bounds(wide)[0])
        if not bound < -self.deployed.tolerance:
            return None
        return _Pair("unsat", upper, self.best_x, self.best_m, [_Leaves.of(wide, np.array([0]))],
                     self.tightened, deployed=max(upper, bound))  # fmt: skip

    def exact_leaf(self, d: Domains, i: int) -> float | None:
        """The exact margin bound of domain ``i`` (every phase fixed: an LP); ``None`` if unsolved."""
        self.tally.lps += 1
        hidden = tuple((d.lo[k][i], d.hi[k][i]) for k in range(len(d.lo)))
        bounds = LayerBounds((*hidden, (np.full_like(self.out_hi, -np.inf), self.out_hi)))
        state, x, _, dual, _ = solve_polytope(
            self.net, self.box, self.hs, self.deadline, self.options.seed, lb=bounds
        )
        if x is not None:
            self.consider(x[None, :])
        if "Infeasible" in state:
            return -np.inf  # the phase constraints leave no input: nothing to prove
        if state != "optimal" or not np.isfinite(dual):
            return None
        return float(dual)

    def _one_lp(self, dom: Domains, upper: float) -> _Pair:
        """No unstable ReLU at the root: the pair is one LP."""
        value = self.exact_leaf(dom, 0)
        if self.violated():
            return self.pair("sat", upper)
        if value is None:
            return self.pair("undecided", upper)
        return self.pair("unsat" if value < -self.tol else "undecided", min(upper, value), None)

    def _branch_and_bound(self, dom: Domains, upper: float, mu: list[FloatArray]) -> _Pair:
        """Split the open domain with the largest bound, a batch at a time, until none is open; the MILP
        on the whole pair once there are too many."""
        open_dom, open_bound, open_mu = dom, np.array([upper]), mu
        while len(open_dom):
            if self.violated():
                return self.pair("sat", upper)
            if self.deadline.expired():
                return self.pair("timeout", max(self.closed_upper, float(open_bound.max())))
            if len(open_dom) > self.config.max_domains:
                return self._milp_fallback(upper, open_bound)
            open_dom, open_bound, open_mu = self._branch(open_dom, open_bound, open_mu)
        if self.violated():
            return self.pair("sat", upper)
        final = self.closed_upper if np.isfinite(self.closed_upper) else upper
        if self.undecided:
            return self.pair("undecided", final)
        done = self.pair("unsat", final, self.leaves, self.tightened)
        if self.deployed is not None and np.isfinite(self.closed_runtime):
            done.deployed = self.closed_runtime
        return done

    def _milp_fallback(self, upper: float, open_bound: FloatArray) -> _Pair:
        """Too many open domains: the exact MILP decides the whole pair (no checked proof)."""
        tol = self.tol
        self.tally.fallbacks += 1
        state, x, primal, dual, _ = solve_polytope(
            self.net, self.box, self.hs, self.deadline, self.options.seed, decide=(self.sat_tol, -tol),
            starts=self.best_x[None, :],
        )  # fmt: skip
        if x is not None:
            self.consider(x[None, :])
        if self.violated():
            return self.pair("sat", upper)
        if state in ("optimal", "decided") and dual < -tol:
            return self.pair("unsat", max(self.closed_upper, dual), None)
        if state == "timeout":
            return self.pair("timeout", max(self.closed_upper, float(open_bound.max())))
        return self.pair("undecided", upper)

    def _branch(
        self, open_dom: Domains, open_bound: FloatArray, open_mu: list[FloatArray]
    ) -> tuple[Domains, FloatArray, list[FloatArray]]:
        """One batch: split the open domains with the largest bounds, bound their children, close those
        proved (or empty), and return the domains still open with their bounds and multipliers."""
        folded, config, tally, tol = self.folded, self.config, self.tally, self.tol
        order = np.argsort(-open_bound)
        now, rest = order[: config.batch], order[config.batch :]
        parent = open_dom.take(now)
        parent_mu = [mu[now] for mu in open_mu]
        layer, neuron = _choose(folded, parent, parent_mu, self.x_lo, self.x_hi, config)
        kids = _children(folded, parent, layer, neuron)
        tally.splits += len(parent)
        tally.batches += 1
        empty = _infeasible(kids)
        bound, cand, last = optimise(
            folded, kids, self.x_lo, self.x_hi, steps=config.steps, deadline=self.deadline
        )
        tally.domains += len(kids)
        self.consider(np.vstack([cand, last.x_star]))
        bound = np.minimum(bound, np.tile(open_bound[now], 2))  # a child's domain lies in its parent's
        keep = (~empty) & (bound >= -tol)
        runtime = bound + self.r  # a proved bound on each child's deployed margin
        if self.deployed is not None:  # closed in the deployed arithmetic where the widened tolerance blocks
            blocked = np.flatnonzero(keep & (bound < -self.deployed.tolerance))
            wide = self._widened(kids.take(blocked)) if blocked.size else None
            if wide is not None:
                on_runtime = self._deployed_bounds(wide)
                won = on_runtime < -self.deployed.tolerance
                keep[blocked[won]] = False
                runtime[blocked[won]] = on_runtime[won]
                tally.deployed_closed += int(won.sum())
        closed = (~empty) & ~keep
        if closed.any():
            self.closed_upper = max(self.closed_upper, float(bound[closed].max()))
            self.closed_runtime = max(self.closed_runtime, float(runtime[closed].max()))
        if self.leaves is not None and (closed.any() or empty.any()):
            self.leaves.append(_Leaves.of(kids, np.flatnonzero(closed | empty)))
        self._close_exact(kids, keep, bound)
        survivors = np.nonzero(keep)[0]
        open_dom = Domains.concat([open_dom.take(rest), kids.take(survivors)])
        open_bound = np.concatenate([open_bound[rest], bound[survivors]])
        open_mu = [np.concatenate([mu[rest], lm[survivors]]) for mu, lm in zip(open_mu, last.mu)]
        return open_dom, open_bound, open_mu

    def _close_exact(self, kids: Domains, keep: np.ndarray, bound: FloatArray) -> None:
        """Close the open children with every phase fixed, each one LP: by its multipliers (a checked
        proof) or by its exact margin (no checked proof). Updates ``keep`` and ``bound`` in place."""
        tol = self.tol
        exact = keep & (_n_unstable(kids) == 0)
        for i in np.nonzero(exact)[0]:
            if self.deadline.expired():
                return  # the rest stay open: the deadline ends the search
            solved = _lp_dual(self.folded, kids, int(i), self.box, self.deadline)  # all phases fixed: one LP
            dual = None if solved is None else solved[0]
            if solved is not None:
                self.consider(solved[1][None, :])
            # a proved bound on the deployed margin: the LP's plus the box's rounding, or (where that does
            # not prove it) the LP's multipliers in the deployed bound
            on_runtime = None
            if dual is not None and dual < -tol:
                on_runtime = dual + self.r
            elif dual is not None and dual < -self.sat_tol:
                on_runtime = self._deployed_one(kids, int(i))
            if dual is not None and on_runtime is not None:
                keep[i], bound[i] = False, dual  # closed by its multipliers: a checked proof
                self.closed_upper = max(self.closed_upper, dual)
                self.closed_runtime = max(self.closed_runtime, on_runtime)
                if self.leaves is not None:
                    self.leaves.append(_Leaves.of(kids, np.array([i])))
                continue
            # the LP solved is the domain's exact margin already; the MILP's LP only when it was not
            value = dual if dual is not None else self.exact_leaf(kids, int(i))
            if value is None:
                continue  # stays open with its bound; the deadline or the fallback ends it
            keep[i], bound[i] = False, value
            self.leaves = None  # closed by an LP: no checked proof
            if value >= -tol:
                self.undecided = True  # an exact margin in [-tol, tol): undecidable at this tolerance
            self.closed_upper = max(self.closed_upper, value)
            self.closed_runtime = max(self.closed_runtime, value + self.r)


def _root_upper(net: Network, box: Box, hs: HalfSpaces, deadline: Deadline) -> float:
    """CROWN's bound on the smallest slack of ``hs`` over ``box``: a pair's bound when it is not searched
    (``inf`` once time is up)."""
    if deadline.expired():
        return np.inf
    lb, _ = linear_output_bounds(net.then(-hs.A, hs.b), box.lo[None, :], box.hi[None, :], lower=False)
    return float(np.min(lb.output[1][0]))


def verify_relu_split(
    net: Network, prop: Property, options: VerifyOptions, deadline: Deadline,
    config: ReluSplitConfig | None = None, rounding: RoundingModel | None = None,
    rounding_bound: float | None = None,
) -> EngineResult:  # fmt: skip
    """Decide ``prop`` by ReLU-splitting branch and bound, one (region, polytope) pair at a time.

    With ``rounding`` (the deployed arithmetic), ``options.tolerance`` is the plain one: the search widens
    it by ``rounding_bound`` (default: ``margin_rounding`` over each region box), and a root the widened
    tolerance blocks may still be proved in the deployed arithmetic itself (``result.rounding`` then says
    what the deployed arithmetic added to ``margin_upper``).
    """
    config = config or ReluSplitConfig()
    deployed = None
    r = 0.0  # the whole box's rounding bound (with ``rounding``)
    if rounding is not None:
        r = margin_rounding(net, prop, rounding) if rounding_bound is None else rounding_bound
        deployed = _Deployed(rounding.plus(RoundingModel.plain(net, "float64")), options.tolerance, r)
        options = engine_options(options, r)
    if config.branching not in BRANCHING:
        raise ValueError(f"branching must be one of {BRANCHING}, got {config.branching!r}")
    rng = np.random.default_rng(options.seed)
    tally = _Tally()
    best_x, best_m = None, -np.inf
    uppers: list[float] = []  # a proved bound per (region, polytope) pair
    on_runtime: list[float] = []  # with ``rounding``: the same for the deployed model
    status, reason = Status.UNSAT, ""
    pairs = [(region.box, hs) for region in prop.regions for hs in region.unsafe]
    where = [(r, p) for r, region in enumerate(prop.regions) for p in range(len(region.unsafe))]
    proofs: list[RegionProof] | None = []
    for box, hs in pairs:
        if hs.n_constraints == 0:
            return EngineResult(Status.SAT, box.center, np.inf)
    # every pair's cheap attack first: a violated disjunct must not wait behind another one's search
    # (thousands of polytopes: once time is up, the pairs left are neither attacked nor bounded)
    none = (np.empty((0, net.input_dim)), np.full(1, -np.inf))
    attacked = [
        none if deadline.expired() else sample_and_climb(
            net.then(-hs.A, hs.b), (tuple(range(hs.n_constraints)),), box.lo, box.hi, rng,
            config.attack_samples, 16, 30,
        )
        for box, hs in pairs
    ]  # fmt: skip

    for X, m in attacked:
        if m.max() >= (options.tolerance if deployed is None else deployed.tolerance):
            uppers = [_root_upper(net, b, h, deadline) for b, h in pairs]
            return EngineResult(Status.SAT, X[int(np.argmax(m))], max(uppers), stats=Stats())
    for (box, hs), (X, _) in zip(pairs, attacked, strict=True):
        if status in (Status.SAT, Status.TIMEOUT) or deadline.expired():  # the root bound only
            if status is not Status.SAT and deadline.expired():
                status = Status.TIMEOUT  # final: its reason is written below
            uppers.append(_root_upper(net, box, hs, deadline))
            continue
        pair = _PairSearch(net, box, hs, options, deadline, config, tally, deployed).run(X)
        if pair.status == "unsat" and proofs is not None:
            ri, pi = where[len(uppers)]  # (region, polytope): not ``r``, the rounding bound
            if pair.leaves is None:
                proofs = None
            else:
                proofs = [*proofs, _pair_proof(box, pair.leaves, ri, pi, pair.rows or [], net.hidden_sizes)]
        if pair.best_x is not None and pair.best_margin > best_m:
            best_x, best_m = pair.best_x, pair.best_margin
        uppers.append(pair.upper if pair.upper is not None else _root_upper(net, box, hs, deadline))
        if deployed is not None:  # a proved bound on the pair's deployed margin
            on_runtime.append(pair.deployed if pair.deployed is not None else uppers[-1] + r)
        if pair.status == "sat":
            status = Status.SAT
        elif pair.status == "timeout":
            status = Status.TIMEOUT
        elif pair.status == "undecided" and status is Status.UNSAT:
            status, reason = Status.UNKNOWN, "near-zero margin within the tolerance"
    margin_upper = max(uppers)
    stats = Stats(
        boxes=tally.domains, bound_evals=tally.batches, solver_calls=tally.lps + tally.fallbacks,
        nodes=tally.splits, extra={
            "lp_leaves": tally.lps, "milp_fallbacks": tally.fallbacks,
            "intermediate_rows": tally.intermediate_rows, "deployed_closed": tally.deployed_closed,
        },
    )  # fmt: skip
    proved = max(on_runtime) < -deployed.tolerance if deployed is not None and on_runtime else None
    if status is Status.UNSAT and not (proved if proved is not None else margin_upper < -options.tolerance):
        status, reason = Status.UNKNOWN, "no proved bound below the tolerance"
    if status is Status.TIMEOUT:  # what was done: the domains bounded, the best bound left
        reached = [u for u in uppers if np.isfinite(u)]  # a pair not reached in time has no bound
        scope = f"on the {len(reached)} of {len(uppers)} polytopes reached"
        scope = scope if len(reached) < len(uppers) else ""
        reason = timeout_reason(tally.domains, "domain", max(reached, default=None), scope)
    proof = proofs if status is Status.UNSAT else None
    added = None  # what the deployed arithmetic adds to margin_upper (every pair reached, else the box's)
    if deployed is not None:
        full = status is Status.UNSAT and len(on_runtime) == len(uppers)
        added = max(0.0, max(on_runtime) - margin_upper) if full else r
    result = EngineResult(status, best_x, margin_upper, reason=reason, stats=stats, proof=proof)
    result.rounding = added
    return result
