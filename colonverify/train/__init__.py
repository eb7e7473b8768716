"""Training backend: PPO and Lagrangian PPO over the batched colon simulator, exported as ONNX pools.

Modules: ``config`` (frozen config dataclasses), ``policy`` (actor/critic MLPs), ``ppo`` (rollout, GAE,
losses, update, the training loop), ``lagrangian`` (the multiplier and the L-PPO advantage), ``onnx_export``
(actor -> Network -> ONNX + sidecar), ``seeds`` (a pool's seeds trained in groups, resumable), ``evaluate``
(tables) and ``curves`` (learning-curve figure). Importing this package does not import torch.
"""

from colonverify.train.config import LagrangeConfig, PPOConfig, TrainConfig

__all__ = ["LagrangeConfig", "PPOConfig", "TrainConfig"]
