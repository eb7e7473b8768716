"""PPO (clipped surrogate, GAE) over the batched colon environment, with Lagrangian PPO as one hook.

Paper: Schulman et al., "Proximal Policy Optimization Algorithms", 2017; GAE: Schulman et al. 2016.
The loss code follows CleanRL's ``ppo.py`` (one named quantity per line). Every piece is importable:
``collect_rollout``, ``compute_gae``, ``normalize``, ``clipped_surrogate_loss``, ``value_loss``, ``ppo_loss``,
``ppo_update`` and the whole loop ``learn``: one loop for ``train`` (one member, ``SoloKernel``) and
``population.train_population`` (K stacked members, ``PopulationKernel``), so that curves, seeding
(``seeded_agent``), the L-PPO hook and the certify hooks are written once.

Lagrangian PPO is PPO with one difference, the ``advantages`` handed to ``ppo_update``:
PPO uses ``normalize(A_r)``; L-PPO first updates the multiplier from the rollout's mean episodic cost and
uses ``(normalize(A_r) - lambda * centre(A_c)) / (1 + lambda)`` (``colonverify.train.lagrangian``); the cost
critic is trained next to the reward critic inside the same ``ppo_update``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from colonverify.train.config import ALGOS, PPOConfig, TrainConfig
from colonverify.train.lagrangian import Lagrange, lagrangian_advantages
from colonverify.train.policy import ActorCritic


@dataclass
class Rollout:
    """``num_steps`` transitions of every tip of K members (K = 1 for ``collect_rollout``, K for a
    population); tensors are (T, K, N) unless noted, the episode lists one per member.

    ``dones[t]`` is True when the episode of a tip ended at step t (terminated or truncated), so that the
    value of the next observation is not bootstrapped across it. On truncation ``rewards[t]`` and
    ``costs[t]`` already include ``gamma * V(final_obs)`` (resp. ``V_c``): a time limit is not terminal.
    """

    obs: torch.Tensor
    """(T, K, N, 16) observations the actions were taken in."""
    actions: torch.Tensor
    """Sampled actions (long)."""
    logprobs: torch.Tensor
    """log pi_old(a|s) at sampling time."""
    rewards: torch.Tensor
    """Rewards (plus the truncation bootstrap)."""
    costs: torch.Tensor
    """Costs: 1 per wall-contact step (plus the truncation bootstrap)."""
    dones: torch.Tensor
    """Float 1.0 where the episode ended at this step."""
    values: torch.Tensor
    """V(s_t) at sampling time."""
    cost_values: torch.Tensor
    """V_c(s_t) at sampling time (zeros without a cost critic)."""
    next_obs: torch.Tensor
    """(K, N, 16) observation after the last step (the start of the next rollout)."""
    next_value: torch.Tensor
    """(K, N) V(next_obs)."""
    next_cost_value: torch.Tensor
    """(K, N) V_c(next_obs)."""
    episode_returns: list[list[float]] = field(default_factory=list)
    """Per member: undiscounted returns of the episodes that ended during the rollout."""
    episode_costs: list[list[float]] = field(default_factory=list)
    """Per member: episodic costs (contact steps) of those episodes."""
    episode_success: list[list[bool]] = field(default_factory=list)
    """Per member: whether each of those episodes reached the colon end."""
    env_seconds: float = 0.0
    """Wall time spent inside ``env.step``."""


def collect_rollout(
    env: Any,
    agent: ActorCritic,
    obs: torch.Tensor,
    num_steps: int,
    gamma: float,
    generator: torch.Generator,
) -> Rollout:
    """Step ``env`` (``ColonNavVectorEnv``, same-step auto-reset) ``num_steps`` times from ``obs`` (N, 16);
    the rollout of one member (K = 1)."""
    n = env.num_envs
    shape = (num_steps, n)
    buf_obs = torch.zeros((num_steps, n, obs.shape[-1]))
    actions = torch.zeros(shape, dtype=torch.long)
    logprobs, rewards, costs, dones, values, cost_values = (torch.zeros(shape) for _ in range(6))
    episode_returns, episode_costs, episode_success = [], [], []
    env_seconds = 0.0
    with torch.inference_mode():
        for t in range(num_steps):
            buf_obs[t] = obs
            action, logprob = agent.act(obs, generator)
            values[t] = agent.value(obs)
            cost_values[t] = agent.cost_value(obs)
            actions[t] = action
            logprobs[t] = logprob
            t0 = time.perf_counter()
            next_obs, reward, terminated, truncated, info = env.step(action.numpy())
            env_seconds += time.perf_counter() - t0
            reward = torch.from_numpy(reward).float()
            cost = torch.from_numpy(info["cost"]).float()
            cut = truncated & ~terminated
            if cut.any():  # bootstrap through the time limit from the old episode's last observation
                final = torch.from_numpy(info["final_obs"][cut])
                idx = torch.from_numpy(np.flatnonzero(cut))
                reward[idx] += gamma * agent.value(final)
                cost[idx] += gamma * agent.cost_value(final)
            rewards[t] = reward
            costs[t] = cost
            done = terminated | truncated
            dones[t] = torch.from_numpy(done).float()
            for i in np.flatnonzero(done):
                episode_returns.append(float(info["episode_return"][i]))
                episode_costs.append(float(info["episode_cost"][i]))
                episode_success.append(bool(info["episode_success"][i]))
            obs = torch.from_numpy(next_obs)
        tail = (obs, agent.value(obs), agent.cost_value(obs))
    return Rollout(
        *(x.unsqueeze(1) for x in (buf_obs, actions, logprobs, rewards, costs, dones, values, cost_values)),
        *(x.unsqueeze(0) for x in tail),
        [episode_returns],
        [episode_costs],
        [episode_success],
        env_seconds,
    )


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Generalised advantage estimates and value targets, both (T, N).

    :math:`\delta_t = r_t + \gamma (1 - d_t) V_{t+1} - V_t`,
    :math:`A_t = \delta_t + \gamma \lambda (1 - d_t) A_{t+1}` (with :math:`V_T` = ``next_value``,
    :math:`A_T = 0`), returns :math:`A_t + V_t`. ``dones[t]`` = the episode ended at step t.
    """
    num_steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last_gae = torch.zeros_like(next_value)
    for t in reversed(range(num_steps)):
        next_v = next_value if t == num_steps - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * not_done - values[t]
        last_gae = delta + gamma * gae_lambda * not_done * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


