"""Baseline policies and evaluate_policy: the task is easy on colon0 and not on colon3."""

from __future__ import annotations

import numpy as np
import pytest

from colonverify.env.baselines import NetworkPolicy, RandomPolicy, evaluate_policy, lumen_following
from colonverify.network import Affine, Network

KEYS = {"success_rate", "mean_steps", "mean_contacts", "normalized_distance"}


def _dark_at(*cells: int) -> np.ndarray:
    obs = np.full(16, 0.5, dtype=np.float32)
    obs[list(cells)] = 0.0
    return obs


@pytest.mark.parametrize(
    "cells, action",
    [((1,), 1), ((13,), 2), ((7,), 3), ((8,), 4), ((5, 6, 9, 10), 0), ((1, 2, 5, 6), 1), ((5, 9), 4)],
)
def test_lumen_following_steers_towards_the_darkest_cells(cells, action):
    assert lumen_following(_dark_at(*cells)[None])[0] == action


def test_network_policy_is_argmax():
    W = np.zeros((5, 16))
    W[3, 0] = 1.0  # output 3 ("right") grows with x0
    net = Network((Affine(np.eye(16), np.zeros(16)), Affine(W, np.array([0.1, 0, 0, 0, 0]))))
    policy = NetworkPolicy(net)
    obs = np.zeros((2, 16), dtype=np.float32)
    obs[1, 0] = 1.0
    np.testing.assert_array_equal(policy(obs), [0, 3])
    with pytest.raises(ValueError, match="16 -> 5"):
        NetworkPolicy(Network((Affine(np.zeros((4, 16)), np.zeros(4)),)))


def test_random_policy_is_seeded():
    obs = np.zeros((8, 16), dtype=np.float32)
    np.testing.assert_array_equal(RandomPolicy(3)(obs), RandomPolicy(3)(obs))


def test_lumen_following_is_clean_on_colon0_and_hits_walls_on_colon3():
    easy = evaluate_policy(lumen_following, "colon0", episodes=8, seed=0)
    hard = evaluate_policy(lumen_following, "colon3", episodes=8, seed=0)
    assert KEYS <= set(easy)
    assert easy["success_rate"] == 1.0 and easy["normalized_distance"] == 1.0
    assert easy["mean_contacts"] < 2.0
    assert hard["mean_contacts"] > 5.0


def test_random_policy_fails_on_colon3():
    result = evaluate_policy(RandomPolicy(0), "colon3", episodes=8, seed=0)
    assert result["success_rate"] <= 0.25
    assert result["normalized_distance"] < 0.6
    assert result["mean_contacts"] > 100


def test_evaluate_policy_is_deterministic_and_counts_every_episode():
    seen = []
    a = evaluate_policy(lumen_following, "colon1", episodes=5, seed=4, max_batch=2, on_episode=seen.append)
    b = evaluate_policy(lumen_following, "colon1", episodes=5, seed=4, max_batch=2)
    assert a == b and a["episodes"] == 5 and sum(seen) == 5
