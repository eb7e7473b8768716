"""PPO (clipped surrogate, GAE) over the batched colon environment, with Lagrangian PPO as one hook.

Paper: Schulman et al. 2017; GAE: Schulman et al. 2016; the loss code follows CleanRL's ``ppo.py``. ``learn``
is the one loop of ``train`` and ``population.train_population``; L-PPO differs from PPO only in the
advantages handed to the update (``colonverify.train.lagrangian``) and a cost critic.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from colonverify.env.baselines import evaluate_policy
from colonverify.env.config import EnvConfig
from colonverify.env.population import PopulationVectorEnv
from colonverify.train.config import ALGOS, PPOConfig, TrainConfig, rollout_budget
from colonverify.train.lagrangian import Lagrange, lagrangian_advantages
from colonverify.train.policy import ActorCritic

EPISODE_KEYS = ("return", "cost", "success")
"""What a rollout reports of each episode that ended in it (``info["episode_return"]`` ...)."""


@dataclass
class Rollout:
    """``num_steps`` transitions of K members' N tips: tensors (T, K, N) unless noted, lists one per member.

    ``dones[t]``: the tip's episode ended at step t (no bootstrap across it). On truncation ``rewards[t]``
    and ``costs[t]`` already include ``gamma * V(final_obs)`` (resp. ``V_c``): a time limit is not terminal.
    """

    obs: torch.Tensor  # (T, K, N, C) the observations the actions were taken in
    actions: torch.Tensor  # long
    logprobs: torch.Tensor  # log pi_old(a|s)
    rewards: torch.Tensor
    costs: torch.Tensor  # 1 per wall-contact step
    dones: torch.Tensor  # 1.0 where the episode ended
    values: torch.Tensor  # V(s_t) at sampling time
    cost_values: torch.Tensor  # V_c(s_t) (zeros without a cost critic)
    next_value: torch.Tensor  # (K, N) of the observations after the last step
    next_cost_value: torch.Tensor  # (K, N)
    episodes: list[dict[str, float] | None]  # per member: the ``EPISODE_KEYS`` means of the episodes that
    # ended during the rollout (None: none did)
    env_seconds: float  # wall time inside env.step


class Members(Protocol):
    """K members' ``(V, V_c)`` on (K, N, C) observations, and member k's alone on (B, C) rows (V_c zeros
    without a cost critic)."""

    def critics(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    def member_critics(self, k: int, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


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


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(x - mean) / (std + eps) along the last axis (a population: one row per member)."""
    return (x - x.mean(-1, keepdim=True)) / (x.std(-1, keepdim=True) + eps)


