"""``verify(model, property)``: run an engine, replay its counterexample, return a typed Verdict.

Engines live in a plain registry (name -> function); each takes the one ``Network`` and ``Property``
representation and returns an ``EngineResult``. This facade is the only place that turns a candidate
into SAT, and only after replaying it on the original model file (``colonverify.verify.common.confirm``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from colonverify.errors import UsageError
from colonverify.loaders import LoadedModel
from colonverify.network import Network
from colonverify.spec import check_fits
from colonverify.spec.property import Property
from colonverify.verify.common import Deadline, VerifyOptions, confirm
from colonverify.verify.engine import EngineResult
from colonverify.verify.verdict import Counterexample, Method, Stats, Status, Verdict

__all__ = ["ENGINES", "Counterexample", "Method", "Status", "Verdict", "VerifyOptions", "verify"]

EngineFn = Callable[[Network, Property, VerifyOptions, Deadline], EngineResult]

ENGINES: dict[str, str] = {
    "split": "colonverify.verify.split:verify_split",
    "milp": "colonverify.verify.milp:verify_milp",
    "smt": "colonverify.verify.smt:verify_smt",
}


def engine(name: str) -> EngineFn:
    """The engine function registered under ``name``."""
    if name not in ENGINES:
        raise UsageError(f"unknown method {name!r} (choose from auto, {', '.join(ENGINES)})")
    module, _, fn = ENGINES[name].partition(":")
    return getattr(importlib.import_module(module), fn)


def _finish(
    result: EngineResult, method: str, prop: Property, net: Network, replay, deadline: Deadline
) -> Verdict:
    if result.status is Status.SAT:
        cex, why = (
            (None, "engine gave no counterexample")
            if result.candidate is None
            else confirm(prop, net, result.candidate, replay)
        )
        if cex is None:
            status, reason, margin = Status.UNKNOWN, f"unconfirmed: {why}", result.margin
        else:
            status, reason, margin = Status.SAT, "", cex.margin
    else:
        cex, status, reason, margin = None, result.status, result.reason, result.margin
    return Verdict(
        status,
        method,
        deadline.elapsed(),
        counterexample=cex,
        margin=margin,
        reason=reason,
        stats=result.stats,
        violation=result.violation,
    )


def verify(model: LoadedModel | Network, prop: Property, options: VerifyOptions | None = None) -> Verdict:
    """Decide whether ``model`` violates ``prop``.

    ``model`` is a LoadedModel (counterexamples replayed with onnxruntime/torch on its file) or a bare
    Network (replayed on the Network itself). ``options.method`` is ``auto``, ``split``, ``milp`` or ``smt``.
    """
    options = options or VerifyOptions()
    net = model.network if isinstance(model, LoadedModel) else model
    replay = model.runtime if isinstance(model, LoadedModel) else None
    check_fits(prop, net.input_dim, net.output_dim)
    deadline = Deadline(options.timeout)
    method = Method(options.method).value if options.method in {m.value for m in Method} else options.method
    if method != Method.AUTO.value:
        return _finish(engine(method)(net, prop, options, deadline), method, prop, net, replay, deadline)
    budget = options.split_budget if options.split_budget is not None else options.timeout / 2
    first = engine("split")(net, prop, options, Deadline(min(budget, options.timeout)))
    verdict = _finish(first, "split", prop, net, replay, deadline)
    if verdict.status in (Status.SAT, Status.UNSAT) or deadline.expired():
        return verdict
    exact = engine("milp")(net, prop, options, deadline)
    stats = Stats(
        boxes=first.stats.boxes + exact.stats.boxes,
        bound_evals=first.stats.bound_evals + exact.stats.bound_evals,
        solver_calls=first.stats.solver_calls + exact.stats.solver_calls,
        nodes=first.stats.nodes + exact.stats.nodes,
        extra={**first.stats.extra, **exact.stats.extra},
    )
    exact.stats = stats
    exact.violation = exact.violation or first.violation
    return _finish(exact, "milp", prop, net, replay, deadline)
