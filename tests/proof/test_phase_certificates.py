"""ReLU-splitting certificates: leaves with neuron phases (a complete split tree) and their multipliers.

The checker rebuilds the phase tree, re-derives the root's optimised hidden rows with their slopes, clamps
each leaf's bounds to its phases and adds the multipliers' terms; one flipped phase or a missing leaf is a
rejection.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from nets import picks_property, random_box, random_network

from colonverify.loaders import load_model
from colonverify.proof import check, make_certificate
from colonverify.properties import load_property
from colonverify.rounding import RoundingModel
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.relu_split import verify_relu_split

ROOT = Path(__file__).resolve().parents[2]


def _split_proof():
    """A relu-split proof with several phase leaves on a random network (the first the search finds)."""
    for seed in range(40):
        rng = np.random.default_rng(seed)
        sizes = [[8, 24, 24, 4], [10, 16, 16, 16, 4]][seed % 2]
        net = random_network(rng, sizes)
        prop = picks_property(random_box(rng, sizes[0], 0.4), int(rng.integers(sizes[-1])), sizes[-1])
        r = verify_relu_split(net, prop, VerifyOptions(), Deadline(20))
        if r.status is Status.UNSAT and r.proof is not None and r.proof[0].n_leaves >= 4:
            dep = RoundingModel.plain(net, "float64")
            return net, dep, prop, make_certificate(net, dep, prop, r.proof, "relu-split")
    pytest.skip("no split proof drawn")


@pytest.fixture(scope="module")
def split_proof():
    return _split_proof()


def test_a_relu_split_certificate_is_accepted_and_round_trips(split_proof, tmp_path):
    net, dep, prop, cert = split_proof
    assert check(net, dep, prop, cert).accepted
    cert.save(tmp_path / "c.npz")
    from colonverify.proof import Certificate

    assert check(net, dep, prop, Certificate.load(tmp_path / "c.npz")).accepted


def test_a_flipped_phase_or_a_missing_leaf_is_rejected(split_proof):
    net, dep, prop, cert = split_proof
    r = cert.regions[0]
    split = [k for k, sg in enumerate(r.sign) if np.any(sg != 0)]
    k = split[0]
    i, j = map(int, np.argwhere(r.sign[k] != 0)[0])
    sign = [sg.copy() for sg in r.sign]
    sign[k][i, j] = -sign[k][i, j]  # two leaves now claim the same half, none the other
    flipped = replace(cert, regions=(replace(r, sign=tuple(sign)),))
    assert not check(net, dep, prop, flipped).accepted
    keep = np.arange(r.n_leaves) != i

    def cut(a):
        return a[keep]

    dropped = replace(
        r, lo=cut(r.lo), hi=cut(r.hi), lam=tuple(cut(a) for a in r.lam),
        alpha=tuple(tuple(cut(a) for a in p) for p in r.alpha), sign=tuple(cut(s) for s in r.sign),
        beta=tuple(tuple(cut(b) for b in p) for p in r.beta),
    )  # fmt: skip
    report = check(net, dep, prop, replace(cert, regions=(dropped,)))
    assert not report.accepted and "covered by no leaf" in report.reason


def test_negative_multipliers_and_a_missing_unsafe_set_are_rejected(split_proof):
    net, dep, prop, cert = split_proof
    r = cert.regions[0]
    beta = [[b.copy() for b in p] for p in r.beta]
    beta[0][0][0, 0] = -1.0
    bad = replace(cert, regions=(replace(r, beta=tuple(tuple(p) for p in beta)),))
    assert "multiplier" in check(net, dep, prop, bad).reason
    assert "no proof for unsafe set" in check(net, dep, prop, replace(cert, regions=())).reason


def test_relu_split_holds_on_the_64_input_pool_are_its_own_checked_proofs():
    """auto picks ReLU splitting for 64 inputs; its holds carry relu-split certificates the checker took."""
    model = load_model(ROOT / "models" / "pool8" / "lppo_cert" / "lppo_colon3_s001.onnx")
    for name in ("up", "down", "left", "right"):
        v = verify(model, load_property(ROOT / "properties" / "grid8" / f"theta_{name}.vnnlib"))
        assert v.status is Status.UNSAT and v.checked.accepted, (name, v.reason)
        assert v.certificate.engine == "relu-split"
