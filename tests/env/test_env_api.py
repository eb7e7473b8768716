"""Gymnasium API: check_env, registration, seeding, and the vector env's auto-reset contract."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import colonverify.env  # noqa: F401  (registers ColonNav-v0)
from colonverify.env import ColonNavEnv, ColonNavVectorEnv, EnvConfig


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    trace = [obs.copy()]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(int(a))
        trace.append(np.concatenate([obs, [reward, info["cost"]], info["position"]]))
        if terminated or truncated:
            break
    return np.concatenate(trace)


def test_check_env_passes():
    check_env(gym.make("ColonNav-v0", colon="colon1", render_mode="rgb_array").unwrapped)


def test_registered_env_makes_and_steps():
    env = gym.make("ColonNav-v0", colon="colon0")
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (16,) and env.action_space.n == 5
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(0)
    assert {"cost", "contact", "position", "progress", "distance_travelled_mm"} <= set(info)


def test_render_rgb_array():
    env = ColonNavEnv("colon0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (96, 96, 3)


def test_same_seed_same_rollout():
    actions = np.random.default_rng(1).integers(0, 5, 200)
    a = _rollout(ColonNavEnv("colon3"), 11, actions)
    b = _rollout(ColonNavEnv("colon3"), 11, actions)
    c = _rollout(ColonNavEnv("colon3"), 12, actions)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_vector_env_same_seed_same_rollout_and_matches_single_env():
    actions = np.random.default_rng(2).integers(0, 5, (150, 4))
    runs = []
    for _ in range(2):
        env = ColonNavVectorEnv(4, colon="colon2", seed=5)
        obs, _ = env.reset()
        trace = [obs]
        for a in actions:
            obs, reward, _, _, info = env.step(a)
            trace += [obs, reward[:, None], info["position"]]
        runs.append(np.concatenate([np.asarray(x, float).reshape(4, -1) for x in trace], axis=1))
    np.testing.assert_array_equal(runs[0], runs[1])
    # One tip seeded like the single env draws the same start and follows the same dynamics.
    single, vec = ColonNavEnv("colon2"), ColonNavVectorEnv(1, colon="colon2", seed=9)
    o1, _ = single.reset(seed=9)
    o2, _ = vec.reset()
    np.testing.assert_array_equal(o1, o2[0])
    for a in actions[:100, 0]:
        o1, r1, *_ = single.step(int(a))
        o2, r2, *_ = vec.step(np.array([a]))
        np.testing.assert_array_equal(o1, o2[0])
        assert r1 == r2[0]


def test_vector_env_autoresets_in_place_and_reports_final_obs():
    env = ColonNavVectorEnv(3, colon="colon0", seed=0, config=EnvConfig(max_steps=5))
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, info = env.reset()
    assert obs.shape == (3, 16) and obs.dtype == np.float32 and info["cost"].shape == (3,)
    for step in range(1, 6):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=int))
        assert reward.shape == (3,) and info["cost"].shape == (3,)
        if step < 5:
            assert not info["_final_obs"].any()
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all()
    np.testing.assert_array_equal(info["episode_length"], [5, 5, 5])
    assert np.all(info["steps"] == 5)  # per-step info describes the step that ended the episode
    assert not np.array_equal(info["final_obs"], obs)  # obs already belongs to the new episode
    fresh = ColonNavVectorEnv(3, colon="colon0", seed=0, config=EnvConfig(max_steps=5))
    fresh.reset()
    np.testing.assert_allclose(env.sim.progress_mm, EnvConfig().tip.start_s_mm, atol=3.0)
    obs, *_ = env.step(np.zeros(3, dtype=int))
    assert np.all(env.sim.steps == 1)


def test_vector_env_rejects_bad_actions():
    env = ColonNavVectorEnv(2, colon="colon0", seed=0)
    env.reset()
    with pytest.raises(ValueError, match="0..4"):
        env.step(np.array([0, 5]))
    with pytest.raises(ValueError):
        env.step(np.array([0]))
