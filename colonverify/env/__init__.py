"""The colon navigation simulator: a fast Gymnasium environment of an endoscope tip in a 3D colon.

Importing this package registers ``ColonNav-v0`` (``gymnasium.make("ColonNav-v0", colon="colon3")``).
"""

from __future__ import annotations

import gymnasium as gym

from colonverify.env.kernel_cache import drop_stale_kernels

drop_stale_kernels()  # before any kernel module loads its cached machine code

from colonverify.env.colon import ColonNavEnv  # noqa: E402
from colonverify.env.config import CameraConfig, ColonConfig, EnvConfig, RewardConfig, TipConfig  # noqa: E402
from colonverify.env.geometry import BUILTIN_COLONS, Colon, make_colon  # noqa: E402
from colonverify.env.vector import ColonNavVectorEnv  # noqa: E402

ENV_ID = "ColonNav-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="colonverify.env.colon:ColonNavEnv")

__all__ = [
    "BUILTIN_COLONS",
    "CameraConfig",
    "Colon",
    "ColonConfig",
    "ColonNavEnv",
    "ColonNavVectorEnv",
    "ENV_ID",
    "EnvConfig",
    "RewardConfig",
    "TipConfig",
    "make_colon",
]
