"""Exact engine: big-M mixed-integer encoding of the ReLU network, solved with HiGHS.

For each output polytope ``{y : A y <= b}`` of the property we solve

    max t  s.t.  t <= b_k - A_k f(x) for all k,  x in box,

with each unstable ReLU ``h = max(z, 0)``, ``l < 0 < u``, encoded by the standard big-M constraints
``h >= z, h >= 0, h <= z - l (1 - d), h <= u d, d in {0,1}`` (Tjeng, Xiao, Tedrake, "Evaluating
robustness of neural networks with mixed integer programming", ICLR 2019), stable ReLUs replaced by
``h = z`` or ``h = 0``. ``M`` comes from ``colonverify.bounds`` on the property-folded network. The
optimum ``t*`` is the property margin: the answer is UNSAT when HiGHS's dual bound is below
``-tolerance`` for every polytope, and SAT candidates are the maximisers (replayed by the caller).
"""

from __future__ import annotations

import numpy as np

from colonverify.bounds import bounds
from colonverify.network import Network
from colonverify.spec.property import Box, HalfSpaces, Property
from colonverify.verify.common import Deadline, VerifyOptions, relu_masks
from colonverify.verify.engine import EngineResult
from colonverify.verify.verdict import Stats, Status


def _highs():
    try:
        import highspy
    except ImportError:  # pragma: no cover - declared dependency
        from colonverify.errors import SolverUnavailable

        raise SolverUnavailable("the milp engine needs HiGHS: pip install highspy") from None
    return highspy


