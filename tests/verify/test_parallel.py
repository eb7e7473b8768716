"""``colonverify.verify.parallel``: the partition tiles the precondition exactly; the combination is sound."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from nets import picks_property, random_network

from colonverify.properties.actions import picks_action
from colonverify.properties.property import Box, Property, Region
from colonverify.verify import VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.parallel import combine, partition, piece_seed
from colonverify.verify.verdict import Counterexample, Status, Verdict


def _volume(box: Box, axes: np.ndarray) -> float:
    return float(np.prod((box.hi - box.lo)[axes]))


@st.composite
def properties(draw):
    """A property of 1-3 regions over up to 6 inputs, some of them degenerate (width 0)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    dim = draw(st.integers(1, 6))
    regions = []
    for _ in range(draw(st.integers(1, 3))):
        lo = rng.uniform(-1, 1, dim)
        width = rng.uniform(0, 2, dim) * (rng.random(dim) > 0.3)
        regions.append(Region(Box(lo, lo + width), (picks_action(0, 3),)))
    return Property("p", tuple(regions), 3)


@settings(max_examples=60, deadline=None)
@given(prop=properties(), pieces=st.integers(1, 20))
def test_the_pieces_tile_each_region_box_exactly(prop: Property, pieces: int) -> None:
    tiles = partition(prop, pieces)
    splittable = sum(bool(np.any(r.box.hi > r.box.lo)) for r in prop.regions)
    assert len(tiles) >= (pieces if splittable == len(prop.regions) else len(prop.regions))
    rng = np.random.default_rng(0)
    for region in prop.regions:
        box = region.box
        mine = [t.regions[0].box for t in tiles if t.regions[0].unsafe is region.unsafe]
        axes = box.hi > box.lo
        for tile in mine:  # inside the box
            assert np.all(tile.lo >= box.lo) and np.all(tile.hi <= box.hi)
        # no overlap (interiors disjoint) and the volumes add up: no gap either
        assert np.isclose(sum(_volume(t, axes) for t in mine), _volume(box, axes), rtol=1e-12)
        for i, a in enumerate(mine):
            for b in mine[i + 1 :]:
                inter = np.minimum(a.hi, b.hi)[axes] - np.maximum(a.lo, b.lo)[axes]
                assert np.any(inter <= 0)
        corners = np.where(rng.random((64, box.dim)) < 0.5, box.lo, box.hi)
        inside = rng.uniform(box.lo, box.hi, (256, box.dim))
        for x in np.vstack([corners, inside, box.center[None, :]]):  # every point is covered
            assert any(t.contains(x) for t in mine)
    for tile in tiles:  # one region each, same name and outputs
        assert len(tile.regions) == 1 and tile.name == prop.name and tile.n_outputs == prop.n_outputs


def test_a_box_with_nothing_to_split_stays_whole() -> None:
    point = Box(np.full(4, 0.5), np.full(4, 0.5))
    prop = Property("p", (Region(point, (picks_action(0, 3),)),), 3)
    (tile,) = partition(prop, 8)
    assert tile.regions[0].box.same_as(point)


def test_the_partition_bisects_the_widest_input_first() -> None:
    box = Box(np.zeros(3), np.array([1.0, 4.0, 2.0]))
    prop = Property("p", (Region(box, (picks_action(0, 3),)),), 3)
    a, b = (t.regions[0].box for t in partition(prop, 2))
    assert a.hi[1] == b.lo[1] == 2.0 and np.array_equal(a.hi[[0, 2]], box.hi[[0, 2]])


def test_piece_seeds_are_distinct_and_the_same_every_time() -> None:
    seeds = [piece_seed(7, i) for i in range(16)]
    assert len(set(seeds)) == 16 and seeds == [piece_seed(7, i) for i in range(16)]
    assert piece_seed(8, 0) != piece_seed(7, 0)


# ---------------------------------------------------------------- combine


NET = random_network(np.random.default_rng(3), [4, 8, 3])
BOX = Box(np.zeros(4), np.ones(4))


def _verdict(status: Status, upper: float | None = None, rounding: float = 0.0, x=None) -> Verdict:
    cex = None if x is None else Counterexample(np.asarray(x, float), NET.forward(np.asarray(x, float)), 0.0)
    return Verdict(status, "split", 0.1, counterexample=cex, margin_upper=upper, rounding_bound=rounding)


FIRST = Verdict(Status.TIMEOUT, "split", 0.5, reason="time limit reached")


def _safe_case():
    """A property NET satisfies (its least picked action over the box), in two pieces, each proved."""
    xs = np.random.default_rng(1).uniform(0, 1, (4000, 4))
    action = int(np.argmin(np.bincount(np.argmax(NET.forward(xs), axis=1), minlength=3)))
    prop = picks_property(Box(np.full(4, 0.4), np.full(4, 0.45)), action, 3)
    tiles = partition(prop, 2)
    pieces = [verify(NET, t, VerifyOptions(method="split")) for t in tiles]
    return prop, tiles, pieces


