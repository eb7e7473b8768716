"""Violation rates: lower bounds on the fractions of a property's precondition that violate / satisfy it.

Measured after the verdict in a budget of its own, by ``proof`` (the verdict proved it), ``exact-split``
(the split engine's bookkeeping: certain) or ``estimate`` (CountingProVe, Marzari et al. 2023, with
sampled final boxes: each bound holds with the ``confidence`` of ``estimate_rate``); ``auto`` tries
``exact-split`` briefly, then estimates. Rates are of the float64 network.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from colonverify.loaders import LoadedModel
from colonverify.network import FloatArray, Network
from colonverify.numbers import percent_floor
from colonverify.properties.property import Property, Region, region_weights, uncountable
from colonverify.rounding import RoundingModel
from colonverify.verify.common import Deadline, VerifyOptions
from colonverify.verify.split import verify_split
from colonverify.verify.verdict import Status, finite_or_none

COUNT_METHODS = ("auto", "exact", "estimate")
"""The values of ``CountOptions.method``."""

Progress = Callable[[float], None]
"""``progress(fraction done)``, called as the measurement goes (for a progress bar)."""


@dataclass(frozen=True)
class CountOptions:
    """How a violation rate is measured (every field but ``timeout`` changes the answer)."""

    method: str = "auto"
    """``auto`` (exact probe, then the estimate), ``exact`` (split bookkeeping only) or ``estimate``."""
    timeout: float = 60.0
    """Seconds for one property's rate, separate from the verdict's timeout."""
    seed: int = 0
    """Seed of the sampling (and of the split engine's own random choices)."""
    trials: int = 100
    """CountingProVe's ``T``."""
    beta: float = 0.1
    """CountingProVe's ``beta``: a trial's value is scaled by ``2**-beta`` (confidence: ``estimate_rate``)."""
    splits: int = 0
    """CountingProVe's ``S``: halvings of the box per trial (0: with a sampled final box they only add
    variance; benchmarks/README.md)."""
    points: int = 256
    """Samples per halving (their median picks the split point)."""
    leaf_points: int = 2048
    """Samples counted in a trial's final box."""
    probe: float = 1.0
    """``auto``: seconds (at most a quarter of the budget) given to the exact bookkeeping first."""
    resolution: float = 1e-3
    """``auto``: the exact bookkeeping settles the rate when at most this fraction stays undecided."""


class RateUndefined(ValueError):
    """A property whose violating share of the volume is not measured (``property.uncountable``)."""


@dataclass(frozen=True)
class ViolationRate:
    """Bounds on the fractions of the precondition volume that violate / satisfy a property."""

    violated: float
    """At least this fraction violates the property."""
    holds: float
    """At least this fraction satisfies it."""
    method: str
    """``proof``, ``exact-split`` or ``estimate``."""
    time_s: float
    budget_s: float
    complete: bool
    """The measurement ran to its end (``exact-split``: settled; ``estimate``: every trial) within budget."""
    confidence: float = 1.0
    """Probability with which each bound holds (1 for ``proof`` and ``exact-split``)."""
    estimate: float | None = None
    """``estimate``: the fraction of uniform samples that violate (no guarantee)."""
    samples: int | None = None
    """``estimate``: network evaluations spent."""
    trials: int | None = None
    """``estimate``: trials completed."""
    beta: float | None = None

    @property
    def undecided(self) -> float:
        """The rest: ``1 - violated - holds``."""
        return max(0.0, 1.0 - self.violated - self.holds)

    def to_json(self) -> dict[str, Any]:
        """The ``violation_rate`` object of the JSON outputs."""
        return finite_or_none(
            {
                "violated": self.violated,
                "holds": self.holds,
                "undecided": self.undecided,
                "method": self.method,
                "confidence": self.confidence,
                "estimate": self.estimate,
                "samples": self.samples,
                "trials": self.trials,
                "beta": self.beta,
                "complete": self.complete,
                "time_s": round(self.time_s, 6),
                "budget_s": self.budget_s,
            }
        )


def kl_lower_bound(k: int, n: int, delta: float) -> float:
    """A one-sided lower confidence bound on a binomial proportion from ``k`` successes in ``n`` draws.

    The Chernoff bound ``P(p_hat >= q) <= exp(-n KL(q || p))`` for ``p <= q``: the smallest ``p`` with
    ``n KL(k/n || p) <= ln(1/delta)`` is below the true proportion with probability at least ``1 - delta``.
    """
    if n <= 0 or k <= 0:
        return 0.0
    q = k / n
    target = math.log(1.0 / delta) / n

    def kl(p: float) -> float:
        a = q * math.log(q / p)
        b = 0.0 if q >= 1.0 else (1 - q) * math.log((1 - q) / (1 - p))
        return a + b

    lo, hi = 0.0, q  # kl decreases from +inf at p=0 to 0 at p=q
    for _ in range(60):
        mid = (lo + hi) / 2
        if mid <= 0.0 or kl(mid) > target:
            lo = mid
        else:
            hi = mid
    return hi


def proved_holds(budget: float) -> ViolationRate:
    """The rate of a property the verdict proved: it holds on the whole precondition."""
    return ViolationRate(0.0, 1.0, "proof", 0.0, budget, True)


def _margin(net: Network, region: Region, X: FloatArray) -> FloatArray:
    """The float64 network's margin of ``region`` at each row of ``X`` (N, n_in) (``>= 0``: violates)."""
    Y = net.forward(X)
    best = np.full(X.shape[0], -np.inf)
    for hs in region.unsafe:
        depth = hs.slack(Y).min(axis=1) if hs.n_constraints else np.full(X.shape[0], np.inf)
        best = np.maximum(best, depth)
    return best


def estimate_rate(
    net: Network, prop: Property, options: CountOptions, deadline: Deadline, progress: Progress | None = None
) -> ViolationRate:
    """CountingProVe's lower bounds on the violating and the holding fractions.

    Each of ``T`` trials halves the box ``S`` times at the median of the sampled points of the kind counted,
    keeping a random side; its value is ``2**(S - beta)`` times the final box's count over the volume (an
    unbiased ``2**S`` estimate: by Markov, the minimum of ``T`` trials exceeds the truth with probability at
    most ``2**(-beta T)``). The final box is sampled, its count a Chernoff lower bound at ``delta = 2**(-beta
    T) / T``, so each bound holds with probability ``1 - R x 2**(1 - beta T)`` (``R`` regions).
    """
    start = time.perf_counter()
    rng = np.random.default_rng(options.seed)
    weights = region_weights(prop)
    T, beta = options.trials, options.beta
    delta = 2.0 ** (-beta * T) / T
    samples = 0
    point = 0.0
    lower = {True: 0.0, False: 0.0}  # violated, holds
    ran: list[int] = []  # trials completed per (region, kind) that has a bound
    steps, step = 2 * T * len(prop.regions), 0
    for region, weight in zip(prop.regions, weights, strict=True):
        lo0, hi0 = region.box.lo, region.box.hi
        dims = np.flatnonzero(hi0 > lo0)
        S = options.splits if dims.size else 0
        X = lo0 + rng.random((options.leaf_points, lo0.size)) * (hi0 - lo0)
        point += weight * float(np.mean(_margin(net, region, X) >= 0))
        samples += X.shape[0]
        for violating in (True, False):
            best, t = math.inf, 0
            while t < T and not deadline.expired():
                lo, hi = lo0.copy(), hi0.copy()
                for s in range(S):
                    d = int(dims[(t + s) % dims.size])
                    P = lo + rng.random((options.points, lo.size)) * (hi - lo)
                    kind = (_margin(net, region, P) >= 0) == violating
                    samples += P.shape[0]
                    if kind.sum() >= 2:
                        split = float(np.median(P[kind, d]))
                    else:
                        split = float(rng.uniform(lo[d], hi[d]))
                    if rng.integers(2):
                        lo[d] = split
                    else:
                        hi[d] = split
                L = lo + rng.random((options.leaf_points, lo.size)) * (hi - lo)
                k = int(np.sum((_margin(net, region, L) >= 0) == violating))
                samples += L.shape[0]
                share = float(np.exp(np.sum(np.log((hi - lo)[dims] / (hi0 - lo0)[dims]))))  # 1 without dims
                value = 2.0 ** (S - beta) * share * kl_lower_bound(k, options.leaf_points, delta)
                best = min(best, value, 1.0)
                t, step = t + 1, step + 1
                if progress is not None:
                    progress(step / steps)
            if t:  # no trial: the bound is 0, which holds for sure
                lower[violating] += weight * best
                ran.append(t)
    done_trials = min(ran) if ran else 0
    complete = len(ran) == 2 * len(prop.regions) and done_trials == T
    confidence = max(0.0, 1.0 - len(prop.regions) * 2.0 ** (1 - beta * done_trials)) if ran else 1.0
    violated = min(lower[True], 1.0)
    holds = min(lower[False], 1.0 - violated)
    return ViolationRate(
        violated,
        holds,
        "estimate",
        time.perf_counter() - start,
        options.timeout,
        complete,
        confidence=confidence,
        estimate=point,
        samples=samples,
        trials=done_trials,
        beta=beta,
    )


def exact_split_rate(
    net: Network, prop: Property, seconds: float, budget: float, seed: int, resolution: float,
    rounding: RoundingModel | None = None,
) -> ViolationRate:  # fmt: skip
    """The split engine's bisection bookkeeping, counting for ``seconds`` from the root (breadth first
    after a violation) until at most ``resolution`` of the volume is undecided; its verdict is unused."""
    start = time.perf_counter()
    options = VerifyOptions(method="split", timeout=seconds, seed=seed, count=True)
    result = verify_split(net, prop, options, Deadline(seconds), rounding=rounding)
    book = result.violation or {"violated": 0.0, "holds": 0.0}
    violated = min(max(book["violated"], 0.0), 1.0)
    holds = min(max(book["holds"], 0.0), 1.0 - violated)
    settled = 1.0 - violated - holds <= resolution + 1e-12
    return ViolationRate(violated, holds, "exact-split", time.perf_counter() - start, budget, settled)


def measure_rate(
    model: Any, prop: Property, status: Status, options: CountOptions, progress: Progress | None = None
) -> ViolationRate:
    """The violation rate of ``prop`` on ``model`` (a LoadedModel or a Network), given the verdict ``status``.

    Runs after the verdict, within ``options.timeout`` seconds of its own.
    """
    net = model.network if isinstance(model, LoadedModel) else model
    rounding = model.rounding if isinstance(model, LoadedModel) else None
    why = uncountable(prop)
    if why is not None and status is not Status.UNSAT:
        raise RateUndefined(f"{prop.name}: no violation rate is measured, as {why}")
    if status is Status.UNSAT:
        if progress is not None:
            progress(1.0)
        return proved_holds(options.timeout)
    start = time.perf_counter()
    rate: ViolationRate | None = None
    if options.method in ("exact", "auto"):
        seconds = options.timeout if options.method == "exact" else min(options.probe, options.timeout / 4)
        rate = exact_split_rate(
            net, prop, seconds, options.timeout, options.seed, options.resolution, rounding
        )
    if rate is None or (options.method == "auto" and not rate.complete):
        left = max(0.0, options.timeout - (time.perf_counter() - start))
        rate = estimate_rate(net, prop, options, Deadline(left), progress)
    if progress is not None:
        progress(1.0)
    return replace(rate, time_s=time.perf_counter() - start)


def format_rate(rate: dict[str, Any] | None, sep: str = "\n") -> str:
    """A rate for people: ``violated ≥ 28.6%``, ``holds ≥ 50.3%`` and how it was measured, joined by
    ``sep``; '' when none was measured (never a 0 for "not measured"). Both bounds are lower bounds,
    rounded down (``colonverify.numbers.percent_floor``): a holds share of 0.99971 is ``99.971%``."""
    if not rate:
        return ""
    if rate.get("method") == "proof":
        return sep.join(["violated 0%", "holds 100%", "proved"])
    how = str(rate.get("method", "?"))
    if how == "estimate":
        est, conf = rate.get("estimate"), rate.get("confidence") or 0.0
        how = f"estimate {est:.1%}, confidence {percent_floor(conf)}" if est is not None else "estimate"
    elif how == "exact-split":
        how = "exact"
    if not rate.get("complete", True):
        how += ", budget spent"
    return sep.join(
        [f"violated ≥ {percent_floor(rate['violated'])}", f"holds ≥ {percent_floor(rate['holds'])}", how]
    )
