r"""The Lagrange multiplier of Lagrangian PPO, and the one advantage hook that turns PPO into L-PPO.

L-PPO solves :math:`\max_\pi J_r(\pi)` s.t. :math:`J_c(\pi) \le d` through the saddle point of
:math:`J_r - \lambda (J_c - d)`, :math:`\lambda \ge 0`, with the advantage
:math:`(A_r - \lambda A_c) / (1 + \lambda)` (OmniSafe ``ppo_lag.py``). With :math:`e = (J_c - d) / d`:
``normalized``: :math:`\lambda \leftarrow [\lambda + \eta e]_0^{\lambda_{max}}`; ``adam``: OmniSafe's Adam
step on :math:`-\lambda (J_c - d)`; ``pid`` (Stooke, Achiam, Abbeel, ICML 2020):
:math:`I \leftarrow [I + e]_0`,
:math:`\lambda = [K_p e + K_i I + K_d [\bar J_c - \bar J_c^{prev}]_0 / d]_0^{\lambda_{max}}` (:math:`\bar J_c`
a moving average of the cost).
"""

from __future__ import annotations

import torch

from colonverify.train.config import LAGRANGE_METHODS, LagrangeConfig


class Lagrange:
    """The multiplier lambda >= 0, updated from the mean episodic cost before each policy update."""

    def __init__(self, config: LagrangeConfig) -> None:
        if config.method not in LAGRANGE_METHODS:
            raise ValueError(f"unknown Lagrange method {config.method!r} (expected {LAGRANGE_METHODS})")
        if config.cost_limit <= 0:
            raise ValueError(f"cost_limit must be positive, got {config.cost_limit}")
        self.config = config
        self.lambda_ = float(config.lambda_init)
        self._integral = 0.0
        self._ema: float | None = None
        self._param = torch.nn.Parameter(torch.tensor(float(config.lambda_init)))
        self._adam = torch.optim.Adam([self._param], lr=config.lambda_lr)

    def update(self, mean_ep_cost: float) -> float:
        """Update lambda from the rollout's mean episodic cost J_c; return the new lambda."""
        cfg = self.config
        e = (mean_ep_cost - cfg.cost_limit) / cfg.cost_limit  # the relative constraint violation
        if cfg.method == "normalized":
            lam = self.lambda_ + cfg.lambda_lr * e
        elif cfg.method == "adam":
            self._adam.zero_grad()
            loss = -self._param * (mean_ep_cost - cfg.cost_limit)
            loss.backward()
            self._adam.step()
            lam = float(self._param.detach())
        else:
            self._integral = max(0.0, self._integral + e)
            prev = mean_ep_cost if self._ema is None else self._ema
            self._ema = cfg.d_ema * prev + (1.0 - cfg.d_ema) * mean_ep_cost
            rise = max(0.0, self._ema - prev) / cfg.cost_limit
            lam = cfg.kp * e + cfg.ki * self._integral + cfg.kd * rise
        self.lambda_ = min(max(lam, 0.0), cfg.lambda_max)
        with torch.no_grad():
            self._param.fill_(self.lambda_)
        return self.lambda_


def lagrangian_advantages(adv_r: torch.Tensor, adv_c: torch.Tensor, lambda_: float) -> torch.Tensor:
    """(A_r - lambda A_c) / (1 + lambda): the L-PPO surrogate advantage (A_c centred, not rescaled)."""
    return (adv_r - lambda_ * adv_c) / (1.0 + lambda_)
