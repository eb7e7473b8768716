"""Training backend: PPO and Lagrangian PPO over the batched colon simulator, exported as ONNX pools.

Importing this package does not import torch.
"""

from colonverify.train.config import LagrangeConfig, PPOConfig, TrainConfig

__all__ = ["LagrangeConfig", "PPOConfig", "TrainConfig"]
