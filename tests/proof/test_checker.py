"""The independent checker: it accepts the engines' certificates and rejects every broken one.

Mutation tests change one part of a valid certificate (a leaf box, a slope, a weight, the network or the
property it is bound to) and expect a rejection; the acceptance tests run the real engines on shipped
policies and random networks, and the file round trip.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from nets import picks_property, random_box, random_network

from colonverify.loaders import load_model
from colonverify.network import Affine, Network
from colonverify.proof import Certificate, RegionProof, check, make_certificate
from colonverify.properties import load_property
from colonverify.rounding import RoundingModel
from colonverify.verify import Status, VerifyOptions, verify

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s000.onnx"
PROPS = {n: load_property(ROOT / "properties" / f"theta_{n}.vnnlib") for n in ("up", "down", "left", "right")}


@pytest.fixture(scope="module")
def shipped():
    """A shipped certified policy and its verdict under the default options on each colon property."""
    model = load_model(POLICY)
    return model, {name: verify(model, prop) for name, prop in PROPS.items()}


@pytest.fixture(scope="module")
def proved(shipped):
    """A shipped certified policy, theta_down (a proof of some two thousand leaves) and its verdict."""
    model, verdicts = shipped
    v = verdicts["down"]
    if v.method != "split":  # the default's verdict is reused when it is the split engine's (verified once)
        v = verify(model, PROPS["down"], VerifyOptions(method="split"))
    assert v.status is Status.UNSAT and v.certificate is not None and v.checked.accepted
    return model, PROPS["down"], v.certificate


def _check(model, prop, cert):
    return check(model.network, model.rounding, prop, cert)


def _with_region(cert: Certificate, **changes) -> Certificate:
    return replace(cert, regions=(replace(cert.regions[0], **changes),))


def test_every_holds_on_a_shipped_policy_carries_an_accepted_certificate(shipped):
    _, verdicts = shipped
    for name, v in verdicts.items():
        assert v.status is Status.UNSAT, (name, v.reason)
        assert v.checked.accepted and v.checked.worst < 0
        assert v.to_json()["proof"]["checked"] is True


def test_certificate_file_round_trip(proved, tmp_path):
    model, prop, cert = proved
    cert.save(tmp_path / "c.npz")
    again = Certificate.load(tmp_path / "c.npz")
    assert again.network == cert.network and again.n_leaves == cert.n_leaves
    assert _check(model, prop, again).accepted


def test_a_missing_leaf_is_a_gap(proved):
    model, prop, cert = proved
    r = cert.regions[0]
    keep = np.arange(r.n_leaves) != r.n_leaves // 2
    cut = _with_region(
        cert, lo=r.lo[keep], hi=r.hi[keep], lam=tuple(a[keep] for a in r.lam),
        alpha=tuple(tuple(a[keep] for a in per) for per in r.alpha),
    )  # fmt: skip
    report = _check(model, prop, cut)
    assert not report.accepted and "covered by no leaf" in report.reason


@pytest.mark.parametrize("side", ["lo", "hi"])
def test_a_moved_leaf_box_is_rejected(proved, side):
    model, prop, cert = proved
    r = cert.regions[0]
    arr = getattr(r, side).copy()
    i = r.n_leaves // 3
    d = int(np.argmax(r.hi[i] - r.lo[i]))
    arr[i, d] += (r.hi[i, d] - r.lo[i, d]) / 4 * (1 if side == "lo" else -1)  # shrinks the leaf: a gap
    assert not _check(model, prop, _with_region(cert, **{side: arr})).accepted


def test_slopes_outside_zero_one_and_negative_weights_are_rejected(proved):
    model, prop, cert = proved
    r = cert.regions[0]
    alpha = [list(per) for per in r.alpha]
    bad = alpha[0][0].copy()
    bad[0, 0] = 1.5
    alpha[0][0] = bad
    report = _check(model, prop, _with_region(cert, alpha=tuple(tuple(p) for p in alpha)))
    assert not report.accepted and "slope" in report.reason
    lam = r.lam[0].copy()
    lam[0] = -lam[0]
    assert not _check(model, prop, _with_region(cert, lam=(lam,))).accepted
    assert not _check(model, prop, _with_region(cert, lam=(np.zeros_like(lam),))).accepted


def test_a_weight_that_proves_nothing_is_rejected(proved):
    """The weights must prove each leaf: all of them on one slack that is positive somewhere fails."""
    model, prop, cert = proved
    r = cert.regions[0]
    lam = np.zeros_like(r.lam[0])
    lam[:, 0] = 1.0  # "center beats down": false where "down" is second best
    report = _check(model, prop, _with_region(cert, lam=(lam,)))
    assert not report.accepted and "not proved" in report.reason


def test_a_certificate_for_another_network_or_property_is_rejected(proved):
    model, prop, cert = proved
    net = model.network
    W = net.layers[1].W.copy()
    W[3, 7] += 1e-9  # one coefficient
    other = Network((net.layers[0], Affine(W, net.layers[1].b), net.layers[2]))
    assert "another network" in check(other, model.rounding, prop, cert).reason
    assert "another network" in check(net, RoundingModel.plain(net, "float64"), prop, cert).reason
    assert "another property" in _check(model, PROPS["up"], cert).reason


def test_a_proof_rebound_to_an_unsafe_network_fails_on_its_bounds(proved):
    """Even with the digest forged, a certificate cannot make an unsafe network safe."""
    model, prop, cert = proved
    net = model.network
    last = net.layers[-1]
    unsafe = Network((*net.layers[:-1], Affine(last.W, last.b + np.eye(5)[2] * 0.5)))  # "down" favoured
    forged = make_certificate(unsafe, model.rounding, prop, list(cert.regions), "split")
    report = check(unsafe, model.rounding, prop, forged)
    assert not report.accepted and "not proved" in report.reason


@pytest.mark.parametrize("seed", range(6))
def test_split_certificates_on_random_networks_are_accepted(seed):
    rng = np.random.default_rng(seed)
    sizes = [[2, 8, 8, 3], [3, 10, 10, 4], [5, 12, 12, 12, 5], [4, 16, 3]][seed % 4]
    net = random_network(rng, sizes)
    for _ in range(10):
        prop = picks_property(random_box(rng, sizes[0], 0.3), int(rng.integers(sizes[-1])), sizes[-1])
        v = verify(net, prop, VerifyOptions(method="split", timeout=20))
        if v.status is Status.UNSAT:
            assert v.checked.accepted
            return
        assert v.reason == "" or "checker rejected" not in v.reason, v.reason
    pytest.skip("no provable property drawn")


def test_an_empty_leaf_list_is_rejected(proved):
    model, prop, cert = proved
    r = cert.regions[0]
    empty = RegionProof(
        r.lo[:0], r.hi[:0], tuple(a[:0] for a in r.lam), tuple(tuple(a[:0] for a in p) for p in r.alpha)
    )
    assert not _check(model, prop, replace(cert, regions=(empty,))).accepted
