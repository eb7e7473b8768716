"""Reward and cost values on constructed situations (the paper's constants)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colonverify.env.config import EnvConfig, RewardConfig
from colonverify.env.reward import reward_and_cost
from colonverify.env.simulator import Simulator


def test_reward_table():
    reward, cost = reward_and_cost(
        [500.0, 500.0, 0.0, 0.0], [False, True, False, True], [False, False, True, True], RewardConfig()
    )
    np.testing.assert_allclose(reward, [-0.001 * 0.5, -0.01, 10.0, 10.0])
    np.testing.assert_allclose(cost, [0.0, 1.0, 0.0, 1.0])


def test_contact_is_always_worse_than_a_free_step():
    cfg = RewardConfig()
    free, _ = reward_and_cost([1500.0], [False], [False], cfg)
    hit, _ = reward_and_cost([0.0], [True], [False], cfg)
    assert hit[0] < free[0]


def _sim_at(colon, pos, head, up):
    sim = Simulator(colon, EnvConfig(), 1)
    sim.pos[0], sim.head[0], sim.up[0] = pos, head, up
    sim.piece[0] = colon.locate(np.asarray(pos, float)[None])[0][0]
    return sim


def test_free_step_reward_is_eta_times_distance_in_metres(straight_tube):
    sim = _sim_at(straight_tube, [100, 0, 0], [1, 0, 0], [0, 0, 1])
    r = sim.step([0])
    assert r.reward[0] == pytest.approx(-0.001 * (600.0 - 103.0) / 1000.0)
    assert not r.terminated[0] and r.cost[0] == 0.0


def test_wall_step_reward_and_cost(straight_tube):
    sim = _sim_at(
        straight_tube, [100, 0, 17.5], [math.cos(0.4), 0, math.sin(0.4)], [-math.sin(0.4), 0, math.cos(0.4)]
    )
    r = sim.step([0])
    assert r.contact[0] and r.reward[0] == pytest.approx(-0.01) and r.cost[0] == 1.0


def test_reaching_the_end_terminates_with_goal_reward(straight_tube):
    sim = _sim_at(straight_tube, [598.5, 0, 0], [1, 0, 0], [0, 0, 1])
    r = sim.step([0])
    assert r.terminated[0] and not r.truncated[0]
    assert r.reward[0] == 10.0


def test_step_limit_truncates(straight_tube):
    sim = Simulator(straight_tube, EnvConfig(max_steps=3), 1)
    sim.reset_tips([0], np.random.default_rng(0))
    flags = [sim.step([0]).truncated[0] for _ in range(3)]
    assert flags == [False, False, True]
