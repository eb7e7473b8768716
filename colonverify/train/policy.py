"""Actor and critics: ReLU MLPs on the brightness cells (``grid * grid`` inputs).

The actor (logits) is a plain ``nn.Sequential`` of ``Linear`` and ``ReLU``: it exports 1:1 to a Network.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from colonverify.observation import N_ACTIONS, N_CELLS


def mlp(sizes: tuple[int, ...], out_std: float) -> nn.Sequential:
    """``Linear, ReLU, ..., Linear`` with orthogonal init (gain sqrt 2; ``out_std`` on the last layer)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        last = i == len(sizes) - 2
        lin = nn.Linear(n_in, n_out)
        nn.init.orthogonal_(lin.weight, out_std if last else np.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Actor (logits over the five actions), reward critic and (``cost_critic``) a separate cost critic."""

    def __init__(
        self, hidden: tuple[int, ...] = (64, 64), cost_critic: bool = False, n_inputs: int = N_CELLS
    ) -> None:
        super().__init__()
        self.hidden = tuple(hidden)
        self.n_inputs = n_inputs
        self.actor = mlp((n_inputs, *hidden, N_ACTIONS), out_std=0.01)
        self.critic = mlp((n_inputs, *hidden, 1), out_std=1.0)
        self.cost_critic = mlp((n_inputs, *hidden, 1), out_std=1.0) if cost_critic else None

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (N,)."""
        return self.critic(obs).squeeze(-1)

    def cost_value(self, obs: torch.Tensor) -> torch.Tensor:
        """V_c(s), shape (N,); zeros when there is no cost critic."""
        if self.cost_critic is None:
            return torch.zeros(obs.shape[0], dtype=obs.dtype)
        return self.cost_critic(obs).squeeze(-1)

    def act(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions from softmax(logits): ``(actions (N,) long, log-probabilities (N,))``."""
        logp_all = torch.log_softmax(self.actor(obs), dim=-1)
        actions = torch.multinomial(logp_all.exp(), 1, generator=generator).squeeze(-1)
        return actions, logp_all.gather(-1, actions[:, None]).squeeze(-1)

    def evaluate(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a|s) (N,), entropy (N,))`` of given actions under the current actor."""
        logp_all = torch.log_softmax(self.actor(obs), dim=-1)
        entropy = -(logp_all.exp() * logp_all).sum(-1)
        return logp_all.gather(-1, actions[:, None]).squeeze(-1), entropy

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        """The deployed policy: argmax of the logits."""
        return self.actor(obs).argmax(-1)