def _new_solver(highspy, time_limit: float, seed: int):
    import os

    # HiGHS prints a banner on construction; keep stdout clean for --json output.
    saved = os.dup(1)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
        h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    h.setOptionValue("output_flag", False)
    h.setOptionValue("log_to_console", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", int(seed) % (2**31 - 1))
    h.setOptionValue("time_limit", max(float(time_limit), 1e-3))
    h.setOptionValue("mip_feasibility_tolerance", 1e-9)
    h.setOptionValue("primal_feasibility_tolerance", 1e-9)
    h.setOptionValue("dual_feasibility_tolerance", 1e-9)
    h.setOptionValue("mip_rel_gap", 1e-6)
    h.setOptionValue("mip_abs_gap", 1e-9)
    return h


def solve_polytope(
    net: Network, box: Box, hs: HalfSpaces, deadline: Deadline, seed: int = 0
) -> tuple[str, np.ndarray | None, float, float, int]:
    """Maximise the margin over one (box, polytope) pair.

    Returns ``(state, x, primal, dual, nodes)``: ``state`` is ``"optimal"`` or ``"timeout"``; ``x`` the best
    input found (or None), ``primal`` its margin (``-inf`` if none), ``dual`` HiGHS's upper bound on the margin.
    """
    highspy = _highs()
    folded = net.then(-hs.A, hs.b)  # outputs are the slacks b_k - A_k y
    lb = bounds(folded, box)
    s_lo, s_hi = lb.output
    t_upper = float(np.min(s_hi))
    n0 = net.input_dim
    col_lo: list[float] = list(box.lo)
    col_hi: list[float] = list(box.hi)
    integer: list[int] = []
    rows: list[tuple[dict[int, float], float, float]] = []  # (coefficients, row lower, row upper)
    inf = highspy.kHighsInf
    prev = list(range(n0))  # column indices of the previous layer's values
    masks = relu_masks(lb)
    for layer, (z_lo, z_hi), (active, inactive, _unstable) in zip(folded.layers[:-1], lb.hidden, masks):
        cur = []
        for j in range(layer.out_dim):
            l, u = float(z_lo[j]), float(z_hi[j])
            z = len(col_lo)
            col_lo.append(l)
            col_hi.append(u)
            coeffs = {z: 1.0}
            for i, w in zip(prev, layer.W[j]):
                if w != 0.0:
                    coeffs[i] = coeffs.get(i, 0.0) - float(w)
            rows.append((coeffs, float(layer.b[j]), float(layer.b[j])))  # z - W h_prev = b
            if inactive[j]:
                h = len(col_lo)
                col_lo.append(0.0)
                col_hi.append(0.0)
            elif active[j]:
                h = z  # h = z: reuse the column
            else:
                h = len(col_lo)
                col_lo.append(0.0)
                col_hi.append(u)
                d = len(col_lo)
                col_lo.append(0.0)
                col_hi.append(1.0)
                integer.append(d)
                rows.append(({h: 1.0, z: -1.0}, 0.0, inf))  # h >= z
                rows.append(({h: 1.0, z: -1.0, d: -l}, -inf, -l))  # h <= z - l (1 - d)
                rows.append(({h: 1.0, d: -u}, -inf, 0.0))  # h <= u d
            cur.append(h)
        prev = cur
    last = folded.layers[-1]
    t = len(col_lo)
    col_lo.append(-inf)
    col_hi.append(t_upper)
    for k in range(last.out_dim):
        coeffs = {t: 1.0}
        for i, w in zip(prev, last.W[k]):
            if w != 0.0:
                coeffs[i] = coeffs.get(i, 0.0) - float(w)
        rows.append((coeffs, -inf, float(last.b[k])))  # t - W h <= b   (t <= slack_k)

    lp = highspy.HighsLp()
    n_col = len(col_lo)
    lp.num_col_ = n_col
    lp.num_row_ = len(rows)
    cost = np.zeros(n_col)
    cost[t] = 1.0
    lp.col_cost_ = cost
    lp.col_lower_ = np.array(col_lo)
    lp.col_upper_ = np.array(col_hi)
    lp.row_lower_ = np.array([r[1] for r in rows])
    lp.row_upper_ = np.array([r[2] for r in rows])
    lp.sense_ = highspy.ObjSense.kMaximize
    starts, index, value = [0], [], []
    for coeffs, _, _ in rows:
        for c, v in coeffs.items():
            index.append(c)
            value.append(v)
        starts.append(len(index))
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(starts, dtype=np.int32)
    lp.a_matrix_.index_ = np.array(index, dtype=np.int32)
    lp.a_matrix_.value_ = np.array(value)
    lp.a_matrix_.num_col_ = n_col
    lp.a_matrix_.num_row_ = len(rows)
    if integer:
        integrality = [highspy.HighsVarType.kContinuous] * n_col
        for d in integer:
            integrality[d] = highspy.HighsVarType.kInteger
        lp.integrality_ = integrality
    h = _new_solver(highspy, deadline.left(), seed)
    h.passModel(lp)
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    has_solution = info.primal_solution_status == highspy.kSolutionStatusFeasible
    x = np.array(h.getSolution().col_value[:n0]) if has_solution else None
    primal = float(info.objective_function_value) if has_solution else -np.inf
    if integer:
        dual = float(info.mip_dual_bound)
        nodes = int(info.mip_node_count)
    else:  # pure LP: the optimum is exact up to LP tolerances
        dual = primal if status == highspy.HighsModelStatus.kOptimal else t_upper
        nodes = 0
    if not np.isfinite(dual):
        dual = t_upper
    dual = min(dual, t_upper)
    state = "optimal" if status == highspy.HighsModelStatus.kOptimal else "timeout"
    if status not in (highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kTimeLimit):
        state = f"error: {h.modelStatusToString(status)}"
    return state, x, primal, dual, nodes


def verify_milp(net: Network, prop: Property, options: VerifyOptions, deadline: Deadline) -> EngineResult:
    """Decide ``prop`` exactly by one MILP per (region, output polytope)."""
    best_primal, best_x = -np.inf, None
    worst_dual = -np.inf
    nodes = calls = 0
    undecided = ""
    for region in prop.regions:
        for hs in region.unsafe:
            if hs.n_constraints == 0:  # every output is unsafe: any input violates
                return EngineResult(Status.SAT, region.box.center, np.inf, stats=Stats(solver_calls=calls))
            if deadline.expired():
                return EngineResult(Status.TIMEOUT, reason="time limit reached", stats=Stats(solver_calls=calls, nodes=nodes))
            state, x, primal, dual, n = solve_polytope(net, region.box, hs, deadline, options.seed)
            calls += 1
            nodes += n
            worst_dual = max(worst_dual, dual)
            if x is not None and primal > best_primal:
                best_primal, best_x = primal, x
            if x is not None and primal >= 0:
                return EngineResult(Status.SAT, x, primal, stats=Stats(solver_calls=calls, nodes=nodes))
            if state.startswith("error"):
                undecided = f"HiGHS {state}"
            elif state == "timeout" and dual >= -options.tolerance:
                return EngineResult(
                    Status.TIMEOUT, margin=None, reason="time limit reached", stats=Stats(solver_calls=calls, nodes=nodes)
                )
    stats = Stats(solver_calls=calls, nodes=nodes, extra={"margin_upper_bound": worst_dual})
    if undecided:
        return EngineResult(Status.UNKNOWN, margin=best_primal, reason=undecided, stats=stats)
    if worst_dual < -options.tolerance:
        return EngineResult(Status.UNSAT, margin=best_primal if best_x is not None else worst_dual, stats=stats)
    return EngineResult(
        Status.UNKNOWN,
        best_x,
        best_primal,
        reason=f"near-zero margin: best {best_primal:.3g}, bound {worst_dual:.3g} within tolerance {options.tolerance:g}",
        stats=stats,
    )
