"""``PopulationVectorEnv``: K members' tip batches stepped by one ``Simulator`` (population training)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from colonverify.env.colon import resolve_colon
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.env.simulator import Simulator
from colonverify.env.vector import StepReturn, reset_tips, step_tips
from colonverify.observation import N_ACTIONS


class PopulationVectorEnv:
    """``len(seeds)`` members x ``num_envs`` tips in one colon, stepped by one compiled kernel call.

    Member k owns the Simulator rows ``k * num_envs .. (k + 1) * num_envs - 1`` and the generator
    ``np.random.default_rng(seeds[k])``, drawn in the order a solo ``ColonNavVectorEnv(num_envs, colon,
    seeds[k])`` would, so member k's observations, rewards and ``info`` equal that env's bit for bit
    (``tests/train/test_population.py``): the step and auto-reset are its own (``vector.step_tips``).
    ``reset(seeds=)`` re-seeds the members; ``step`` takes (K, N) actions; every array returned, ``info``'s
    included, is shaped (K, N, ...).
    """

    def __init__(
        self,
        seeds: Sequence[int | None],
        num_envs: int,
        colon: str | Colon = "colon3",
        config: EnvConfig | None = None,
    ) -> None:
        if len(seeds) < 1:
            raise ValueError("a population needs at least one member seed")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.num_members = len(seeds)
        self.num_envs = int(num_envs)
        self.config = config or EnvConfig()
        self.colon = resolve_colon(colon, self.config)
        self.sim = Simulator(self.colon, self.config, self.num_members * self.num_envs)
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._ready = False

    def _shape(self, x: np.ndarray) -> np.ndarray:
        return x.reshape(self.num_members, self.num_envs, *x.shape[1:])

    def reset(
        self, *, seeds: Sequence[int | None] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Reset every tip of every member; ``seeds`` re-seeds the members' start-state generators."""
        if seeds is not None:
            if len(seeds) != self.num_members:
                raise ValueError(f"reset needs {self.num_members} seeds, got {len(seeds)}")
            self._rngs = [np.random.default_rng(s) for s in seeds]
        self._ready = True
        obs, info = reset_tips(self.sim, self._rngs, self.num_envs)
        return self._shape(obs), {key: self._shape(v) for key, v in info.items()}

    def step(self, actions: npt.ArrayLike) -> StepReturn:
        """Step every tip once (the contract of ``ColonNavVectorEnv.step``, arrays shaped (K, N, ...))."""
        assert self._ready, "Call reset before using step method."
        k_, n = self.num_members, self.num_envs
        actions = np.asarray(actions)
        if actions.shape != (k_, n) or np.any((actions < 0) | (actions >= N_ACTIONS)):
            raise ValueError(f"actions must be ({k_}, {n}) integers in 0..{N_ACTIONS - 1}")
        obs, reward, terminated, truncated, info = step_tips(self.sim, actions.reshape(-1), self._rngs, n)
        info = {key: self._shape(v) for key, v in info.items()}
        return self._shape(obs), self._shape(reward), self._shape(terminated), self._shape(truncated), info

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """(K, N, C), C = ``config.grid`` squared cells."""
        return (self.num_members, self.num_envs, self.config.n_cells)
