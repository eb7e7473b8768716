"""The split engine: volume bookkeeping, disjunctions, degenerate inputs, replay and time limits."""

from __future__ import annotations

import numpy as np
import pytest
from nets import SHARED, picks_property, random_box, random_network
from suite import fast_and_slow

from colonverify.loaders import load_model
from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.split import SplitConfig, verify_split


def _identity_net(n: int) -> Network:
    """y = relu(x) - relu(-x) = x: the unsafe volume of a half-space is known exactly."""
    W = np.vstack([np.eye(n), -np.eye(n)])
    return Network((Affine(W, np.zeros(2 * n)), Affine(np.hstack([np.eye(n), -np.eye(n)]), np.zeros(n))))


def test_count_bookkeeping_adds_up_and_matches_the_true_volume():
    net = _identity_net(2)
    box = Box(np.zeros(2), np.ones(2))
    prop = Property("p", (Region(box, (HalfSpaces([[-1.0, 0.0]], [-0.3]),)),), 2)  # unsafe iff x0 >= 0.3
    v = verify(net, prop, VerifyOptions(method="split", count=True, timeout=10))
    assert v.status is Status.SAT
    rate = v.violation
    assert rate is not None and sum(rate.values()) == pytest.approx(1.0)
    assert rate["violated"] <= 0.7 + 1e-9 and rate["holds"] <= 0.3 + 1e-9
    assert rate["undecided"] <= 1e-3 + 1e-9
    assert rate["violated"] == pytest.approx(0.7, abs=2e-3)


def test_degenerate_inputs_do_not_zero_the_volume():
    net = _identity_net(3)
    box = Box(np.array([0.0, 0.5, 0.0]), np.array([1.0, 0.5, 1.0]))  # x1 fixed
    prop = Property("p", (Region(box, (HalfSpaces([[-1.0, 0.0, 0.0]], [-0.5]),)),), 3)
    v = verify(net, prop, VerifyOptions(method="split", count=True, timeout=10))
    assert v.violation["violated"] == pytest.approx(0.5, abs=2e-3)
    assert sum(v.violation.values()) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", fast_and_slow(range(8), slow={3, 6, 7}))
def test_count_adds_up_on_random_networks(seed):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 10, 10, 4])
    prop = picks_property(random_box(rng, 3, width=1.5), seed % 4, 4)
    v = verify(net, prop, VerifyOptions(method="split", count=True, timeout=3))
    assert sum(v.violation.values()) == pytest.approx(1.0)
    assert all(0.0 <= f <= 1.0 for f in v.violation.values())
    if v.status is Status.UNSAT:
        assert v.violation["holds"] == 1.0
    # the unsafe fraction agrees with sampling within the undecided slack
    x = rng.uniform(prop.regions[0].box.lo, prop.regions[0].box.hi, (20000, 3))
    sampled = np.mean(np.argmax(net.forward(x), axis=1) == seed % 4)
    assert (
        v.violation["violated"] - 0.02 <= sampled <= v.violation["violated"] + v.violation["undecided"] + 0.02
    )


def test_violation_is_reported_without_count(rng):
    net = random_network(rng, [3, 8, 3])
    v = verify(net, picks_property(random_box(rng, 3), 0, 3), VerifyOptions(method="split"))
    assert v.violation is not None and sum(v.violation.values()) == pytest.approx(1.0)


def test_disjunctive_polytopes_and_two_regions(rng):
    net = _identity_net(2)
    far = HalfSpaces([[-1.0, 0.0]], [-5.0])  # x0 >= 5: unreachable
    near = HalfSpaces([[1.0, 0.0], [0.0, 1.0]], [-0.9, -0.9])  # x <= -0.9: reachable only in region 2
    r1 = Region(Box(np.zeros(2), np.ones(2)), (far, near))
    r2 = Region(Box(-np.ones(2), np.zeros(2)), (far, near))
    v = verify(net, Property("p", (r1, r2), 2), VerifyOptions(method="split"))
    assert v.status is Status.SAT and np.all(v.counterexample.x <= -0.9)
    v = verify(net, Property("p", (r1,), 2), VerifyOptions(method="split"))
    assert v.status is Status.UNSAT


