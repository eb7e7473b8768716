"""``verify(model, property)``: run an engine, replay its best point, return a typed Verdict.

The one place that applies the soundness rules of ``colonverify.verify.common``: engines get a tolerance
widened by the rounding bound, every best point is replayed on the original model (a violation there is
SAT), and UNSAT needs a proved margin beyond the widened tolerance and a certificate the checker accepts.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from colonverify.bounds import symbolic_bounds
from colonverify.engines import AUTO, ENGINES
from colonverify.loaders import LoadedModel, load_model
from colonverify.loaders.selfcheck import check_on_property
from colonverify.network import Network
from colonverify.proof import Certificate, CheckReport, check, make_certificate
from colonverify.properties import check_fits, load_property
from colonverify.properties.property import Property
from colonverify.rounding import RoundingModel
from colonverify.verify.common import Deadline, VerifyOptions, engine_options, margin_rounding, replay_point
from colonverify.verify.dispatch import engine
from colonverify.verify.engine_result import EngineResult
from colonverify.verify.isolate import run_isolated
from colonverify.verify.verdict import Counterexample, Method, Stats, Status, Verdict

__all__ = ["ENGINES", "Counterexample", "Method", "Status", "Verdict", "VerifyOptions", "verify"]


def _checked(
    result: EngineResult, method: str, prop: Property, net: Network, deployed: RoundingModel,
    model_sha256: str,
) -> tuple[Status, str, Certificate | None, CheckReport | None]:  # fmt: skip
    """UNSAT only once the independent checker accepted the engine's certificate; else UNKNOWN, why."""
    if result.proof is None:
        if method == "split":
            why = "split proved part of it with the exact MILP, whose infeasibility is not a checked proof"
        else:
            why = f"{method} found no violation, but its answer is not a checked proof"
        return Status.UNKNOWN, f"not proved: {why}", None, None
    cert = make_certificate(net, deployed, prop, result.proof, method, model_sha256)
    report = check(net, deployed, prop, cert)
    if not report.accepted:
        why = f"not proved: the checker rejected the certificate ({report.reason})"
        return Status.UNKNOWN, why, cert, report
    return Status.UNSAT, "", cert, report


def _from_path(value: object, types: tuple[type, ...], load: Callable, what: str) -> Any:
    """``value`` as verify takes it: a path is loaded; anything else not of ``types`` is a TypeError."""
    if isinstance(value, types):
        return value
    if isinstance(value, str | os.PathLike):
        return load(value)
    raise TypeError(f"verify() takes {what}, got {type(value).__name__}")


SPLIT_MAX_INPUTS = 24
"""``auto`` tries input splitting first only up to this many non-degenerate inputs ..."""
SPLIT_MIN_UNSTABLE_PER_INPUT = 3
"""... and only when the root box leaves at least this many unstable ReLUs per such input."""


SPLIT_MILP_SHARE = 0.2
"""``auto`` after ``split``: the share of the timeout kept for the exact MILP (benchmarks/README.md)."""


def first_engine(net: Network, prop: Property) -> str:
    """The engine ``auto`` runs first: input splitting for few inputs with many unstable ReLUs at the root,
    else ReLU splitting (measured in ``benchmarks/relu_split_bench.py``)."""
    box = prop.regions[0].box
    n_inputs = int(np.sum(box.hi > box.lo))
    if n_inputs > SPLIT_MAX_INPUTS:
        return "relu-split"
    unstable = symbolic_bounds(net, box.lo, box.hi).n_unstable()
    return "split" if unstable >= SPLIT_MIN_UNSTABLE_PER_INPUT * max(n_inputs, 1) else "relu-split"


def verify(
    model: LoadedModel | Network | str | os.PathLike[str],
    prop: Property | str | os.PathLike[str],
    options: VerifyOptions | None = None,
) -> Verdict:
    """Decide whether ``model`` violates ``prop``.

    ``model`` is a LoadedModel (points replayed with onnxruntime/torch on its file, rounding of its
    deployed arithmetic), a bare Network (replayed on the Network itself in float64), or a model file's
    path (read with ``load_model``). ``prop`` is a Property or a property file's path (``load_property``).
    ``options.method`` is one of ``colonverify.engines.METHODS``.

    Raises:
        TypeError: ``model`` or ``prop`` is none of these.
        ModelLoadError: the LoadedModel's translation and its runtime disagree on ``prop``'s boxes
            (``loaders.selfcheck.check_on_property``): nothing about that file could be trusted there.
    """
    what = "a model file path, a LoadedModel (colonverify.load_model) or a Network"
    model = _from_path(model, (LoadedModel, Network), load_model, what)
    prop = _from_path(prop, (Property,), load_property, "a property file path or a Property")
    options = options or VerifyOptions()
    query = _Query(model, prop, options)  # the deadline starts here
    if isinstance(model, LoadedModel) and model.rounding is not None:
        check_on_property(model, prop, options.seed)  # the translation, checked where this property looks
    method = Method(options.method).value if options.method in {m.value for m in Method} else options.method
    if method != AUTO:
        return query.finish([query.run(method, query.deadline)], method)
    return query.auto()


