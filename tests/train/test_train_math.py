"""Oracle tests of the RL maths: GAE, the clipped surrogate, the value loss and the Lagrange multiplier."""

from __future__ import annotations

import math

import pytest
import torch

from colonverify.train.config import LagrangeConfig
from colonverify.train.lagrangian import Lagrange, lagrangian_advantages
from colonverify.train.ppo import clipped_surrogate_loss, compute_gae, normalize, value_loss


def _gae_by_hand(rewards, values, dones, next_value, gamma, lam):
    """Independent oracle: A_t = sum_k (gamma lam)^k delta_{t+k}, stopping after an episode end."""
    T = len(rewards)
    vals = list(values) + [next_value]
    deltas = [rewards[t] + gamma * vals[t + 1] * (1 - dones[t]) - vals[t] for t in range(T)]
    adv = []
    for t in range(T):
        a, coef = 0.0, 1.0
        for k in range(t, T):
            a += coef * deltas[k]
            if dones[k]:
                break
            coef *= gamma * lam
        adv.append(a)
    return adv


def test_gae_matches_hand_computation_on_tiny_rollout():
    rewards = [1.0, 0.0, 2.0, -1.0, 0.5]
    values = [0.5, 0.2, -0.3, 1.0, 0.0]
    dones = [0.0, 1.0, 0.0, 0.0, 0.0]  # the first episode ends after step 1
    next_value, gamma, lam = 0.7, 0.9, 0.8
    adv, ret = compute_gae(
        torch.tensor(rewards)[:, None],
        torch.tensor(values)[:, None],
        torch.tensor(dones)[:, None],
        torch.tensor([next_value]),
        gamma,
        lam,
    )
    expected = _gae_by_hand(rewards, values, dones, next_value, gamma, lam)
    assert torch.allclose(adv[:, 0], torch.tensor(expected), atol=1e-6)
    assert torch.allclose(ret[:, 0], torch.tensor(expected) + torch.tensor(values), atol=1e-6)
    # step 1 ends the episode: its advantage is r - V, nothing bootstrapped from step 2
    assert adv[1, 0].item() == pytest.approx(0.0 - 0.2)


def test_gae_lambda_one_zero_values_is_discounted_return():
    """SB3's test_gae oracle: constant (zero) critic, lambda = 1 -> Monte-Carlo discounted returns."""
    gamma = 0.99
    rewards = torch.ones(6, 2)
    dones = torch.zeros(6, 2)
    dones[5, :] = 1.0
    adv, _ = compute_gae(rewards, torch.zeros(6, 2), dones, torch.full((2,), 123.0), gamma, 1.0)
    expected = torch.tensor([sum(gamma**k for k in range(6 - t)) for t in range(6)])
    assert torch.allclose(adv[:, 0], expected) and torch.allclose(adv[:, 1], expected)


@pytest.mark.parametrize("adv", [2.0, -3.0])
@pytest.mark.parametrize("eps", [0.1, 0.2])
def test_clipped_loss_at_ratio_one_plus_minus_eps(adv, eps):
    old = torch.zeros(1)
    a = torch.tensor([adv])
    for ratio in (1.0 - eps, 1.0, 1.0 + eps):
        loss, _, _ = clipped_surrogate_loss(torch.log(torch.tensor([ratio])), old, a, eps)
        assert loss.item() == pytest.approx(-adv * ratio, rel=1e-6)
    # beyond the clip: positive advantages stop gaining above 1+eps, negative ones below 1-eps
    far_up, _, _ = clipped_surrogate_loss(torch.log(torch.tensor([1.0 + 3 * eps])), old, a, eps)
    far_down, _, _ = clipped_surrogate_loss(torch.log(torch.tensor([1.0 - 3 * eps])), old, a, eps)
    if adv > 0:
        assert far_up.item() == pytest.approx(-adv * (1 + eps), rel=1e-6)
        assert far_down.item() == pytest.approx(-adv * (1 - 3 * eps), rel=1e-6)
    else:
        assert far_up.item() == pytest.approx(-adv * (1 + 3 * eps), rel=1e-6)
        assert far_down.item() == pytest.approx(-adv * (1 - eps), rel=1e-6)


