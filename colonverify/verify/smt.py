"""Exact engine: the ReLU network and property as a z3 formula over the reals (weights as exact rationals).

Stable ReLUs and bounds come from ``colonverify.verify.tighten`` (sound: from LP multipliers). First ask
for a margin ``>= +tolerance``, then ``>= -tolerance``: "unsat" proves the property; a point in between is
a candidate only if its float64 margin is ``>= 0``, else UNKNOWN.
"""

from __future__ import annotations

import threading
from fractions import Fraction

import numpy as np

from colonverify.bounds import LayerBounds
from colonverify.errors import SolverUnavailable
from colonverify.network import Network
from colonverify.properties.property import Box, HalfSpaces, Property
from colonverify.verify.common import Deadline, VerifyOptions, relu_masks
from colonverify.verify.engine_result import EngineResult
from colonverify.verify.tighten import tightened_bounds
from colonverify.verify.verdict import Stats, Status


def _z3():
    try:
        import z3
    except ImportError:  # pragma: no cover - declared dependency
        raise SolverUnavailable("the smt engine needs z3: pip install z3-solver") from None
    return z3


def _q(z3, v: float):
    f = Fraction(float(v))
    return z3.RealVal(f"{f.numerator}/{f.denominator}")


def _encode(z3, net: Network, box: Box, hs: HalfSpaces, lb: LayerBounds):
    """Solver with the network over ``box``; ``lb`` bounds ``net.then(-hs.A, hs.b)``.

    Returns (solver, input vars, slack expressions).
    """
    folded = net.then(-hs.A, hs.b)
    s = z3.SolverFor("QF_LRA")
    xs = [z3.Real(f"x{i}") for i in range(net.input_dim)]
    for xv, lo, hi in zip(xs, box.lo, box.hi):
        s.add(xv >= _q(z3, lo), xv <= _q(z3, hi))
    prev = xs
    for li, (layer, (z_lo, z_hi), (active, inactive, _)) in enumerate(
        zip(folded.layers[:-1], lb.hidden, relu_masks(lb))
    ):
        cur = []
        for j in range(layer.out_dim):
            if inactive[j]:
                cur.append(z3.RealVal(0))
                continue
            z = z3.Real(f"z{li}_{j}")
            terms = [_q(z3, w) * p for w, p in zip(layer.W[j], prev) if w != 0.0]
            s.add(z == z3.Sum(terms) + _q(z3, layer.b[j]) if terms else z == _q(z3, layer.b[j]))
            if active[j]:
                cur.append(z)
                continue
            lo_j, hi_j = _q(z3, z_lo[j]), _q(z3, z_hi[j])
            s.add(z >= lo_j, z <= hi_j)
            h = z3.Real(f"h{li}_{j}")
            active_phase = z3.Bool(f"a{li}_{j}")
            s.add(
                z3.Implies(active_phase, z3.And(z >= 0, h == z)),
                z3.Implies(z3.Not(active_phase), z3.And(z <= 0, h == 0)),
            )
            # the triangle relaxation, redundant but it lets the LRA core prune without case splits
            s.add(h >= 0, h >= z, h * (hi_j - lo_j) <= hi_j * (z - lo_j))
            cur.append(h)
        prev = cur
    last = folded.layers[-1]
    slacks = []
    for k in range(last.out_dim):
        terms = [_q(z3, w) * p for w, p in zip(last.W[k], prev) if w != 0.0]
        slacks.append((z3.Sum(terms) if terms else z3.RealVal(0)) + _q(z3, last.b[k]))
    return s, xs, slacks


def _value(z3, model, var) -> float:
    v = model.eval(var, model_completion=True)
    if z3.is_rational_value(v):
        return float(Fraction(v.numerator_as_long(), v.denominator_as_long()))
    return float(v.approx(20).as_fraction())


def _check(z3, solver, deadline: Deadline):
    """``solver.check()`` within the deadline; z3's own timeout is not always honoured, so a timer
    interrupts the context as a backstop."""
    ms = int(deadline.left() * 1000)
    if ms <= 0:
        return None
    solver.set("timeout", ms)
    timer = threading.Timer(ms / 1000 + 0.5, solver.ctx.interrupt)
    timer.daemon = True
    timer.start()
    try:
        return solver.check()
    finally:
        timer.cancel()


def verify_smt(net: Network, prop: Property, options: VerifyOptions, deadline: Deadline) -> EngineResult:
    """Decide ``prop`` exactly with z3, one query (or two) per (region, output polytope).

    ``margin_upper`` comes from the refuted queries: ``-tolerance`` where no point reaches
    ``-tolerance``, ``+tolerance`` where none reaches ``+tolerance``; ``best_x`` is the model point with
    the largest float64 margin.
    """
    z3 = _z3()
    calls = 0
    near_zero = False
    tol = _q(z3, options.tolerance)
    best_x, best_margin = None, -np.inf
    upper = -np.inf
    for region in prop.regions:
        for hs in region.unsafe:
            if hs.n_constraints == 0:
                return EngineResult(Status.SAT, region.box.center, np.inf, stats=Stats(solver_calls=calls))
            # Query 1 asks for a violation deeper than the tolerance (robust to float replay); query 2 for
            # any point within the tolerance. Fresh solvers rather than push/pop: z3's push switches to a
            # much slower incremental mode.
            lb = tightened_bounds(net.then(-hs.A, hs.b), region.box, deadline)
            point, refuted = None, None
            for threshold, bound in ((tol, options.tolerance), (-tol, -options.tolerance)):
                solver, xs, slacks = _encode(z3, net, region.box, hs, lb)
                solver.add(*[sl >= threshold for sl in slacks])
                answer = _check(z3, solver, deadline)
                calls += 1
                if answer is None or answer == z3.unknown:
                    return _undecided(z3, solver, deadline, calls, best_x)
                if answer == z3.sat:
                    point = np.array([_value(z3, solver.model(), v) for v in xs])
                    break
                refuted = bound  # no point has margin >= threshold
            upper = max(upper, np.inf if refuted is None else refuted)
            if point is None:
                continue  # safe by more than the tolerance
            margin = float(np.min(hs.slack(net.forward(point))))
            if margin > best_margin:
                best_x, best_margin = point, margin
            if margin >= 0:
                return EngineResult(Status.SAT, point, None, stats=Stats(solver_calls=calls))
            near_zero = True
    if near_zero:
        why = f"near-zero margin: a point within tolerance {options.tolerance:g} exists, none violates"
        return EngineResult(Status.UNKNOWN, best_x, upper, reason=why, stats=Stats(solver_calls=calls))
    return EngineResult(Status.UNSAT, best_x, upper, stats=Stats(solver_calls=calls))


def _undecided(z3, solver, deadline: Deadline, calls: int, best_x: np.ndarray | None) -> EngineResult:
    if deadline.expired():
        return EngineResult(Status.TIMEOUT, best_x, None, "time limit reached", Stats(solver_calls=calls))
    return EngineResult(
        Status.UNKNOWN, best_x, reason=f"z3: {solver.reason_unknown()}", stats=Stats(solver_calls=calls)
    )