class _Query:
    """One ``verify`` call: the model's Network, replay and deployed rounding, the property, the options
    and the deadline. Runs the engines and turns their results into a Verdict (``_finish``)."""

    def __init__(self, model: LoadedModel | Network, prop: Property, options: VerifyOptions) -> None:
        self.prop, self.options = prop, options
        self.net = net = model.network if isinstance(model, LoadedModel) else model
        self.replay = model.runtime if isinstance(model, LoadedModel) else None
        self.sha = model.sha256() if isinstance(model, LoadedModel) else ""
        deployed = model.rounding if isinstance(model, LoadedModel) else None
        self.deployed = deployed or RoundingModel.plain(net, "float64")
        path = model.path if isinstance(model, LoadedModel) else None
        check_fits(prop, net.input_dim, net.output_dim, path)
        self.deadline = Deadline(options.timeout)
        self._rounding: float | None = None

    def rounding(self) -> float:
        # over each whole region box: needed by the exact engines (their widened tolerance) and by verdicts
        # whose engine did not bound rounding per box itself (an input-splitting proof does, so most
        # queries of a pool never pay for it); computed once
        if self._rounding is None:
            self._rounding = margin_rounding(self.net, self.prop, self.deployed)
        return self._rounding

    def run(self, name: str, budget: Deadline) -> EngineResult:
        """Engine ``name`` within ``budget``; an exact one in a child process killed just after it."""
        if name == "split":  # bounds rounding per box itself (it shrinks with the boxes): the plain tolerance
            split: Callable[..., EngineResult] = engine("split")  # it also takes the deployed arithmetic
            return split(self.net, self.prop, self.options, budget, rounding=self.deployed)
        if name == "relu-split":  # widens its tolerance itself; may prove its root in the deployed arithmetic
            relu_split: Callable[..., EngineResult] = engine("relu-split")
            r, deployed = self.rounding(), self.deployed
            return relu_split(self.net, self.prop, self.options, budget, rounding=deployed, rounding_bound=r)
        options = engine_options(self.options, self.rounding())
        if not ENGINES[name].exact:
            return engine(name)(self.net, self.prop, options, budget)
        return run_isolated(name, self.net, self.prop, options, budget)

    def _finish(self, results: list[EngineResult], method: str) -> Verdict:
        """Apply the soundness rules to the engine results of one property (the last one decides)."""
        prop, net, options = self.prop, self.net, self.options
        result = results[-1]
        # the split engine bounded rounding per box; else the bound over each region box, already in the
        # tolerance the exact engines got
        rounding = result.rounding if result.rounding is not None else self.rounding()
        uppers = [r.margin_upper for r in results if r.margin_upper is not None]
        margin_upper = min(uppers) if uppers else None  # each is a proved bound: keep the tightest
        witness = None  # the replayed point with the largest deployed margin
        for r in results:
            point = None if r.best_x is None else replay_point(prop, net, r.best_x, self.replay)
            if point is not None and (witness is None or point[2] > witness[2]):
                witness = point
        margin_lower = None if witness is None else witness[2]
        tolerance = options.tolerance + rounding
        cex, reason, status = None, result.reason, result.status
        if witness is not None and witness[2] >= 0:
            cex, status, reason = Counterexample(*witness), Status.SAT, ""
            exact = prop.margin(witness[0], net.forward(witness[0]))
            if result.status is not Status.SAT and exact < 0:  # only the deployed arithmetic violates
                reason = f"violated by the deployed model; the exact network's margin there is {exact:.3g}"
        elif status is Status.SAT:
            status = Status.UNKNOWN
            reason = "unconfirmed: " + (
                "engine gave no counterexample"
                if margin_lower is None
                else f"candidate does not violate the property on replay (margin {margin_lower:.3g})"
            )
        elif status is Status.UNSAT and (margin_upper is None or margin_upper > -tolerance):
            status, reason = Status.UNKNOWN, "the engine claimed unsat without a proved margin"  # guard
        if status in (Status.UNKNOWN, Status.TIMEOUT) and margin_upper is not None:
            if margin_upper < -options.tolerance:  # proved, but not by more than the rounding can take
                reach = (
                    f"may reach {rounding:.3g}" if np.isfinite(rounding) else "is unbounded (it may overflow)"
                )
                dtype = self.deployed.dtype
                reason = f"proved margin <= {margin_upper:.3g} but {dtype} rounding of the model {reach}"
        certificate = checked = None
        if status is Status.UNSAT:  # a holds stands only once the independent checker accepted its proof
            status, reason, certificate, checked = _checked(
                result, method, prop, net, self.deployed, self.sha
            )
        margin = {Status.SAT: margin_lower, Status.UNSAT: margin_upper}.get(status)
        return Verdict(
            status,
            method,
            self.deadline.elapsed(),
            counterexample=cex,
            margin=margin,
            reason=reason,
            stats=result.stats,
            violation=result.violation,
            margin_lower=margin_lower,
            margin_upper=margin_upper,
            rounding_bound=rounding,
            certificate=certificate,
            checked=checked,
        )

    def finish(self, results: list[EngineResult], name: str) -> Verdict:
        """The verdict on the results of engine ``name``; a holds without a checked proof is certified."""
        verdict = self._finish(results, name)
        if verdict.status is not Status.UNKNOWN or results[-1].status is not Status.UNSAT or name == "split":
            return verdict
        return self._certified(verdict, name)

    def _certified(self, verdict: Verdict, name: str) -> Verdict:
        """``verdict`` (no violation found, but no checked proof) once a certifying engine tried to prove
        it: UNSAT with that proof, SAT with the violation it found, else ``verdict`` saying why."""
        again = self._try_certifiers(verdict, name)
        if again.status is Status.SAT:
            return again
        if again.status is not Status.UNSAT:
            why = f"{verdict.reason}; no certifying engine proved it in the time left"
            return replace(verdict, reason=why, time_s=self.deadline.elapsed())
        # the engine asked for keeps its own margin (the MILP's optimum with exact_margin); the checked
        # bound is the certificate's (``checked.worst``)
        upper = verdict.margin_upper if verdict.margin_upper is not None else again.margin_upper
        return replace(
            again,
            method=name,
            margin=upper,
            margin_upper=upper,
            rounding_bound=verdict.rounding_bound,
            time_s=self.deadline.elapsed(),
        )

    def _try_certifiers(self, verdict: Verdict, name: str) -> Verdict:
        """A holds needs a certifying engine's proof, in the time left (the one auto would pick first, then
        the other): the first verdict that is SAT or UNSAT, else the last one (``verdict`` if none ran)."""
        first = first_engine(self.net, self.prop)
        order = ["split", "relu-split"] if first == "split" else ["relu-split", "split"]
        certifiers = [c for c in order if c != name]
        again = verdict
        for i, certifier in enumerate(certifiers):
            if self.deadline.expired():
                break
            budget = Deadline(self.deadline.left() / (len(certifiers) - i))
            again = self._finish([self.run(certifier, budget)], certifier)
            if again.status in (Status.SAT, Status.UNSAT):  # SAT: the violation the engine missed
                break
        return again

    def auto(self) -> Verdict:
        """Method ``auto``: ``first_engine`` for its share of the timeout, then the exact MILP."""
        options = self.options
        name = first_engine(self.net, self.prop)
        # input splitting is complete by itself (its smallest boxes go to the MILP), so the MILP after it is a
        # last resort and gets SPLIT_MILP_SHARE of the time; ReLU splitting hands itself to the MILP past
        # ``max_domains`` open domains and keeps the whole budget
        if options.split_budget is not None:
            budget = options.split_budget
        else:
            budget = options.timeout * (1.0 - SPLIT_MILP_SHARE) if name == "split" else options.timeout
        if name != "split":
            self.rounding()  # its widened tolerance, before the engine's clock starts
        first = self.run(name, Deadline(min(budget, options.timeout)))
        verdict = self.finish([first], name)
        if verdict.status in (Status.SAT, Status.UNSAT) or self.deadline.expired():
            return verdict
        exact = self.run("milp", self.deadline)
        exact.stats = Stats.summed([first.stats, exact.stats], {**first.stats.extra, **exact.stats.extra})
        exact.violation = exact.violation or first.violation
        verdict = self.finish([first, exact], "milp")
        if verdict.status in (Status.SAT, Status.UNSAT) or self.deadline.expired() or name == "split":
            return verdict
        # both stopped early, e.g. blocked by the whole box's rounding bound: input splitting bounds the
        # rounding per box, so it may still prove what they could not, in the time left
        again = self.finish([self.run("split", self.deadline)], "split")
        return again if again.status in (Status.SAT, Status.UNSAT) else verdict
