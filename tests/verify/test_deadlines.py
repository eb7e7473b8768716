"""Every engine returns within its timeout plus a small documented slack, even on a query it cannot finish."""

from __future__ import annotations

import time

import numpy as np
import pytest
from suite import fast_and_slow

from colonverify.network import Affine, Network
from colonverify.properties.vnnlib import parse_vnnlib
from colonverify.verify import VerifyOptions, verify
from colonverify.verify.isolate import KILL_SLACK

TIMEOUT = 0.25  # the deadline is what is tested, not the search: each case costs about this much
SLACK = KILL_SLACK + 1.5  # the kill, plus process start and the replay of the best point


def _wide_network(sizes: tuple[int, ...] = (16, 512, 512, 512, 5)) -> Network:
    rng = np.random.default_rng(0)
    return Network(
        tuple(
            Affine(rng.normal(size=(b, a)) / np.sqrt(a), rng.normal(size=b) * 0.1)
            for a, b in zip(sizes, sizes[1:])
        )
    )


def _hard_property():
    """A gap the network comes close to but (almost surely) never reaches: no engine settles it in 0.25 s."""
    decl = "".join(f"(declare-const X_{i} Real)\n" for i in range(16))
    decl += "".join(f"(declare-const Y_{j} Real)\n" for j in range(5))
    box = "".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))\n" for i in range(16))
    return parse_vnnlib(decl + box + "(assert (>= (- Y_0 Y_1) 3.0))\n", "hard")


@pytest.mark.parametrize(
    "method", fast_and_slow(["split", "relu-split", "milp", "smt", "auto"], fast={"split", "relu-split"})
)
def test_engine_returns_within_timeout_plus_slack(method):
    net, prop = _wide_network(), _hard_property()
    t0 = time.perf_counter()
    v = verify(net, prop, VerifyOptions(method=method, timeout=TIMEOUT))
    elapsed = time.perf_counter() - t0
    assert elapsed < TIMEOUT + SLACK, (method, elapsed, v.status, v.reason)
    assert v.status.value in ("timeout", "unknown", "unsat", "sat")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["relu-split", "auto"])
def test_a_2048_wide_layer_keeps_the_deadline(method):
    """relu-split's root tightens every unstable neuron's bounds: in blocks, each checking the deadline
    (one block of all ~4000 objectives took 99 s against a 10 s timeout, with 2.5 GB)."""
    net, prop = _wide_network((16, 2048, 2048, 5)), _hard_property()
    t0 = time.perf_counter()
    v = verify(net, prop, VerifyOptions(method=method, timeout=TIMEOUT))
    assert time.perf_counter() - t0 < TIMEOUT + SLACK, (method, v.status, v.reason)


def test_split_on_784_inputs_with_many_zero_width_pixels_does_not_divide_by_zero():
    """A box of 784 widths underflows to volume 0.0: region shares come from log-volumes instead."""
    from colonverify.network import Affine, Network
    from colonverify.properties.property import Box, HalfSpaces, Property, Region, region_weights

    rng = np.random.default_rng(0)
    net = Network(
        (Affine(rng.normal(size=(8, 784)) * 0.05, np.zeros(8)), Affine(rng.normal(size=(2, 8)), np.zeros(2)))
    )
    x0 = rng.uniform(0, 1, 784)
    lo, hi = np.clip(x0 - 0.01, 0, 1), np.clip(x0 + 0.01, 0, 1)
    lo[:100] = hi[:100] = 0.0  # pixels at the bound: width 0
    regions = (
        Region(Box(lo, hi), (HalfSpaces(np.array([[-1.0, 1.0]]), np.array([0.0])),)),
        Region(Box(lo, np.minimum(hi + 0.01, 1)), (HalfSpaces(np.array([[-1.0, 1.0]]), np.array([0.0])),)),
    )
    prop = Property("p", regions, 2)
    w = region_weights(prop)
    assert np.isclose(sum(w), 1.0) and all(np.isfinite(w))
    split = verify(net, prop, VerifyOptions(method="split", timeout=20))
    milp = verify(net, prop, VerifyOptions(method="milp", timeout=20))
    assert split.status.value == milp.status.value == "unsat"


def _verify_small_in_worker(method: str) -> tuple[str, str]:
    rng = np.random.default_rng(3)
    net = Network(
        (Affine(rng.normal(size=(8, 4)), rng.normal(size=8)), Affine(rng.normal(size=(2, 8)), np.zeros(2)))
    )
    decl = (
        "".join(f"(declare-const X_{i} Real)\n" for i in range(4))
        + "(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
    )
    box = "".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))\n" for i in range(4))
    prop = parse_vnnlib(decl + box + "(assert (>= Y_1 Y_0))\n", "p")
    v = verify(net, prop, VerifyOptions(method=method, timeout=20))
    return v.status.value, v.reason