def test_unsat_needs_every_piece_unsat_and_keeps_the_deployed_bound() -> None:
    prop, tiles, pieces = _safe_case()
    assert [p.status for p in pieces] == [Status.UNSAT, Status.UNSAT]
    v = combine(prop, NET, FIRST, pieces, {}, 2, Deadline(10), tiles)
    assert v.status is Status.UNSAT and v.margin_upper == max(p.margin_upper for p in pieces)
    assert v.checked.accepted and v.certificate.n_leaves == sum(p.certificate.n_leaves for p in pieces)
    deployed = max(p.margin_upper + p.rounding_bound for p in pieces)
    assert np.isclose(
        v.margin_upper + v.rounding_bound, deployed
    )  # the largest bound plus rounding of a piece
    assert v.stats.extra["pieces"] == 2 and v.stats.extra["pieces_proved"] == 2
    # without the pieces' certificates, or with one piece's proof alone, nothing is proved
    assert combine(
        prop, NET, FIRST, [_verdict(Status.UNSAT, -1.0)] * 2, {}, 2, Deadline(10), tiles
    ).status is (Status.UNKNOWN)
    v = combine(prop, NET, FIRST, [pieces[0], pieces[0]], {}, 2, Deadline(10), tiles)
    assert v.status is Status.UNKNOWN and "rejected" in v.reason
    prop = picks_property(BOX, 0, 3)
    pieces = [_verdict(Status.UNSAT, -1.0, 0.5), _verdict(Status.UNSAT, -0.2, 0.01)]
    for other in (Status.UNKNOWN, Status.TIMEOUT):
        v = combine(prop, NET, FIRST, [pieces[0], _verdict(other)], {}, 2, Deadline(10))
        assert v.status is other and "1 of 2 pieces undecided" in v.reason
    v = combine(
        prop, NET, FIRST, [pieces[0], None], {1: "piece 1 failed: BrokenProcessPool: died"}, 2, Deadline(10)
    )
    assert v.status is Status.UNKNOWN and "piece 1 failed" in v.reason
    v = combine(prop, NET, FIRST, [pieces[0], None], {}, 2, Deadline(10))  # stopped at the deadline
    assert v.status is Status.TIMEOUT and "stopped at the deadline" in v.reason


def test_sat_only_for_a_counterexample_that_violates_on_replay() -> None:
    xs = np.random.default_rng(0).uniform(0, 1, (200, 4))
    actions = np.argmax(NET.forward(xs), axis=1)
    action = int(actions[0])
    prop = picks_property(BOX, action, 3)
    bad, good = xs[actions == action][0], xs[actions != action][0]
    v = combine(
        prop, NET, FIRST, [_verdict(Status.UNSAT, -1.0), _verdict(Status.SAT, x=bad)], {}, 2, Deadline(10)
    )
    assert v.status is Status.SAT and BOX.contains(v.counterexample.x) and v.counterexample.margin >= 0
    np.testing.assert_array_equal(v.counterexample.y, NET.forward(bad))
    # an engine's SAT whose point does not violate the property here is no answer
    v = combine(
        prop, NET, FIRST, [_verdict(Status.UNSAT, -1.0), _verdict(Status.SAT, x=good)], {}, 2, Deadline(10)
    )
    assert v.status is Status.UNKNOWN and v.counterexample is None


def test_pieces_proved_by_different_engines_join_into_one_checked_certificate() -> None:
    """ReLU-splitting pieces (phase leaves, their own optimised rows) and input-splitting pieces (boxes)
    together: the checker sees the leaves of all of them cover the region."""
    from pathlib import Path

    from colonverify.loaders import load_model
    from colonverify.properties import load_property

    root = Path(__file__).resolve().parents[2]
    model = load_model(root / "models" / "pool8" / "lppo_cert" / "lppo_colon3_s001.onnx")
    prop = load_property(root / "properties" / "grid8" / "theta_up.vnnlib")
    tiles = partition(prop, 4)
    pieces = [
        verify(model, t, VerifyOptions(method=("split", "relu-split")[i % 2])) for i, t in enumerate(tiles)
    ]
    assert {p.certificate.engine for p in pieces} == {"split", "relu-split"}
    v = combine(prop, model, FIRST, pieces, {}, 2, Deadline(10), tiles)
    assert v.status is Status.UNSAT and v.checked.accepted
    v = combine(prop, model, FIRST, [pieces[0], pieces[0], pieces[2], pieces[3]], {}, 2, Deadline(10), tiles)
    assert v.status is Status.UNKNOWN  # one piece's proof twice: its leaves overlap, another's are missing