def test_clipped_loss_gradient_vanishes_outside_clip():
    newlog = torch.log(torch.tensor([1.5])).requires_grad_(True)
    loss, _, clipfrac = clipped_surrogate_loss(newlog, torch.zeros(1), torch.tensor([1.0]), 0.2)
    loss.backward()
    assert newlog.grad.item() == 0.0 and clipfrac.item() == 1.0


def test_approx_kl_zero_at_ratio_one_and_positive_otherwise():
    _, kl0, _ = clipped_surrogate_loss(torch.zeros(3), torch.zeros(3), torch.ones(3), 0.2)
    _, kl1, _ = clipped_surrogate_loss(torch.tensor([0.3, -0.3, 0.1]), torch.zeros(3), torch.ones(3), 0.2)
    assert kl0.item() == 0.0 and kl1.item() > 0.0


def test_value_loss_and_normalize():
    assert value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 0.0])).item() == pytest.approx(2.5)
    z = normalize(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert z.mean().item() == pytest.approx(0.0, abs=1e-6) and z.std().item() == pytest.approx(1.0, rel=1e-5)


def test_lagrangian_advantage_formula():
    out = lagrangian_advantages(torch.tensor([1.0]), torch.tensor([2.0]), 3.0)
    assert out.item() == pytest.approx((1.0 - 3.0 * 2.0) / 4.0)
    assert lagrangian_advantages(torch.tensor([1.5]), torch.tensor([9.0]), 0.0).item() == 1.5


@pytest.mark.parametrize("method", ["pid", "normalized", "adam"])
def test_lambda_rises_while_cost_exceeds_limit_and_is_clamped_at_zero(method):
    lag = Lagrange(LagrangeConfig(cost_limit=500.0, method=method, lambda_init=0.0))
    lams = [lag.update(800.0) for _ in range(5)]
    assert lams[0] > 0.0
    assert all(b > a for a, b in zip(lams, lams[1:], strict=False)), lams
    for _ in range(200):
        lam = lag.update(0.0)
        assert lam >= 0.0
    assert lam == 0.0


def test_normalized_step_is_proportional_to_relative_violation():
    lag = Lagrange(LagrangeConfig(cost_limit=500.0, method="normalized", lambda_lr=0.1))
    assert lag.update(750.0) == pytest.approx(0.1 * 0.5)
    assert lag.update(1500.0) == pytest.approx(0.05 + 0.1 * 2.0)


def test_adam_step_is_about_lr_whatever_the_violation():
    """The scale warning of the issue: Adam moves lambda by ~lr whether J_c - d is 1 or 10000."""
    for cost in (501.0, 10_500.0):
        lag = Lagrange(LagrangeConfig(cost_limit=500.0, method="adam", lambda_lr=0.035))
        assert lag.update(cost) == pytest.approx(0.035, rel=1e-3)


def test_pid_proportional_term_drops_lambda_once_under_limit():
    cfg = LagrangeConfig(cost_limit=100.0, method="pid", kp=1.0, ki=0.0, kd=0.0)
    lag = Lagrange(cfg)
    assert lag.update(150.0) == pytest.approx(0.5)
    assert lag.update(90.0) == 0.0


def test_pid_lambda_capped():
    lag = Lagrange(LagrangeConfig(cost_limit=1.0, method="pid", lambda_max=3.0))
    assert lag.update(1e6) == 3.0
    assert math.isfinite(lag.update(1e6))


def test_bad_lagrange_config_rejected():
    with pytest.raises(ValueError):
        Lagrange(LagrangeConfig(method="sgd"))
    with pytest.raises(ValueError):
        Lagrange(LagrangeConfig(cost_limit=0.0))
