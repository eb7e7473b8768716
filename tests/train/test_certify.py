"""Verification-guided training: the property loss, its IBP bound, repair, runtime violations."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from nets import random_network
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.env.baselines import NetworkPolicy, evaluate_policy
from colonverify.network import Affine, Network
from colonverify.properties import load_properties
from colonverify.properties.toml import parse_toml
from colonverify.train.certify import (
    CertifyConfig,
    PropertyLoss,
    certified,
    crown_margin_upper,
    exact_certificate,
    frontier_boxes,
    ibp_margin_upper,
    poly_margin,
    repair_policy,
)
from colonverify.train.onnx_export import actor_to_network, network_to_actor
from colonverify.verify import VerifyOptions, verify

PROPS = [p for _, p in load_properties(None)]


def _constant_policy(action: int) -> Network:
    """A 16 -> 4 -> 5 network whose scores ignore the input and favour ``action``."""
    b = np.zeros(5)
    b[action] = 1.0
    return Network((Affine(np.zeros((4, 16)), np.zeros(4)), Affine(np.zeros((5, 4)), b)))


def test_property_loss_is_zero_exactly_when_margins_are_below_the_required_margin():
    cfg = CertifyConfig(margin=0.5, ibp_boxes=4)
    safe = network_to_actor(_constant_policy(0))  # always "center": margin -1 on every property
    loss = PropertyLoss(PROPS, cfg, torch.Generator().manual_seed(0))
    value, stats = loss.loss(safe)
    assert float(value) == 0.0 and stats["property_violation"] == 0.0
    tight = PropertyLoss(PROPS, CertifyConfig(margin=1.5, ibp_boxes=4), torch.Generator().manual_seed(0))
    assert float(tight.loss(safe)[0]) > 0.0  # -1 is not below -1.5


def test_property_loss_gradient_lowers_the_forbidden_logit():
    actor = network_to_actor(_constant_policy(1))  # always "up": violates theta_up everywhere
    theta_up = [p for p in PROPS if p.name == "theta_up"]
    loss = PropertyLoss(theta_up, CertifyConfig(ibp_boxes=0), torch.Generator().manual_seed(0))
    value, _ = loss.loss(actor)
    value.backward()
    assert float(value) > 0
    assert actor[-1].bias.grad[1] > 0  # gradient descent lowers the "up" score


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), width=st.floats(0.01, 0.6))
def test_ibp_bound_is_never_below_the_exact_optimum(seed, width):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [16, 8, 8, 5])
    actor = network_to_actor(net)
    net = actor_to_network(actor)  # the float32 weights the bound sees
    prop = PROPS[seed % 4]
    box = prop.regions[0].box
    lo = box.lo + rng.uniform(0, 1 - width) * (box.hi - box.lo)
    hi = lo + width * (box.hi - box.lo)
    sub = parse_toml(
        {
            "default": [0, 1],
            "cells": {f"x{i}": [float(lo[i]), float(hi[i])] for i in range(16)},
            "forbidden": ["up", "down", "left", "right"][seed % 4],
        },  # fmt: skip
        default_name="sub",
    )
    assert sub.regions[0].unsafe[0].same_as(prop.regions[0].unsafe[0])
    exact = verify(net, sub, VerifyOptions(method="milp", exact_margin=True, timeout=30))
    polys = [
        (torch.tensor(h.A, dtype=torch.float32), torch.tensor(h.b, dtype=torch.float32))
        for h in sub.regions[0].unsafe
    ]
    ub = ibp_margin_upper(
        actor, torch.tensor(lo[None], dtype=torch.float32), torch.tensor(hi[None], dtype=torch.float32), polys
    )
    crown = crown_margin_upper(
        actor, torch.tensor(lo[None], dtype=torch.float32), torch.tensor(hi[None], dtype=torch.float32), polys
    )
    assert exact.margin_upper is not None
    assert float(ub[0]) >= exact.margin_lower - 1e-4  # the bound covers the best point of the box
    assert float(crown[0]) >= exact.margin_lower - 1e-4  # so does CROWN
    assert float(crown[0]) <= float(ub[0]) + 1e-4  # and it is never looser than IBP
    # and the sampled margins of the box never exceed it
    X = torch.tensor(rng.uniform(lo, hi, (256, 16)), dtype=torch.float32)
    assert float(poly_margin(actor(X), polys).max()) <= float(ub[0]) + 1e-4


@pytest.mark.slow
def test_repair_of_a_small_unsafe_network_ends_verified_by_milp():
    theta_up = [p for p in PROPS if p.name == "theta_up"]
    rng = np.random.default_rng(3)
    net = random_network(rng, [16, 12, 5])
    before = verify(net, theta_up[0], VerifyOptions(method="milp"))
    if before.status.value != "sat":  # make it unsafe: favour "up" everywhere
        net = Network((net.layers[0], Affine(net.layers[1].W, net.layers[1].b + np.eye(5)[1] * 10)))
    assert verify(net, theta_up[0], VerifyOptions(method="milp")).status.value == "sat"
    actor = network_to_actor(net)
    anchors = rng.uniform(0, 1, (2000, 16))
    target = np.argmax(net.forward(anchors), axis=1)

    def check(a):
        return exact_certificate(actor_to_network(a), theta_up, 20)

    cfg = CertifyConfig(repair_rounds=15, repair_steps=150, margin=0.2)
    result = repair_policy(actor, theta_up, cfg, anchors, 0, check)
    assert result.certified, result.certificate
    repaired = actor_to_network(actor)
    assert verify(repaired, theta_up[0], VerifyOptions(method="milp")).status.value == "unsat"
    agreement = np.mean(np.argmax(repaired.forward(anchors), 1) == target)
    assert agreement > 0.5


def test_runtime_violations_are_zero_for_a_verified_policy_and_counted_otherwise():
    safe, unsafe = _constant_policy(0), _constant_policy(2)  # "center" always / "down" always
    theta_down = [p for p in PROPS if p.name == "theta_down"]
    assert certified(exact_certificate(safe, theta_down, 10))
    assert not certified(exact_certificate(unsafe, theta_down, 10))
    ev_safe = evaluate_policy(NetworkPolicy(safe), "colon3", episodes=4, seed=0, properties=theta_down)
    ev_bad = evaluate_policy(NetworkPolicy(unsafe), "colon3", episodes=4, seed=0, properties=theta_down)
    assert ev_safe["runtime"]["theta_down"]["theta_violations"] == 0
    hits = ev_bad["runtime"]["theta_down"]["theta_hits"]
    assert hits > 0 and ev_bad["runtime"]["theta_down"]["theta_violations"] == hits


@pytest.mark.slow
def test_train_certify_end_to_end(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "train",
            "--algo",
            "lppo",
            "--certify",
            "--seeds",
            "0",
            "--output",
            str(tmp_path),
            "--total-timesteps",
            "4096",
            "--eval-episodes",
            "2",
            "--no-progress",
            "--repair-rounds",
            "1",
        ],  # fmt: skip
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "lppo_colon3_s000.json").read_text())
    assert doc["certified"], doc["certificate"]  # by training, repair rounds or, at worst, a local patch
    assert isinstance(doc["patched"], bool)
    assert [c["property"] for c in doc["certificate"]] == [
        "theta_up",
        "theta_down",
        "theta_left",
        "theta_right",
    ]
    assert doc["config"]["certify"]["margin"] == CertifyConfig().margin


def test_train_property_options_need_certify(tmp_path):
    result = CliRunner().invoke(app, ["train", "--output", str(tmp_path), "-p", "properties/theta_up.toml"])
    assert result.exit_code == 2


@pytest.mark.slow
def test_a_damaged_sidecar_means_the_seed_is_trained_again(tmp_path):
    from colonverify.train.config import TrainConfig
    from colonverify.train.seeds import run_pool

    base = TrainConfig(algo="ppo", total_timesteps=256, eval_episodes=1)
    first = run_pool(base, [0], tmp_path, workers=1, show_progress=False)
    assert first[0].status == "trained"
    (tmp_path / f"{first[0].name}.json").write_text("{not json")
    warnings: list[str] = []
    again = run_pool(base, [0], tmp_path, workers=1, show_progress=False, warn=warnings.append)
    assert again[0].status == "trained" and any("unreadable" in w for w in warnings)
    assert json.loads((tmp_path / f"{first[0].name}.json").read_text())["seed"] == 0


def test_an_empty_frontier_is_a_proof():
    from colonverify.train.certify import _terms

    actor = network_to_actor(_constant_policy(0))
    for term in _terms(PROPS):
        lo, hi, proved = frontier_boxes(actor, term, 0.5)
        assert proved and lo.shape == (0, 16)
    bad = network_to_actor(_constant_policy(1))
    lo, hi, proved = frontier_boxes(bad, _terms(PROPS)[0], 0.0, max_boxes=64)
    assert not proved and lo.shape[0] > 0


@pytest.mark.slow
def test_render_marks_the_runtime_violations(tmp_path):
    from colonverify.env.geometry import make_colon
    from colonverify.env.plot import plot_run, record_episode

    theta_down = [p for p in PROPS if p.name == "theta_down"]
    colon, policy = make_colon("colon3"), NetworkPolicy(_constant_policy(2))
    for seed in range(8):  # the start state decides whether the tip meets a bright bottom row
        rec = record_episode(policy, colon, seed=seed, n_frames=1, properties=theta_down)
        if rec.theta_hit.any():
            break
    assert rec.theta_hit.shape == rec.contact.shape and rec.theta_violation.sum() == rec.theta_hit.sum() > 0
    assert plot_run(rec, tmp_path / "run.png").stat().st_size > 0
