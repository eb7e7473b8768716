"""Regenerate the Stable-Baselines3 fixtures of ``tests/loaders/test_loaders_sb3.py`` (needs SB3).

    python tests/data/sb3/make_fixtures.py

Writes five tiny ``model.zip`` files saved by SB3 itself (PPO with a list and a dict ``net_arch``, A2C,
DQN, all ReLU, and PPO with SB3's default Tanh, which colonverify refuses) and ``predictions.npz``: fixed
observations ``obs`` (N, 16) float32 and, per accepted model, SB3's ``predict(deterministic=True)``
actions (``<name>_action``) and the scores they are the argmax of (``<name>_scores``: the action logits
of PPO/A2C, the Q-values of DQN), computed by SB3's own modules. The tests compare the loader with them
without SB3 installed.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import A2C, DQN, PPO

HERE = Path(__file__).resolve().parent
ENV = "colonverify.env:ColonNav-v0"
RELU = dict(activation_fn=torch.nn.ReLU, net_arch=[16, 16])


def make_models() -> dict:
    """The fixtures, untrained (the file format is the same; a trained model.zip only adds buffers)."""
    env = gym.make(ENV, colon="colon0")
    return {
        "ppo_relu": PPO("MlpPolicy", env, policy_kwargs=RELU, seed=0),
        "ppo_dict": PPO(
            "MlpPolicy",
            env,
            policy_kwargs=dict(activation_fn=torch.nn.ReLU, net_arch=dict(pi=[16, 8], vf=[16])),
            seed=1,
        ),
        "a2c_relu": A2C("MlpPolicy", env, policy_kwargs=RELU, seed=2),
        "dqn_relu": DQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[16, 16]), buffer_size=1, seed=3),
        "ppo_tanh": PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[16, 16]), seed=4),
    }


def observations(n: int = 200, seed: int = 0) -> np.ndarray:
    """Uniform in the unit box, a wider box, and the unit box's corners."""
    rng = np.random.default_rng(seed)
    parts = [
        rng.uniform(0.0, 1.0, (n - 60, 16)),
        rng.uniform(-1.0, 2.0, (30, 16)),
        (rng.uniform(size=(30, 16)) < 0.5).astype(np.float64),
    ]
    return np.vstack(parts).astype(np.float32)


def scores(model, obs: np.ndarray) -> np.ndarray:
    """The outputs SB3's deterministic action is the argmax of, from SB3's own modules."""
    policy = model.policy
    with torch.no_grad():
        x = policy.obs_to_tensor(obs)[0]
        if isinstance(model, DQN):
            return policy.q_net(x).numpy()
        latent_pi = policy.mlp_extractor.forward_actor(
            policy.extract_features(x, policy.pi_features_extractor)
        )
        return policy.action_net(latent_pi).numpy()


def main() -> None:
    obs = observations()
    record = {"obs": obs}
    for name, model in make_models().items():
        model.save(HERE / f"{name}.zip")
        if name == "ppo_tanh":
            continue
        record[f"{name}_action"] = model.predict(obs, deterministic=True)[0].astype(np.int64)
        record[f"{name}_scores"] = scores(model, obs).astype(np.float32)
    np.savez_compressed(HERE / "predictions.npz", **record)


if __name__ == "__main__":
    main()