def clipped_surrogate_loss(
    newlogprob: torch.Tensor, oldlogprob: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PPO's clipped loss ``mean(max(-A r, -A clip(r, 1-eps, 1+eps)))``; also approx-KL, clip fraction.

    The means are along the last axis (a population: one loss per member).
    """
    logratio = newlogprob - oldlogprob
    ratio = logratio.exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1 - clip_coef, 1 + clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean(-1)
    with torch.no_grad():
        approx_kl = ((ratio - 1) - logratio).mean(-1)  # the unbiased low-variance estimator (Schulman's k3)
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean(-1)
    return pg_loss, approx_kl, clipfrac


def value_loss(newvalue: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """0.5 * mean((V(s) - G)^2) along the last axis."""
    return 0.5 * ((newvalue - returns) ** 2).mean(-1)


def explained_variance(values: np.ndarray, returns: np.ndarray) -> float | None:
    """CleanRL's ``1 - Var[G - V] / Var[G]`` of the rollout's value predictions (None when Var[G] = 0)."""
    values, returns = np.ascontiguousarray(values), np.ascontiguousarray(returns)  # a member's column
    var_y = float(np.var(returns))
    return None if var_y == 0 else float(1.0 - np.var(returns - values) / var_y)


UPDATE_STATS = ("policy_loss", "value_loss", "entropy_mean", "approx_kl_mean", "clip_fraction")
"""The means over its minibatches that an update returns (with ``epochs``)."""

LOSS_DIAGNOSTICS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
"""The ``UPDATE_STATS`` as the curve names them (``value_loss`` includes the cost critic's)."""

DIAGNOSTICS = (*LOSS_DIAGNOSTICS, "explained_variance", "sps")
"""CleanRL's diagnostics, one value per update in the curve: ``explained_variance`` of the reward values,
``sps`` env steps per training second."""


@dataclass
class Batch:
    """A flattened rollout for the update: (B, ...) rows of one member or (K, B, ...) of K, each member's
    rows in t-major order; ``advantages`` already normalised / combined, ``cost_returns`` for L-PPO only."""

    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    cost_returns: torch.Tensor | None = None

    def _map(self, f: Callable[[torch.Tensor], torch.Tensor]) -> Batch:
        cost = None if self.cost_returns is None else f(self.cost_returns)
        return Batch(
            f(self.obs), f(self.actions), f(self.logprobs), f(self.advantages), f(self.returns), cost
        )

    def __getitem__(self, index: Any) -> Batch:
        """The same index into every tensor: ``batch[k]`` member k, ``batch[a:b, i:j]`` (views)."""
        return self._map(lambda x: x[index])

    def permuted(self, order: torch.Tensor) -> Batch:
        """Member k's rows in the order ``order[k]`` (K, B)."""
        obs_idx = order.unsqueeze(-1).expand(*order.shape, self.obs.shape[-1])
        return self._map(lambda x: x.gather(1, order if x.dim() == 2 else obs_idx))


def members_first(x: torch.Tensor) -> torch.Tensor:
    """(T, K, N, ...) -> (K, T * N, ...), each member's rows in t-major order."""
    return x.transpose(0, 1).reshape(x.shape[1], x.shape[0] * x.shape[2], *x.shape[3:])


def ppo_loss(agent: Any, mb: Batch, cfg: PPOConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The PPO loss of a minibatch (an ``ActorCritic`` on (B, ...) rows, or a stacked one on (K, B, ...):
    one loss per member) and its ``UPDATE_STATS`` on the last axis, detached; the value loss includes the
    cost critic's when the batch has cost returns."""
    newlogprob, entropy = agent.evaluate(mb.obs, mb.actions)
    pg_loss, approx_kl, clipfrac = clipped_surrogate_loss(
        newlogprob, mb.logprobs, mb.advantages, cfg.clip_coef
    )
    v_loss = value_loss(agent.value(mb.obs), mb.returns)
    if mb.cost_returns is not None:
        v_loss = v_loss + value_loss(agent.cost_value(mb.obs), mb.cost_returns)
    entropy_loss = entropy.mean(-1)
    loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss
    terms = (pg_loss.detach(), v_loss.detach(), entropy_loss.detach(), approx_kl, clipfrac)
    return loss, torch.stack(terms, dim=-1)


def sgd_epochs(
    batch: Batch,
    cfg: PPOConfig,
    generators: Sequence[torch.Generator],
    step: Callable[[Batch, list[bool]], torch.Tensor],
) -> list[dict[str, float]]:
    """``update_epochs`` passes of minibatch SGD over K members' rows of ``batch`` (K, B, ...), the one
    epoch loop of ``ppo_update`` and ``population.population_update``: member k has its own permutations
    and ``target_kl`` stop (then no more steps or permutations). ``step(minibatch, active)`` steps the
    active members and returns their (K, 5) ``UPDATE_STATS``; returns ``epochs`` and the stats' means over
    each member's minibatches."""
    k_, batch_size = batch.actions.shape
    minibatch_size = max(1, batch_size // cfg.num_minibatches)
    active = [True] * k_
    sums = torch.zeros((k_, len(UPDATE_STATS)), dtype=torch.float64)
    counts = torch.zeros(k_, dtype=torch.float64)
    epochs = [0] * k_
    for epoch in range(cfg.update_epochs):
        if not any(active):
            break
        same = torch.arange(batch_size)
        perms = [torch.randperm(batch_size, generator=g) if a else same for g, a in zip(generators, active)]
        shuffled = batch.permuted(torch.stack(perms).to(batch.obs.device))  # the minibatches are slices
        for start in range(0, batch_size, minibatch_size):
            last = step(shuffled[:, start : start + minibatch_size], active)
            live = torch.tensor(active)
            sums[live] += last.double()[live]
            counts[live] += 1
        epochs = [epoch + 1 if a else e for e, a in zip(epochs, active)]
        if cfg.target_kl is not None:
            active = [a and not kl > cfg.target_kl for a, kl in zip(active, last[:, 3].tolist())]
    means = (sums / counts.clamp(min=1)[:, None]).tolist()
    return [{"epochs": float(e), **dict(zip(UPDATE_STATS, m))} for e, m in zip(epochs, means)]


def ppo_update(
    agent: ActorCritic,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    cfg: PPOConfig,
    generator: torch.Generator,
    extra_loss: Callable[[], torch.Tensor] | None = None,
) -> dict[str, float]:
    """``sgd_epochs`` of one agent on its (B, ...) ``batch``: the PPO loss (plus ``extra_loss()``, the
    property loss of ``train --certify``), ``clip_grad_norm_``, ``optimizer.step()``."""

    def step(mb: Batch, active: list[bool]) -> torch.Tensor:
        loss, stats = ppo_loss(agent, mb[0], cfg)
        if extra_loss is not None:
            loss = loss + extra_loss()
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
        optimizer.step()
        return stats[None]

    return sgd_epochs(batch[None], cfg, [generator], step)[0]


@dataclass
class TrainResult:
    """What ``train`` returns. ``curve`` holds, per update, the ``CURVE_KEYS``: ``return``, ``cost`` and
    ``success`` are means over the episodes that ended in that rollout (carried forward; None before the
    first), ``eval_success`` the periodic greedy success, ``wall_s`` the training time so far."""

    agent: ActorCritic  # deploy ``agent.actor`` with argmax
    env_steps: int  # transitions collected
    wall_time_s: float  # training time (periodic evaluations excluded)
    env_time_s: float  # the part of it spent in the simulator
    curve: dict[str, list[Any]]
    property_loss: Any = None  # the ``PropertyLoss`` of ``train --certify`` runs


LIVE_KEYS = (*EPISODE_KEYS, "lambda")
"""The curve keys a running learner reports after each update (their newest values; None before any)."""

CURVE_KEYS = ("update", "env_steps", *LIVE_KEYS, "eval_success", "property_violation", "wall_s", *DIAGNOSTICS)
"""The keys of a learning curve (``TrainResult.curve``), in order."""

ProgressFn = Callable[[int, int, dict[str, float | None]], None]
"""``progress(done, total, metrics)``: env steps so far, of the run, and the newest ``LIVE_KEYS`` values."""


def seeded_agent(config: TrainConfig, seed: int) -> tuple[ActorCritic, torch.Generator]:
    """A run's seeding, written once: the torch and numpy seeds, the initial agent, the run's generator."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    agent = ActorCritic(config.hidden, cost_critic=config.algo == "lppo", n_inputs=config.n_inputs)
    return agent, torch.Generator().manual_seed(seed)


Sampler = Callable[[int, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""``act(t, obs)``: step t's actions (K, N) of a rollout on ``obs`` (K, N, C), and their log-probabilities."""


class Kernel(ABC):
    """What ``learn`` asks of a learner of K members (``SoloKernel``, ``population.PopulationKernel``) on
    one ``PopulationVectorEnv``; the advantages, multipliers, property-loss schedule, curves and evaluation
    are the loop's."""

    members: Members  # the critics of the rollouts

    def __init__(self, config: TrainConfig, seeds: Sequence[int], device: torch.device) -> None:
        self.cfg = config.ppo
        self.env = PopulationVectorEnv(
            seeds, self.cfg.num_envs, colon=config.colon, config=config.env_config()
        )
        self.obs = torch.from_numpy(self.env.reset(seeds=seeds)[0]).to(device)

    @abstractmethod
    def sampler(self, num_steps: int) -> Sampler:
        """The sampling of the next rollout, of ``num_steps`` steps."""

    @abstractmethod
    def update(self, batch: Batch, lr: float, prop_losses: Sequence[Any] | None) -> list[dict[str, float]]:
        """Update every member on its rows of ``batch`` at learning rate ``lr``, adding member k's
        ``prop_losses[k].loss`` of its actor to its PPO loss (``--certify``)."""

    @abstractmethod
    def agent(self, k: int) -> ActorCritic:
        """Member k as an ``ActorCritic``."""

    def collect(self, num_steps: int) -> Rollout:
        """Step the environment (same-step auto-reset) ``num_steps`` times from where the previous rollout
        stopped. Member k's time-limit bootstrap runs through its own layers on its own rows
        (``member_critics``), as a solo run computes it."""
        env, agent, obs = self.env, self.members, self.obs
        act, gamma = self.sampler(num_steps), self.cfg.gamma
        k_, n = env.num_members, env.num_envs
        dev = obs.device
        shape = (num_steps, k_, n)
        obs_buf = torch.zeros((*shape, obs.shape[-1]), device=dev)
        actions = torch.zeros(shape, dtype=torch.long, device=dev)
        logprobs, rewards, costs, dones, values, cost_values = (
            torch.zeros(shape, device=dev) for _ in range(6)
        )
        ended: list[list[list[float]]] = [[] for _ in range(k_)]  # per member, per episode: EPISODE_KEYS
        env_seconds = 0.0
        with torch.inference_mode():
            for t in range(num_steps):
                obs_buf[t] = obs
                actions[t], logprobs[t] = act(t, obs)
                values[t], cost_values[t] = agent.critics(obs)
                t0 = time.perf_counter()
                next_obs, reward, terminated, truncated, info = env.step(actions[t].cpu().numpy())
                env_seconds += time.perf_counter() - t0
                rewards[t] = torch.from_numpy(reward)
                costs[t] = torch.from_numpy(info["cost"])
                cut = truncated & ~terminated
                for k in map(int, np.flatnonzero(cut.any(axis=1))):
                    final = torch.from_numpy(info["final_obs"][k][cut[k]]).to(dev)
                    idx = torch.from_numpy(np.flatnonzero(cut[k])).to(dev)
                    final_value, final_cost_value = agent.member_critics(k, final)
                    rewards[t, k, idx] += gamma * final_value
                    costs[t, k, idx] += gamma * final_cost_value
                done = terminated | truncated
                dones[t] = torch.from_numpy(done)
                for k, i in zip(*np.nonzero(done)):
                    ended[k].append([float(info[f"episode_{key}"][k, i]) for key in EPISODE_KEYS])
                obs = torch.from_numpy(next_obs).to(dev)
            next_value, next_cost_value = agent.critics(obs)
        self.obs = obs
        episodes = [
            {key: float(np.mean(col)) for key, col in zip(EPISODE_KEYS, zip(*e))} if e else None
            for e in ended
        ]
        return Rollout(
            obs_buf, actions, logprobs, rewards, costs, dones, values, cost_values,
            next_value, next_cost_value, episodes, env_seconds,
        )  # fmt: skip


class SoloKernel(Kernel):
    """``train``'s learner: one ``ActorCritic``, ``torch.optim.Adam``, ``ppo_update``; it is also the
    ``Members`` of its rollouts (a population of one: (1, N, ...) tensors)."""

    def __init__(
        self,
        config: TrainConfig,
        seeds: Sequence[int],
        agents: Sequence[ActorCritic],
        generators: Sequence[torch.Generator],
    ) -> None:
        super().__init__(config, seeds, torch.device("cpu"))
        (self.agent_,), (self.generator,) = agents, generators
        self.optimizer = torch.optim.Adam(self.agent_.parameters(), lr=config.ppo.learning_rate, eps=1e-5)
        self.members = self

    def sampler(self, num_steps: int) -> Sampler:
        def act(t: int, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            action, logprob = self.agent_.act(obs[0], self.generator)
            return action[None], logprob[None]

        return act

    def critics(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        value, cost_value = self.member_critics(0, obs[0])
        return value[None], cost_value[None]

    def member_critics(self, k: int, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.agent_.value(obs), self.agent_.cost_value(obs)

    def update(self, batch: Batch, lr: float, prop_losses: Sequence[Any] | None) -> list[dict[str, float]]:
        self.optimizer.param_groups[0]["lr"] = lr
        extra = None if prop_losses is None else lambda: prop_losses[0].loss(self.agent_.actor)[0]
        return [ppo_update(self.agent_, self.optimizer, batch[0], self.cfg, self.generator, extra)]

    def agent(self, k: int) -> ActorCritic:
        return self.agent_


KernelFactory = Callable[[TrainConfig, list[int], list[ActorCritic], list[torch.Generator]], Kernel]
"""``make_kernel(config, seeds, agents, generators)``: the kernel of a run's members, seeded."""


def learn(
    configs: Sequence[TrainConfig],
    make_kernel: KernelFactory,
    progress: Callable[[int, int, list[dict[str, float | None]]], None] | None = None,
) -> list[TrainResult]:
    """The learner loop of ``train`` (one member) and ``train_population`` (K): ``configs`` differ in
    ``seed`` only. Timings are each member's share of the loop's (the time / K), evaluations excluded."""
    config = configs[0]
    if config.algo not in ALGOS:
        raise ValueError(f"unknown algo {config.algo!r}")
    seeds = [c.seed for c in configs]
    k_ = len(seeds)
    torch.set_num_threads(config.torch_threads)
    cfg, certify = config.ppo, config.certify
    agents, generators = zip(*(seeded_agent(config, s) for s in seeds))
    lagranges = [Lagrange(config.lagrange) for _ in seeds] if config.algo == "lppo" else None
    prop_losses, prop_rngs = _property_losses(config, seeds)
    kernel = make_kernel(config, seeds, list(agents), list(generators))

    num_steps, batch_size, num_updates = rollout_budget(config)
    curves: list[dict[str, list[Any]]] = [{key: [] for key in CURVE_KEYS} for _ in seeds]
    lasts: list[Mapping[str, float | None]] = [dict.fromkeys(EPISODE_KEYS) for _ in seeds]
    env_time = eval_time = 0.0
    t_start = time.perf_counter()
    for update in range(1, num_updates + 1):
        ro = kernel.collect(num_steps)
        env_time += ro.env_seconds
        lasts = [new or last for new, last in zip(ro.episodes, lasts)]  # else the last means carry forward

        batch, ret_r = _batch(ro, cfg, lagranges)
        props = None  # the property losses in play (after the warm-up)
        if prop_losses is not None and certify is not None and update > certify.warmup * num_updates:
            props = prop_losses
            if update % certify.falsify_every == 0:
                for k, p in enumerate(props):
                    p.falsify(kernel.agent(k).actor, prop_rngs[k])
        lr = cfg.learning_rate * (1.0 - (update - 1.0) / num_updates) if cfg.anneal_lr else cfg.learning_rate
        stats = kernel.update(batch, lr, props)
        for p in props or []:
            p.update_multiplier()

        wall_share = (time.perf_counter() - t_start - eval_time) / k_
        values_np, returns_np = ro.values.cpu().numpy(), ret_r.cpu().numpy()
        evals: list[float | None] = [None] * k_
        if config.eval_every and (update % config.eval_every == 0 or update == num_updates):
            t0 = time.perf_counter()
            evals = [_greedy(kernel.agent(k), config) for k in range(k_)]
            eval_time += time.perf_counter() - t0
        for k, c in enumerate(curves):
            row = {
                "update": update,
                "env_steps": update * batch_size,
                **lasts[k],
                "lambda": lagranges[k].lambda_ if lagranges is not None else 0.0,
                "eval_success": evals[k],
                "property_violation": prop_losses[k].last_violation if prop_losses is not None else None,
                "wall_s": wall_share,
                **dict(zip(LOSS_DIAGNOSTICS, (stats[k][key] for key in UPDATE_STATS))),
                "explained_variance": explained_variance(values_np[:, k], returns_np[:, k]),
                "sps": update * batch_size / max(wall_share, 1e-9),
            }
            for key in CURVE_KEYS:
                c[key].append(row[key])
        if progress is not None:
            live = [{key: c[key][-1] for key in LIVE_KEYS} for c in curves]
            progress(update * batch_size, num_updates * batch_size, live)
    wall = time.perf_counter() - t_start - eval_time
    return [
        TrainResult(kernel.agent(k), num_updates * batch_size, wall / k_, env_time / k_, curves[k], prop)
        for k, prop in enumerate(prop_losses or [None] * k_)
    ]


def _property_losses(config: TrainConfig, seeds: Sequence[int]) -> tuple[list[Any] | None, list[Any]]:
    """Each member's property loss and falsifier stream for ``--certify``, on random streams of their own."""
    if config.certify is None:
        return None, []
    from colonverify.train.certify import PropertyLoss

    props = config.property_list()
    losses = [PropertyLoss(props, config.certify, torch.Generator().manual_seed(s + 7919)) for s in seeds]
    return losses, [np.random.default_rng(s + 7919) for s in seeds]


def _batch(ro: Rollout, cfg: PPOConfig, lagranges: list[Lagrange] | None) -> tuple[Batch, torch.Tensor]:
    """One rollout as the update's (K, B) batch: each member's GAE advantages (normalised), and for L-PPO
    its multiplier's update and the combined advantage (the one L-PPO hook); also the reward returns."""
    adv_r, ret_r = compute_gae(ro.rewards, ro.values, ro.dones, ro.next_value, cfg.gamma, cfg.gae_lambda)
    advantages = members_first(adv_r)  # (K, B): one row per member, reduced along the row
    if cfg.norm_adv:
        advantages = normalize(advantages)
    cost_returns = None
    if lagranges is not None:  # multiplier, then the combined advantage
        adv_c, ret_c = compute_gae(
            ro.costs, ro.cost_values, ro.dones, ro.next_cost_value, cfg.gamma, cfg.gae_lambda
        )
        adv_c = members_first(adv_c)
        centred = adv_c - adv_c.mean(1, keepdim=True)
        for lag, episodes in zip(lagranges, ro.episodes):
            if episodes is not None:
                lag.update(episodes["cost"])
        lambdas = [lag.lambda_ for lag in lagranges]  # each member's own, applied to its own row
        advantages = torch.stack([lagrangian_advantages(*row) for row in zip(advantages, centred, lambdas)])
        cost_returns = members_first(ret_c)
    obs, actions, logprobs = (members_first(x) for x in (ro.obs, ro.actions, ro.logprobs))
    return Batch(obs, actions, logprobs, advantages, members_first(ret_r), cost_returns), ret_r


def _greedy(agent: ActorCritic, config: TrainConfig) -> float:
    """The periodic greedy evaluation of one member: the success rate of its argmax policy (torch forward,
    no export) on the run's grid."""

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return agent.greedy(torch.from_numpy(np.asarray(obs, dtype=np.float32))).numpy()

    episodes, seed = config.eval_every_episodes, config.eval_seed
    ev = evaluate_policy(
        policy, config.colon, episodes=episodes, seed=seed, config=EnvConfig(grid=config.grid)
    )
    return float(ev["success_rate"])


def train(config: TrainConfig, progress: ProgressFn | None = None) -> TrainResult:
    """Train one PPO / L-PPO policy (``learn`` with one member and ``SoloKernel``); ``progress(done, total,
    metrics)`` is called after each update."""

    solo = None if progress is None else lambda done, total, metrics: progress(done, total, metrics[0])
    return learn([config], SoloKernel, solo)[0]