def _milp_decided(seed: int, sizes: list[int]) -> list[tuple[Network, Property, Status]]:
    """Six random queries (``seed``'s draws) and the MILP's verdict on each: the reference answers."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(6):
        net = random_network(rng, sizes)
        prop = picks_property(random_box(rng, sizes[0]), int(rng.integers(sizes[-1])), sizes[-1])
        cases.append((net, prop, verify(net, prop, VerifyOptions(method="milp")).status))
    return cases


@pytest.fixture(scope="module")
def small_queries() -> list[tuple[Network, Property, Status]]:
    """3-8-8-3 queries, verified by the MILP once for every split rule and slope setting below."""
    return _milp_decided(7, [3, 8, 8, 3])


@pytest.mark.parametrize(
    "config",
    [SplitConfig(split_rule=rule) for rule in ("influence", "coef", "widest", "mixed")]
    + [SplitConfig(alpha_steps=0), SplitConfig(alpha_steps=60)],
    ids=["influence", "coef", "widest", "mixed", "no-alpha", "alpha-60"],
)
def test_every_split_rule_and_slope_setting_is_complete_on_small_nets(config, small_queries):
    for net, prop, ref in small_queries:
        r = verify_split(net, prop, VerifyOptions(), Deadline(20), config)
        assert r.status in (Status.SAT, Status.UNSAT)
        assert (r.status is Status.SAT) == (ref is Status.SAT)


def _tile_volume(lo: np.ndarray, hi: np.ndarray) -> float:
    return float(np.prod(hi - lo, axis=1).sum())


@pytest.mark.parametrize("open_boxes", [1, 3, 64])
def test_fan_out_children_tile_each_box_exactly(open_boxes):
    """Several halvings at once (``min_batch``): ``2**d`` children per box at ``depth + d``, no gap, no
    overlap."""
    import importlib

    split = importlib.import_module("colonverify.verify.split")
    rng = np.random.default_rng(open_boxes)
    net = random_network(rng, [5, 12, 12, 3])
    prop = picks_property(random_box(rng, 5, width=1.0), 1, 3)
    region = prop.regions[0]
    search = split._RegionSearch(
        net, region, 1.0, VerifyOptions(), SplitConfig(min_batch=64), Deadline(10), split._Tally(), rng,
        split.RoundingModel.plain(net, "float64"),
    )  # fmt: skip
    c = rng.uniform(region.box.lo, region.box.hi, (open_boxes, 5))
    lo, hi = np.maximum(c - 0.2, region.box.lo), np.minimum(c + 0.2, region.box.hi)
    b = search._bound(split._Open(lo, hi, np.zeros(open_boxes, dtype=np.int64)))
    idx = np.arange(open_boxes)
    kids_of = search._bisect(b, idx, np.zeros(open_boxes, dtype=bool))
    c_lo, c_hi, c_depth = kids_of.lo, kids_of.hi, kids_of.depth
    d = max(1, int(np.ceil(np.log2(64 / open_boxes))))
    assert c_lo.shape == (open_boxes * 2**d, 5)
    assert np.all(c_depth == d)
    parents = []
    for j in range(open_boxes):  # each parent's children are contiguous (queue order), fill it exactly
        kids = slice(j * 2**d, (j + 1) * 2**d)
        k_lo, k_hi = c_lo[kids], c_hi[kids]
        same = np.all(lo == k_lo.min(axis=0), axis=1) & np.all(hi == k_hi.max(axis=0), axis=1)
        match = np.flatnonzero(same)
        assert match.size >= 1
        i = int(match[0])
        parents.append(i)
        assert _tile_volume(k_lo, k_hi) == pytest.approx(float(np.prod(hi[i] - lo[i])))
        centres = (k_lo + k_hi) / 2  # no overlap: each child's centre lies in that child only
        inside = np.all((centres[:, None] >= k_lo[None]) & (centres[:, None] <= k_hi[None]), axis=2)
        assert np.array_equal(inside, np.eye(2**d, dtype=bool))
        if b.warm is not None:  # every child starts from its own parent's optimised slopes
            for a_parent, a_kids in zip(b.warm.alpha, kids_of.warm.alpha, strict=True):
                assert np.array_equal(a_kids[kids], np.broadcast_to(a_parent[i], a_kids[kids].shape))
            have = kids_of.warm.have[kids]
            assert np.array_equal(have, np.broadcast_to(b.warm.have[i], have.shape))
    assert sorted(parents) == list(range(open_boxes))


@pytest.fixture(scope="module")
def search_queries() -> list[tuple[Network, Property, Status]]:
    """4-10-10-3 queries, verified by the MILP once for every search setting below."""
    return _milp_decided(3, [4, 10, 10, 3])


@pytest.mark.parametrize(
    "config",
    [
        SplitConfig(exact_fallback_depth=3),
        SplitConfig(min_batch=1),
        SplitConfig(min_batch=256, max_fan_out=8),
    ],
    ids=["exact-fallback", "plain-bisection", "wide-fan-out"],
)
def test_search_settings_give_the_milp_answers(config, search_queries):
    for net, prop, ref in search_queries:
        r = verify_split(net, prop, VerifyOptions(), Deadline(20), config)
        assert r.status in (Status.SAT, Status.UNSAT)
        assert (r.status is Status.SAT) == (ref is Status.SAT)


def test_auto_is_the_default_and_decides(rng):
    net = random_network(rng, [3, 8, 3])
    v = verify(net, picks_property(random_box(rng, 3), 1, 3))
    assert VerifyOptions().method == "auto"
    assert v.status in (Status.SAT, Status.UNSAT) and v.method in ("split", "relu-split", "milp")


@pytest.mark.skipif(not (SHARED / "acasxu").is_dir(), reason="shared benchmarks not available")
def test_split_timeout_and_acas_sat_replayed_in_onnxruntime():
    acas = SHARED / "acasxu"
    model = load_model(acas / "onnx" / "ACASXU_run2a_1_9_batch_2000.onnx")
    prop7 = load_property(acas / "vnnlib" / "prop_7.vnnlib")
    v = verify(model, prop7, VerifyOptions(method="split", timeout=0.5))
    assert v.status in (Status.TIMEOUT, Status.SAT) and v.time_s < 5
    model = load_model(acas / "onnx" / "ACASXU_run2a_1_2_batch_2000.onnx")
    prop = load_property(acas / "vnnlib" / "prop_2.vnnlib")
    v = verify(model, prop, VerifyOptions(method="split", timeout=60))
    assert v.status is Status.SAT  # VNN-COMP: sat; the witness is onnxruntime's output
    np.testing.assert_allclose(v.counterexample.y, model.runtime(v.counterexample.x[None])[0])


@pytest.mark.skipif(not (SHARED / "acasxu").is_dir(), reason="shared benchmarks not available")
@pytest.mark.slow
@pytest.mark.parametrize(("net", "prop"), [("2_8", 1), ("4_2", 2)])
def test_hard_acas_unsat_instances_are_proved(net, prop):
    """Hard for the earlier |coef| x width split rule (over 30 s each); VNN-COMP: unsat."""
    acas = SHARED / "acasxu"
    model = load_model(acas / "onnx" / f"ACASXU_run2a_{net}_batch_2000.onnx")
    v = verify(
        model,
        load_property(acas / "vnnlib" / f"prop_{prop}.vnnlib"),
        VerifyOptions(method="split", timeout=100),
    )
    assert v.status is Status.UNSAT


@pytest.mark.skipif(not (SHARED / "test").is_dir(), reason="shared benchmarks not available")
@pytest.mark.parametrize("name", ["test_nano", "test_tiny", "test_small"])
def test_vnncomp_toy_instances_hold(name):
    model = load_model(SHARED / "test" / f"{name}.onnx")
    prop = load_property(SHARED / "test" / f"{name}.vnnlib")
    assert verify(model, prop, VerifyOptions(method="split", timeout=30)).status is Status.UNSAT


def test_a_property_the_root_bounds_prove_costs_one_bound_call_and_no_attack():
    """Bound first: UNSAT on one box needs no sampling; margin is the proved bound (centre: the witness)."""
    net = _identity_net(2)
    box = Box(np.zeros(2), np.ones(2))
    prop = Property("p", (Region(box, (HalfSpaces([[-1.0, 0.0]], [-2.0]),)),), 2)  # unsafe iff x0 >= 2
    v = verify(net, prop, VerifyOptions(method="split", timeout=10))
    assert v.status is Status.UNSAT
    assert v.stats.boxes == 1 and v.stats.bound_evals == 1
    assert v.stats.extra["attack_points"] == 0
    assert v.margin == v.margin_upper == pytest.approx(-1.0)  # proved: the slack x0 - 2 is <= -1 on the box
    assert v.margin_lower == pytest.approx(-1.5)  # the witness, the centre x0 = 0.5: slack 0.5 - 2


def test_batch_shrinks_on_wide_networks_with_many_inputs():
    """A batch keeps (boxes, hidden neurons, inputs) branching data: bounded, so 784-input nets fit."""
    import importlib

    split = importlib.import_module("colonverify.verify.split")
    for sizes, expect_full in (([16, 64, 64, 5], True), ([784, 1024, 1024, 10], False)):
        net = Network(
            tuple(Affine(np.zeros((b, a)), np.zeros(b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        )
        prop = picks_property(Box(np.zeros(sizes[0]), np.ones(sizes[0])), 0, sizes[-1])
        search = split._RegionSearch(
            net, prop.regions[0], 1.0, VerifyOptions(), SplitConfig(), Deadline(1), split._Tally(),
            np.random.default_rng(0), split.RoundingModel.plain(net, "float64"),
        )  # fmt: skip
        per_box = sum(sizes[1:-1]) * sizes[0]
        assert (search.batch == SplitConfig().batch) is expect_full
        assert search.batch * per_box <= max(split.BATCH_ELEMENTS, 8 * per_box)


@pytest.mark.parametrize("first, share", [("split", 0.8), ("relu-split", 1.0)])
def test_auto_gives_its_first_engine_its_share_of_the_timeout(monkeypatch, first, share):
    """Input splitting gets 80% of the timeout before the MILP (``SPLIT_MILP_SHARE``); ReLU splitting,
    which hands itself to the MILP past ``max_domains``, all of it."""
    import importlib

    facade = importlib.import_module("colonverify.verify")
    module = importlib.import_module(f"colonverify.verify.{first.replace('-', '_')}")
    name = "verify_split" if first == "split" else "verify_relu_split"
    real = getattr(module, name)
    budgets = []

    def spy(net, prop, options, deadline, *args, **kwargs):
        budgets.append(deadline.left())
        return real(net, prop, options, deadline, *args, **kwargs)

    monkeypatch.setattr(module, name, spy)
    monkeypatch.setattr(facade, "first_engine", lambda net, prop: first)
    rng = np.random.default_rng(1)
    net = random_network(rng, [3, 8, 3])
    verify(net, picks_property(random_box(rng, 3), 0, 3), VerifyOptions(method="auto", timeout=8.0))
    assert budgets and budgets[0] == pytest.approx(8.0 * share, abs=0.5)


def test_the_whole_box_rounding_bound_is_computed_only_when_a_verdict_needs_it(monkeypatch):
    """An input-splitting proof bounds rounding per box, so the facade's whole-box bound (a symbolic pass
    per region) is skipped; the exact engines need it for their widened tolerance."""
    import importlib

    facade = importlib.import_module("colonverify.verify")
    real = facade.margin_rounding
    calls = []
    monkeypatch.setattr(facade, "margin_rounding", lambda *a: calls.append(1) or real(*a))
    net = Network((Affine(np.eye(2), np.zeros(2)), Affine(np.array([[1.0, -1.0]]), np.zeros(1))))
    prop = Property(
        "y<=1.5",
        (Region(Box(np.zeros(2), np.ones(2)), (HalfSpaces(np.array([[-1.0]]), np.array([-1.5])),)),),
        1,
    )
    split = verify(net, prop, VerifyOptions(method="split"))
    assert split.status is Status.UNSAT and not calls and split.rounding_bound is not None
    milp = verify(net, prop, VerifyOptions(method="milp"))
    assert milp.status is Status.UNSAT and len(calls) == 1
    assert milp.rounding_bound == pytest.approx(real(net, prop, facade.RoundingModel.plain(net, "float64")))


def test_a_batch_takes_queued_boxes_up_to_the_batch_size(monkeypatch):
    """Children of one step are often far fewer than a batch: the search pops several queue entries, so
    a batch is smaller than ``SplitConfig.batch`` only when it holds every box still queued."""
    import importlib

    split = importlib.import_module("colonverify.verify.split")
    rng = np.random.default_rng(11)
    net = random_network(rng, [5, 24, 24, 3])
    prop = picks_property(random_box(rng, 5, width=1.0), 1, 3)
    steps: list[tuple[int, int]] = []
    real_step = split._RegionSearch.step

    def step(self, boxes):
        children = real_step(self, boxes)
        steps.append((len(boxes), len(children)))
        return children

    monkeypatch.setattr(split._RegionSearch, "step", step)
    config = SplitConfig(batch=8, min_batch=1, alpha_steps=0)
    result = verify_split(net, prop, VerifyOptions(timeout=60), Deadline(60), config)
    assert result.status in (Status.UNSAT, Status.SAT)
    assert len(steps) > 4, "the query should need several batches"
    pending = steps[0][1]  # the root's children
    for size, children in steps[1:]:
        assert size == min(config.batch, pending)
        pending += children - size
    assert max(size for size, _ in steps[1:]) == config.batch