def _mean(x: torch.Tensor, dim: int | None) -> torch.Tensor:
    return x.mean() if dim is None else x.mean(dim)


def normalize(x: torch.Tensor, eps: float = 1e-8, dim: int | None = None) -> torch.Tensor:
    """(x - mean) / (std + eps), over all of ``x`` or along ``dim`` (population: one row per member)."""
    if dim is None:
        return (x - x.mean()) / (x.std() + eps)
    return (x - x.mean(dim, keepdim=True)) / (x.std(dim, keepdim=True) + eps)


def clipped_surrogate_loss(
    newlogprob: torch.Tensor,
    oldlogprob: torch.Tensor,
    advantages: torch.Tensor,
    clip_coef: float,
    dim: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PPO's clipped loss ``mean(max(-A r, -A clip(r, 1-eps, 1+eps)))``; also approx-KL, clip fraction.

    The means are over everything, or along ``dim`` (one loss per population member).
    """
    logratio = newlogprob - oldlogprob
    ratio = logratio.exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1 - clip_coef, 1 + clip_coef)
    pg_loss = _mean(torch.max(pg_loss1, pg_loss2), dim)
    with torch.no_grad():
        approx_kl = _mean((ratio - 1) - logratio, dim)  # the unbiased low-variance estimator (Schulman's k3)
        clipfrac = _mean(((ratio - 1.0).abs() > clip_coef).float(), dim)
    return pg_loss, approx_kl, clipfrac


def value_loss(newvalue: torch.Tensor, returns: torch.Tensor, dim: int | None = None) -> torch.Tensor:
    """0.5 * mean((V(s) - G)^2) (over everything, or along ``dim``)."""
    return 0.5 * _mean((newvalue - returns) ** 2, dim)


def explained_variance(values: np.ndarray, returns: np.ndarray) -> float | None:
    """CleanRL's ``1 - Var[G - V] / Var[G]`` of the rollout's value predictions (None when Var[G] = 0)."""
    var_y = float(np.var(returns))
    return None if var_y == 0 else float(1.0 - np.var(returns - values) / var_y)


DIAGNOSTICS = (
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
    "sps",
)
"""CleanRL's training diagnostics, one value per update in the curves of ``train`` and ``train_population``:
the first five are means over every minibatch the update took (``value_loss`` includes the cost critic's),
``explained_variance`` is that of the rollout's reward values, ``sps`` env steps per training second."""


@dataclass
class Batch:
    """A flattened rollout ready for ``ppo_update``; every tensor has the batch as first dimension."""

    obs: torch.Tensor
    """(B, 16) observations."""
    actions: torch.Tensor
    """(B,) actions."""
    logprobs: torch.Tensor
    """(B,) log pi_old(a|s)."""
    advantages: torch.Tensor
    """(B,) the advantages of the policy loss (already normalised / combined)."""
    returns: torch.Tensor
    """(B,) reward value targets."""
    cost_returns: torch.Tensor | None = None
    """(B,) cost value targets (L-PPO), or None."""

    def take(self, idx: torch.Tensor) -> Batch:
        """The rows ``idx`` (a minibatch)."""
        fields = (self.obs, self.actions, self.logprobs, self.advantages, self.returns, self.cost_returns)
        return Batch(*(None if x is None else x[idx] for x in fields))


@dataclass
class PopulationBatch:
    """K members' batches, (K, B, ...), each member's rows in ``Batch``'s (t-major) order."""

    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    cost_returns: torch.Tensor | None = None

    def permuted(self, order: torch.Tensor) -> PopulationBatch:
        """Member k's rows in the order ``order[k]`` (K, B)."""
        obs_idx = order.unsqueeze(-1).expand(*order.shape, self.obs.shape[-1])
        return PopulationBatch(
            self.obs.gather(1, obs_idx),
            *(
                None if x is None else x.gather(1, order)
                for x in (self.actions, self.logprobs, self.advantages, self.returns, self.cost_returns)
            ),
        )

    def rows(self, a: int, b: int, start: int, stop: int) -> PopulationBatch:
        """Members ``a..b-1``, rows ``start..stop-1`` (views)."""
        return PopulationBatch(
            *(
                None if x is None else x[a:b, start:stop]
                for x in (
                    self.obs,
                    self.actions,
                    self.logprobs,
                    self.advantages,
                    self.returns,
                    self.cost_returns,
                )
            )
        )

    def member(self, k: int) -> Batch:
        """Member k's batch (views)."""
        return Batch(
            self.obs[k],
            self.actions[k],
            self.logprobs[k],
            self.advantages[k],
            self.returns[k],
            None if self.cost_returns is None else self.cost_returns[k],
        )


def members_first(x: torch.Tensor) -> torch.Tensor:
    """(T, K, N, ...) -> (K, T * N, ...), each member's rows in ``Batch``'s (t-major) order."""
    return x.transpose(0, 1).reshape(x.shape[1], x.shape[0] * x.shape[2], *x.shape[3:])


def ppo_loss(
    agent: Any, mb: Batch | PopulationBatch, cfg: PPOConfig, dim: int | None = None
) -> tuple[torch.Tensor, ...]:
    """The PPO loss of a minibatch (``agent``: an ``ActorCritic`` on a ``Batch``, or a stacked one on a
    ``PopulationBatch`` with ``dim=1``, one loss per member): ``(loss, pg_loss, v_loss, entropy_loss,
    approx_kl, clipfrac)``; ``v_loss`` includes the cost critic's when the batch has cost returns."""
    newlogprob, entropy = agent.evaluate(mb.obs, mb.actions)
    pg_loss, approx_kl, clipfrac = clipped_surrogate_loss(
        newlogprob, mb.logprobs, mb.advantages, cfg.clip_coef, dim
    )
    v_loss = value_loss(agent.value(mb.obs), mb.returns, dim)
    if mb.cost_returns is not None:
        v_loss = v_loss + value_loss(agent.cost_value(mb.obs), mb.cost_returns, dim)
    entropy_loss = _mean(entropy, dim)
    loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss
    return loss, pg_loss, v_loss, entropy_loss, approx_kl, clipfrac


def ppo_update(
    agent: ActorCritic,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    cfg: PPOConfig,
    generator: torch.Generator,
    extra_loss: Callable[[], torch.Tensor] | None = None,
) -> dict[str, float]:
    """``update_epochs`` passes of minibatch SGD on the PPO loss; returns the last minibatch's statistics
    (``pg_loss``, ``v_loss``, ``entropy``, ``approx_kl``, ``clipfrac``, ``epochs``) and the means over every
    minibatch (``policy_loss``, ``value_loss``, ``entropy_mean``, ``approx_kl_mean``, ``clip_fraction``).

    ``extra_loss()`` (the property loss of ``train --certify``) is added to every minibatch's loss.
    """
    batch_size = batch.obs.shape[0]
    minibatch_size = max(1, batch_size // cfg.num_minibatches)
    stats: dict[str, float] = {}
    sums = {"policy_loss": 0.0, "value_loss": 0.0, "entropy_mean": 0.0, "approx_kl_mean": 0.0}
    sums["clip_fraction"] = 0.0
    n_minibatches = 0
    for _epoch in range(cfg.update_epochs):
        order = torch.randperm(batch_size, generator=generator)
        for start in range(0, batch_size, minibatch_size):
            mb = batch.take(order[start : start + minibatch_size])
            loss, pg_loss, v_loss, entropy_loss, approx_kl, clipfrac = ppo_loss(agent, mb, cfg)
            if extra_loss is not None:
                loss = loss + extra_loss()

            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            optimizer.step()
            n_minibatches += 1
            sums["policy_loss"] += pg_loss.item()
            sums["value_loss"] += v_loss.item()
            sums["entropy_mean"] += entropy_loss.item()
            sums["approx_kl_mean"] += float(approx_kl)
            sums["clip_fraction"] += float(clipfrac)
        stats = {
            "pg_loss": pg_loss.item(),
            "v_loss": v_loss.item(),
            "entropy": entropy_loss.item(),
            "approx_kl": float(approx_kl),
            "clipfrac": float(clipfrac),
            "epochs": float(_epoch + 1),
        }
        if cfg.target_kl is not None and float(approx_kl) > cfg.target_kl:
            break
    stats.update({k: v / max(1, n_minibatches) for k, v in sums.items()})
    return stats


@dataclass
class TrainResult:
    """What ``train`` returns: the trained agent, the learning curve and timings."""

    agent: ActorCritic
    """The trained actor-critic (deploy ``agent.actor`` with argmax)."""
    env_steps: int
    """Transitions collected."""
    wall_time_s: float
    """Training wall time (periodic evaluations excluded)."""
    env_time_s: float
    """Part of it spent in the simulator."""
    curve: dict[str, list[Any]]
    """Per update: ``update``, ``env_steps``, ``return``, ``cost``, ``success`` (mean over the episodes that
    ended in that rollout, carried forward when none did; None before the first), ``lambda`` and, with
    ``eval_every``, ``eval_success`` (greedy success or None); ``wall_s``: training time so far (evaluations
    excluded; not written to the sidecar, which must be identical for identical runs); and the
    ``DIAGNOSTICS`` (``sps`` is a timing too)."""
    property_loss: Any = None
    """The ``PropertyLoss`` (with its counterexample buffer) of ``train --certify`` runs, else None."""


LIVE_KEYS = ("return", "cost", "success", "lambda")
"""The curve keys a running learner reports after each update (``live_metrics``): the latest mean episodic
return, cost and success rate (episodes that reached the end / episodes that ended in the rollouts so
far, carried forward) and the Lagrange multiplier."""


def live_metrics(curve: dict[str, list[Any]]) -> dict[str, float | None]:
    """The newest value of each ``LIVE_KEYS`` entry of a learning curve (None before the first update)."""
    return {key: (curve[key][-1] if curve[key] else None) for key in LIVE_KEYS}


ProgressFn = Callable[[int, int, dict[str, float | None]], None]
"""``progress(done, total, metrics)``: env steps so far, of the run, and ``live_metrics`` of the curve."""


def seeded_agent(config: TrainConfig, seed: int) -> tuple[ActorCritic, torch.Generator]:
    """A run's seeding, written once: the global torch and numpy seeds, the initial actor-critic drawn from
    them, and the run's own generator (action sampling, minibatch permutations)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    agent = ActorCritic(config.hidden, cost_critic=config.algo == "lppo", n_inputs=config.n_inputs)
    return agent, torch.Generator().manual_seed(seed)


def rollout_budget(config: TrainConfig) -> tuple[int, int, int]:
    """Steps per tip per rollout, transitions per update and updates of a run: ``total_timesteps`` rounded
    down to whole rollouts. A budget below one rollout (smoke tests) shortens the rollout instead of
    overshooting the budget."""
    cfg = config.ppo
    num_steps = min(cfg.num_steps, max(1, config.total_timesteps // cfg.num_envs))
    batch_size = cfg.num_envs * num_steps
    return num_steps, batch_size, max(1, config.total_timesteps // batch_size)


class Kernel(Protocol):
    """What the learner loop (``learn``) asks of a learner of K members: ``SoloKernel`` (one ``ActorCritic``,
    ``collect_rollout`` and ``ppo_update``) or ``population.PopulationKernel`` (K stacked members).

    Everything else of a run, the advantages (L-PPO's included), the multipliers, the property loss's
    schedule, the curves, evaluation and progress, is the loop's, the same for both."""

    def set_learning_rate(self, lr: float) -> None:
        """The optimiser's learning rate for the next update (every member's)."""

    def collect(self, num_steps: int, gamma: float) -> Rollout:
        """Step the environment ``num_steps`` times from where the previous rollout stopped."""

    def update(self, batch: PopulationBatch, extras: Sequence[Any | None]) -> list[dict[str, float]]:
        """``ppo_update`` of every member on its batch (``extras[k]``: member k's ``property_term`` or None);
        one statistics dict per member."""

    def agent(self, k: int) -> ActorCritic:
        """Member k as an ``ActorCritic`` (the falsifier, greedy evaluation and the result)."""

    def property_term(self, k: int, prop_loss: Any) -> Any:
        """``prop_loss.loss`` of member k's actor, as ``update``'s ``extras`` take it."""


class SoloKernel:
    """``train``'s learner: one ``ActorCritic``, ``torch.optim.Adam``, a ``ColonNavVectorEnv``."""

    def __init__(
        self,
        config: TrainConfig,
        seeds: Sequence[int],
        agents: Sequence[ActorCritic],
        generators: Sequence[torch.Generator],
    ) -> None:
        from colonverify.env.vector import ColonNavVectorEnv

        (self.agent_,), (self.generator,) = agents, generators
        self.optimizer = torch.optim.Adam(self.agent_.parameters(), lr=config.ppo.learning_rate, eps=1e-5)
        (seed,) = seeds
        self.env = ColonNavVectorEnv(
            config.ppo.num_envs, colon=config.colon, seed=seed, config=config.env_config()
        )
        self.obs = torch.from_numpy(self.env.reset(seed=seed)[0])
        self.cfg = config.ppo

    def set_learning_rate(self, lr: float) -> None:
        self.optimizer.param_groups[0]["lr"] = lr

    def collect(self, num_steps: int, gamma: float) -> Rollout:
        ro = collect_rollout(self.env, self.agent_, self.obs, num_steps, gamma, self.generator)
        self.obs = ro.next_obs[0]
        return ro

    def update(self, batch: PopulationBatch, extras: Sequence[Any | None]) -> list[dict[str, float]]:
        return [ppo_update(self.agent_, self.optimizer, batch.member(0), self.cfg, self.generator, extras[0])]

    def agent(self, k: int) -> ActorCritic:
        return self.agent_

    def property_term(self, k: int, prop_loss: Any) -> Callable[[], torch.Tensor]:
        return lambda: prop_loss.loss(self.agent_.actor)[0]


CURVE_KEYS = (
    "update",
    "env_steps",
    "return",
    "cost",
    "success",
    "lambda",
    "eval_success",
    "property_violation",
    "wall_s",
    *DIAGNOSTICS,
)
"""The keys of a learning curve (``TrainResult.curve``), in order."""

KernelFactory = Callable[[TrainConfig, list[int], list[ActorCritic], list[torch.Generator]], Kernel]
"""``make_kernel(config, seeds, agents, generators)``: the kernel of a run's members, seeded."""


def learn(
    configs: Sequence[TrainConfig],
    make_kernel: KernelFactory,
    progress: Callable[[int, int, list[dict[str, float | None]]], None] | None = None,
) -> list[TrainResult]:
    """The learner loop, one for ``train`` (one member) and ``train_population`` (K): ``configs`` differ in
    ``seed`` only; ``make_kernel(config, seeds, agents, generators)`` builds what steps and updates the
    members. Per update: learning rate, rollout, advantages (``_batch``: GAE, L-PPO), the property loss past
    its warm-up, the update, the curves, the periodic greedy evaluation, ``progress``. Timings are each
    member's share of the loop's (the time / K), evaluations excluded.
    """
    config = configs[0]
    if config.algo not in ALGOS:
        raise ValueError(f"unknown algo {config.algo!r}")
    seeds = [c.seed for c in configs]
    k_ = len(seeds)
    torch.set_num_threads(config.torch_threads)
    cfg = config.ppo
    agents, generators = zip(*(seeded_agent(config, s) for s in seeds))
    lagranges = [Lagrange(config.lagrange) for _ in seeds] if config.algo == "lppo" else None
    prop_losses, prop_rngs = _property_losses(config, seeds)
    kernel = make_kernel(config, seeds, list(agents), list(generators))

    num_steps, batch_size, num_updates = rollout_budget(config)
    curves: list[dict[str, list[Any]]] = [{key: [] for key in CURVE_KEYS} for _ in seeds]
    lasts: list[dict[str, float | None]] = [{"return": None, "cost": None, "success": None} for _ in seeds]
    env_time = eval_time = 0.0
    t_start = time.perf_counter()
    for update in range(1, num_updates + 1):
        if cfg.anneal_lr:
            kernel.set_learning_rate(cfg.learning_rate * (1.0 - (update - 1.0) / num_updates))
        ro = kernel.collect(num_steps, cfg.gamma)
        env_time += ro.env_seconds
        for k in range(k_):
            if ro.episode_returns[k]:
                lasts[k] = {
                    "return": float(np.mean(ro.episode_returns[k])),
                    "cost": float(np.mean(ro.episode_costs[k])),
                    "success": float(np.mean(ro.episode_success[k])),
                }

        batch, ret_r = _batch(ro, cfg, lagranges)
        extras: list[Any] = [None] * k_
        if prop_losses is not None and update > config.certify.warmup * num_updates:
            for k, p in enumerate(prop_losses):
                if update % config.certify.falsify_every == 0:
                    p.falsify(kernel.agent(k).actor, prop_rngs[k])
                extras[k] = kernel.property_term(k, p)

        stats = kernel.update(batch, extras)
        if prop_losses is not None and extras[0] is not None:
            for p in prop_losses:
                p.update_multiplier()

        wall_share = (time.perf_counter() - t_start - eval_time) / k_
        values_np, returns_np = ro.values.cpu().numpy(), ret_r.cpu().numpy()
        evals: list[float | None] = [None] * k_
        if config.eval_every and (update % config.eval_every == 0 or update == num_updates):
            t0 = time.perf_counter()
            evals = [_greedy(kernel.agent(k), config) for k in range(k_)]
            eval_time += time.perf_counter() - t0
        for k, c in enumerate(curves):
            c["update"].append(update)
            c["env_steps"].append(update * batch_size)
            for key in ("return", "cost", "success"):
                c[key].append(lasts[k][key])
            c["lambda"].append(lagranges[k].lambda_ if lagranges is not None else 0.0)
            c["property_violation"].append(prop_losses[k].last_violation if prop_losses is not None else None)
            c["wall_s"].append(wall_share)
            _record_update(c, stats[k], values_np[:, k], returns_np[:, k])
            c["sps"].append(update * batch_size / max(wall_share, 1e-9))
            c["eval_success"].append(evals[k])
        if progress is not None:
            progress(update * batch_size, num_updates * batch_size, [live_metrics(c) for c in curves])
    wall = time.perf_counter() - t_start - eval_time
    return [
        TrainResult(
            kernel.agent(k),
            num_updates * batch_size,
            wall / k_,
            env_time / k_,
            curves[k],
            prop_losses[k] if prop_losses is not None else None,
        )
        for k in range(k_)
    ]


def _property_losses(config: TrainConfig, seeds: Sequence[int]) -> tuple[list[Any] | None, list[Any]]:
    """Each member's property loss and falsifier stream for ``--certify`` (none without it): their own
    random streams, so PPO's are the same with and without it."""
    if config.certify is None:
        return None, []
    from colonverify.train.certify import PropertyLoss

    props = config.property_list()
    losses = [PropertyLoss(props, config.certify, torch.Generator().manual_seed(s + 7919)) for s in seeds]
    return losses, [np.random.default_rng(s + 7919) for s in seeds]


def _greedy(agent: ActorCritic, config: TrainConfig) -> float:
    """The periodic greedy evaluation of one member (its success rate)."""
    return greedy_success(agent, config.colon, config.eval_every_episodes, config.eval_seed)


def _batch(ro: Rollout, cfg: Any, lagranges: list[Lagrange] | None) -> tuple[PopulationBatch, torch.Tensor]:
    """One rollout as the update's batch: each member's GAE advantages (normalised), and for L-PPO its
    multiplier's update and the combined advantage (the one L-PPO hook); also the reward returns."""
    adv_r, ret_r = compute_gae(ro.rewards, ro.values, ro.dones, ro.next_value, cfg.gamma, cfg.gae_lambda)
    advantages = members_first(adv_r)  # (K, B): one row per member, reduced along the row
    if cfg.norm_adv:
        advantages = normalize(advantages, dim=1)
    cost_returns = None
    if lagranges is not None:  # multiplier, then the combined advantage
        adv_c, ret_c = compute_gae(
            ro.costs, ro.cost_values, ro.dones, ro.next_cost_value, cfg.gamma, cfg.gae_lambda
        )
        adv_c = members_first(adv_c)
        centred = adv_c - adv_c.mean(1, keepdim=True)
        for k, lag in enumerate(lagranges):
            if ro.episode_costs[k]:
                lag.update(float(np.mean(ro.episode_costs[k])))
        lambdas = [lag.lambda_ for lag in lagranges]  # each member's own, applied to its own row
        advantages = torch.stack([lagrangian_advantages(*row) for row in zip(advantages, centred, lambdas)])
        cost_returns = members_first(ret_c)
    batch = PopulationBatch(
        obs=members_first(ro.obs),
        actions=members_first(ro.actions),
        logprobs=members_first(ro.logprobs),
        advantages=advantages,
        returns=members_first(ret_r),
        cost_returns=cost_returns,
    )
    return batch, ret_r


def _record_update(curve: dict[str, list[Any]], stats: dict[str, Any], values: Any, returns: Any) -> None:
    """Append one member's update diagnostics (losses, entropy, KL, clipping, explained variance)."""
    curve["policy_loss"].append(stats["policy_loss"])
    curve["value_loss"].append(stats["value_loss"])
    curve["entropy"].append(stats["entropy_mean"])
    curve["approx_kl"].append(stats["approx_kl_mean"])
    curve["clip_fraction"].append(stats["clip_fraction"])
    curve["explained_variance"].append(
        explained_variance(np.ascontiguousarray(values), np.ascontiguousarray(returns))
    )


def train(config: TrainConfig, progress: ProgressFn | None = None) -> TrainResult:
    """Train one PPO / L-PPO policy; ``progress(done, total, live_metrics(curve))`` is called after each
    update. ``learn`` with one member and ``SoloKernel``."""

    def solo_progress(done: int, total: int, metrics: list[dict[str, float | None]]) -> None:
        if progress is not None:
            progress(done, total, metrics[0])

    return learn([config], SoloKernel, solo_progress)[0]


def greedy_success(agent: ActorCritic, colon: str, episodes: int, seed: int) -> float:
    """Success rate of the argmax policy of ``agent`` (torch forward, no export), on the grid its input
    size implies."""
    from colonverify.env.baselines import evaluate_policy
    from colonverify.env.config import EnvConfig
    from colonverify.observation import grid_side

    env_config = EnvConfig(grid=grid_side(agent.actor[0].in_features) or 0)

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return agent.greedy(torch.from_numpy(np.asarray(obs, dtype=np.float32))).numpy()

    return float(
        evaluate_policy(policy, colon, episodes=episodes, seed=seed, config=env_config)["success_rate"]
    )


def finite_or_none(x: float | None) -> float | None:
    """JSON-safe float: None for None / NaN / inf."""
    return None if x is None or not math.isfinite(x) else float(x)
