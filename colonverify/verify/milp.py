"""Exact engine: ``max t  s.t.  t <= b_k - A_k f(x), x in box`` per polytope as a big-M MILP, by HiGHS.

Encoding in ``colonverify.verify.encoding`` (Tjeng et al., ICLR 2019), ``M`` from LP-tightened bounds.
UNSAT when every dual bound is below ``-tolerance``; the maximisers are SAT candidates. A model HiGHS
cannot resolve (``Compiled.numerics``) is an ``error: ill-conditioned`` state, never "infeasible".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from colonverify.bounds import LayerBounds
from colonverify.bounds.interval import affine_interval
from colonverify.network import Network
from colonverify.properties.property import Box, HalfSpaces, Property
from colonverify.verify.attack import sample_and_climb
from colonverify.verify.common import Deadline, VerifyOptions
from colonverify.verify.encoding import (
    INF,
    Compiled,
    LinearModel,
    encode_hidden,
    highs,
    new_solver,
    start_values,
)
from colonverify.verify.engine_result import EngineResult
from colonverify.verify.tighten import tightened_bounds
from colonverify.verify.verdict import Stats, Status


def solve_polytope(
    net: Network,
    box: Box,
    hs: HalfSpaces,
    deadline: Deadline,
    seed: int = 0,
    lb: LayerBounds | None = None,
    decide: tuple[float, float] | None = None,
    starts: np.ndarray | None = None,
) -> tuple[str, np.ndarray | None, float, float, int]:
    """Maximise the margin over one (box, polytope) pair.

    ``lb``: bounds of ``net.then(-hs.A, hs.b)`` over ``box`` (computed when not given). With
    ``decide=(unsafe_at, safe_below)`` it stops once a margin ``>= unsafe_at`` is found or the bound drops
    below ``safe_below``. ``starts`` (K, n_in): candidates, the best one a MIP start. Returns ``(state, x,
    primal, dual, nodes)``: ``state`` ``"optimal"``, ``"decided"``, ``"timeout"`` or ``"error: ..."``, ``x``
    the best input (or None), ``primal`` its margin (``-inf`` if none), ``dual`` the bound on the margin.
    """
    hp = highs()
    folded = net.then(-hs.A, hs.b)  # outputs are the slacks b_k - A_k y
    if lb is None:
        lb = tightened_bounds(folded, box, deadline)
    t_lower, t_upper = _margin_range(folded, box, lb)
    last = folded.layers[-1]
    model = LinearModel()
    last_hidden = encode_hidden(model, folded.layers[:-1], box, lb, exact=True)
    t = model.add_col(t_lower, t_upper)
    for k in range(last.out_dim):
        model.add_row(model.affine_row(t, last.W[k], last_hidden), -INF, float(last.b[k]))  # t <= slack_k
    compiled = model.compile({t: 1.0}, maximize=True)
    unit = compiled.obj_scale  # HiGHS's objective values times this are margins
    h = new_solver(deadline.left(), seed)
    h.passModel(compiled.lp)
    if starts is not None and len(starts) and model.integer:
        _mip_start(h, model, compiled, folded, t, starts)
    decided: list[bool] = []  # set by the callback: an interrupt that is ours, not a signal's
    if decide is not None and model.integer:
        _stop_when_decided(h, compiled, decide, decided)
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    has_solution = info.primal_solution_status == hp.kSolutionStatusFeasible
    x = compiled.from_solver(h.getSolution().col_value)[: net.input_dim] if has_solution else None
    primal = float(info.objective_function_value) * unit if has_solution else -np.inf
    if model.integer:
        dual = float(info.mip_dual_bound) * unit
        nodes = int(info.mip_node_count)
    else:  # no unstable ReLU: a plain LP, exact up to LP tolerances
        dual = primal if status == hp.HighsModelStatus.kOptimal else t_upper
        nodes = 0
    if not np.isfinite(dual):
        dual = t_upper
    dual = min(dual, t_upper)
    if compiled.numerics:  # neither its "infeasible" nor its dual bound is an answer; a candidate still is
        return f"error: ill-conditioned: {compiled.numerics}", x, primal, t_upper, nodes
    return _state(h, status, bool(decided)), x, primal, dual, nodes


def _margin_range(folded: Network, box: Box, lb: LayerBounds) -> tuple[float, float]:
    """The bounds of the margin column ``t``: the smallest slack's upper bound above, and below a floor
    under every slack's lower bound (``-INF`` when there is none)."""
    t_upper = float(np.min(lb.output[1]))
    # a floor on t below every slack's lower bound changes no input's margin and gives t a scale
    # (``compile``: an unbounded t's coefficient would be lost among slacks of 1e12)
    last = folded.layers[-1]
    if lb.hidden:
        z_lo, z_hi = lb.hidden[-1]
        floor, _ = affine_interval(last.W, last.b, np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0))
    else:
        floor, _ = affine_interval(last.W, last.b, box.lo, box.hi)
    t_lower = float(np.min(np.maximum(floor, lb.output[0])))
    t_lower = t_lower - abs(t_lower) - 1.0 if np.isfinite(t_lower) and t_lower <= t_upper else -INF
    return t_lower, t_upper


