"""``PopulationVectorEnv``: K members' tip batches stepped by one ``Simulator`` (population training).

Each member is what a solo ``ColonNavVectorEnv(num_envs, seed=seed_k)`` would be, bit for bit: the same
start-state generator, drawn in the same order of calls, and per-tip simulation that does not depend on
which other tips share the batch. Stepping all K x N tips in one kernel call amortises the per-call cost.
The step and its auto-reset are ``ColonNavVectorEnv``'s own (``vector.step_tips``, one generator per member).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from colonverify.env.colon import resolve_colon
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.env.simulator import Simulator
from colonverify.env.vector import reset_tips, step_tips
from colonverify.observation import N_ACTIONS


class PopulationVectorEnv:
    """``len(seeds)`` members x ``num_envs`` tips in one colon, stepped by one compiled kernel call.

    Member k owns the Simulator rows ``k * num_envs .. (k + 1) * num_envs - 1`` and its own generator
    ``np.random.default_rng(seeds[k])``; every reset of member k's tips draws from it in the order a solo
    ``ColonNavVectorEnv(num_envs, colon, seeds[k])`` would, so member k's observations, rewards and
    ``info`` equal that env's (``tests/train/test_population.py``).

    API (shapes are (K, N, ...): member first, then tip):
        ``reset(seeds=None) -> (obs, info)``: resets every tip; ``obs`` is (K, N, C) float32 (C cells);
        ``seeds`` (one per member) re-seeds the generators, as ``ColonNavVectorEnv.reset(seed=)``.

        ``step(actions) -> (obs, reward, terminated, truncated, info)`` with ``actions`` (K, N) ints in
        0..4; ``reward`` (K, N) float64, ``terminated`` / ``truncated`` (K, N) bool.

    Auto-reset and ``info`` keys are those of ``ColonNavVectorEnv`` (same step; ``info["final_obs"]``
    holds the old episode's last observation), with every array shaped (K, N, ...).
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
        self._seeds = list(seeds)
        self._rngs = [np.random.default_rng(s) for s in self._seeds]
        self._ready = False

    @property
    def max_steps(self) -> int:
        """Step limit of an episode (truncation)."""
        return self.sim.max_steps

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

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32], npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict
    ]:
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