@pytest.mark.parametrize("method", fast_and_slow(["milp", "smt"], fast={"milp"}))
def test_exact_engines_run_inside_a_daemonic_pool_worker(method):
    """A user's multiprocessing.Pool worker is daemonic and may not start a multiprocessing child; the
    killable engine child is a plain fork and still runs there (it crashed with an AssertionError)."""
    import multiprocessing as mp

    with mp.get_context("fork").Pool(1) as pool:
        status, reason = pool.apply(_verify_small_in_worker, (method,))
    assert status in ("sat", "unsat"), reason
    assert status == _verify_small_in_worker(method)[0]  # the same verdict as in the main process


@pytest.mark.parametrize("how", ["dies", "raises"])
def test_an_exact_engine_child_that_dies_or_raises_is_an_unknown_with_the_reason(monkeypatch, how):
    """The forked child's failures never become a verdict: a crash (here exit code 3) or an exception is
    an UNKNOWN naming it."""
    import importlib
    import os

    dispatch = importlib.import_module("colonverify.verify.dispatch")
    from colonverify.verify.common import Deadline
    from colonverify.verify.isolate import run_isolated

    def broken(name):
        def run(*args):
            if how == "dies":
                os._exit(3)
            raise RuntimeError("solver exploded")

        return run

    monkeypatch.setattr(dispatch, "engine", broken)
    net, prop = _wide_network((16, 8, 5)), _hard_property()
    result = run_isolated("milp", net, prop, VerifyOptions(), Deadline(10))
    assert result.status.value == "unknown"
    expected = "process died (exit code 3)" if how == "dies" else "failed: RuntimeError: solver exploded"
    assert expected in result.reason


def _many_polytopes(n_or: int = 12):
    """A 1.6 KB file whose ``and`` of ``n_or`` two-way ``or``s is 2**n_or polytopes of n_or constraints."""
    decl = "".join(f"(declare-const X_{i} Real)\n" for i in range(16))
    decl += "".join(f"(declare-const Y_{j} Real)\n" for j in range(5))
    box = "".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))\n" for i in range(16))
    ors = " ".join(f"(or (>= Y_1 (+ Y_0 {k + 3})) (>= Y_2 (+ Y_0 {k + 3})))" for k in range(n_or))
    return parse_vnnlib(decl + box + f"(assert (and {ors}))\n", "many")


@pytest.mark.parametrize(
    "method", fast_and_slow(["split", "relu-split", "milp", "auto"], fast={"relu-split"})
)
def test_thousands_of_polytopes_keep_the_deadline(method):
    """Per-polytope loops (alpha per polytope, relu-split's attack and root bound of every pair) check
    the deadline: 4096 polytopes took minutes against a 5 s timeout."""
    net, prop = _wide_network((16, 64, 64, 5)), _many_polytopes()
    assert len(prop.regions[0].unsafe) == 4096
    t0 = time.perf_counter()
    v = verify(net, prop, VerifyOptions(method=method, timeout=TIMEOUT))
    assert time.perf_counter() - t0 < TIMEOUT + SLACK, (method, v.status, v.reason)


def test_relu_split_stops_closing_phase_fixed_domains_at_the_deadline(monkeypatch):
    """A domain with every phase fixed is one LP; a batch can hold many: past the deadline the rest stay
    open (an earlier loop solved every one of them, 47 s past a 30 s timeout on a 784-256x4 net)."""
    import importlib

    relu_split = importlib.import_module("colonverify.verify.relu_split")
    real = relu_split._lp_dual

    def slow(*args, **kwargs):
        time.sleep(0.2)
        return real(*args, **kwargs)

    monkeypatch.setattr(relu_split, "_lp_dual", slow)
    # y = -(|x0| + |x1|): its maximum 0 is reached on the boundary of every one of the 16 phase domains,
    # so none closes by its bound and each ends as an LP (near zero: undecided)
    W = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    net = Network((Affine(W, np.zeros(4)), Affine(-np.ones((1, 4)), np.zeros(1))))
    decl = "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
    box = "".join(f"(assert (>= X_{i} -1.0))\n(assert (<= X_{i} 1.0))\n" for i in range(2))
    prop = parse_vnnlib(decl + box + "(assert (>= Y_0 0.0))\n", "touching")
    start = time.perf_counter()
    verify(net, prop, VerifyOptions(method="relu-split", timeout=0.5))
    assert time.perf_counter() - start < 0.5 + 0.2 + 1.0