def _mip_start(
    h: Any, model: LinearModel, compiled: Compiled, folded: Network, t: int, starts: np.ndarray
) -> None:
    """Seed HiGHS with the candidate of ``starts`` with the largest margin (``t`` its margin column)."""
    hp = highs()
    x0 = starts[int(np.argmax(np.min(folded.forward(starts), axis=1)))]
    values = start_values(model, folded.layers[:-1], x0)
    values[t] = float(np.min(folded.forward(x0)))
    sol = hp.HighsSolution()
    sol.col_value = compiled.to_solver(values).tolist()
    sol.value_valid = True
    h.setSolution(sol)


def _stop_when_decided(h: Any, compiled: Compiled, decide: tuple[float, float], decided: list[bool]) -> None:
    """Interrupt the MIP once a candidate reaches ``unsafe_at`` or the dual bound drops below
    ``safe_below`` (``decide``), appending to ``decided`` so the interrupt reads as ours."""
    unit = compiled.obj_scale
    unsafe_at, safe_below = decide
    if compiled.numerics:
        safe_below = -INF  # its dual bound means nothing: stop only on a candidate

    def stop_when_decided(event) -> None:
        out = event.data_out
        if out.mip_primal_bound * unit >= unsafe_at or out.mip_dual_bound * unit < safe_below:
            decided.append(True)
            event.data_in.user_interrupt = True

    h.cbMipInterrupt.subscribe(stop_when_decided)


def _state(h: Any, status: Any, decided: bool) -> str:
    """HiGHS's model status as ``solve_polytope``'s state (``decided``: the interrupt was ours)."""
    hp = highs()
    if status == hp.HighsModelStatus.kOptimal:
        return "optimal"
    if status == hp.HighsModelStatus.kInterrupt and decided:
        return "decided"
    if status == hp.HighsModelStatus.kTimeLimit:
        return "timeout"
    return f"error: {h.modelStatusToString(status)}"


def _start_points(net: Network, box: Box, hs: HalfSpaces, rng: np.random.Generator) -> np.ndarray:
    """Candidate MIP starts: the box centre, random inputs, and a short gradient ascent from the best."""
    groups = (tuple(range(hs.n_constraints)),)
    X, _ = sample_and_climb(net.then(-hs.A, hs.b), groups, box.lo, box.hi, rng, 256, 16, 20)
    return X


def verify_milp(net: Network, prop: Property, options: VerifyOptions, deadline: Deadline) -> EngineResult:
    """Decide ``prop`` exactly by one MILP per (region, output polytope).

    ``margin_upper``: the largest dual bound over the polytopes (``None`` if one was skipped or failed).
    With ``options.exact_margin`` every MILP is solved to optimality (up to ``mip_rel_gap``).
    """
    best_primal, best_x = -np.inf, None
    worst_dual = -np.inf
    nodes = calls = 0
    problem = ""
    complete = True  # every polytope got a valid dual bound
    rng = np.random.default_rng(options.seed)  # for the MIP starts
    for region in prop.regions:
        for hs in region.unsafe:
            if hs.n_constraints == 0:  # every output is unsafe: any input violates
                return EngineResult(Status.SAT, region.box.center, np.inf, stats=Stats(solver_calls=calls))
            if deadline.expired():
                problem = problem or "timeout"
                complete = False
                break
            if best_primal >= options.tolerance and not options.exact_margin:
                complete = False
                break  # already violated: the remaining polytopes cannot change the answer
            decide = None if options.exact_margin else (options.tolerance, -options.tolerance)
            starts = _start_points(net, region.box, hs, rng)
            state, x, primal, dual, n = solve_polytope(
                net, region.box, hs, deadline, options.seed, decide=decide, starts=starts
            )
            calls += 1
            nodes += n
            worst_dual = max(worst_dual, dual)
            if x is not None and primal > best_primal:
                best_primal, best_x = primal, x
            if state.startswith("error"):
                problem = f"HiGHS {state}"
                complete = False
            elif state == "timeout":
                problem = problem or "timeout"
    stats = Stats(solver_calls=calls, nodes=nodes)
    upper = worst_dual if complete else None
    if best_x is not None and best_primal >= 0:
        return EngineResult(Status.SAT, best_x, upper, stats=stats)
    if upper is not None and upper < -options.tolerance:
        return EngineResult(Status.UNSAT, best_x, upper, stats=stats)
    if problem == "timeout":
        return EngineResult(Status.TIMEOUT, best_x, upper, reason="time limit reached", stats=stats)
    if problem:
        return EngineResult(Status.UNKNOWN, best_x, upper, reason=problem, stats=stats)
    near = f"best {best_primal:.3g}, bound {worst_dual:.3g} within tolerance {options.tolerance:g}"
    return EngineResult(Status.UNKNOWN, best_x, upper, reason=f"near-zero margin: {near}", stats=stats)
