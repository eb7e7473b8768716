"""Population training: K seeds of one PPO / L-PPO config trained as one batched computation.

Actors and critics are stacked (``StackedMLP``: ``weights[i]`` (K, out, in), one batched product per
layer), the K x N tips share one ``PopulationVectorEnv`` and the loop is ``ppo.learn``. No operation mixes
members and every random stream is drawn in ``train``'s order: on CPU with one torch thread member s is
bit-identical to ``train(replace(config, seed=s))`` whatever K and the other seeds (``tests/train/
test_population.py``; not at every minibatch size: minibatches of 1365 rows differ in the last bits); with
``certify``, same K => bit-identical, and ``train`` to float tolerance. On CUDA equality with ``train`` is
not claimed. Speed: benchmarks/README.md.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import fields
from functools import partial
from typing import Any

import torch
from torch import nn

from colonverify.observation import N_ACTIONS
from colonverify.train.config import TrainConfig
from colonverify.train.policy import ActorCritic
from colonverify.train.ppo import (
    UPDATE_STATS,
    Batch,
    Kernel,
    Sampler,
    TrainResult,
    learn,
    ppo_loss,
    sgd_epochs,
)

SWEET_SPOT = 32
"""Most members ``auto_population`` puts in a population: beyond it the per-policy time no longer falls
(benchmarks/README.md), and a killed population loses more work."""


def auto_population(n_seeds: int, cores: int) -> int:
    """Members per population for ``n_seeds`` seeds on ``cores`` worker processes: one population per core,
    at most ``SWEET_SPOT`` members, never more than the seeds."""
    return max(1, min(SWEET_SPOT, math.ceil(n_seeds / max(1, cores))))


def check_population(configs: Sequence[TrainConfig]) -> TrainConfig:
    """The shared config of a population; ValueError unless the configs differ in ``seed`` only."""
    if not configs:
        raise ValueError("a population needs at least one config")
    ref = configs[0]
    for i, c in enumerate(configs[1:], start=1):
        for f in fields(TrainConfig):
            if f.name != "seed" and getattr(c, f.name) != getattr(ref, f.name):
                raise ValueError(
                    f"population members may differ only in seed, but {f.name!r} of member {i} is "
                    f"{getattr(c, f.name)!r} and of member 0 {getattr(ref, f.name)!r}"
                )
    return ref


def _device(device: str) -> torch.device:
    try:
        dev = torch.device(device)
        if dev.type not in ("cpu", "cuda"):
            raise RuntimeError(dev.type)
    except RuntimeError as e:
        raise ValueError(f"unknown device {device!r} (expected 'cpu' or 'cuda')") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False; use device='cpu'")
    return dev


def _bcast(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(K,) -> (K, 1, ...) broadcastable against ``like`` (K, ...)."""
    return x.view(x.shape[0], *([1] * (like.dim() - 1)))


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(K, B, in) @ (K, out, in)^T + (K, out): slice k equals ``nn.functional.linear`` bit for bit."""
    return x.bmm(w.transpose(1, 2)).add_(b.unsqueeze(1))


class _StackedLinear(torch.autograd.Function):
    """``x @ W^T + b`` per member, forward and backward computed as ``nn.Linear`` (``addmm``) computes them.

    Autograd's own ``bmm`` backward forms the weight gradient as ``x^T @ grad`` where ``addmm``'s forms
    ``grad^T @ x``; the two round differently, so this one keeps ``addmm``'s.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        # (the ctx-style forward: ``setup_context`` would make every call bind the signature by inspect)
        ctx.save_for_backward(x, w)
        return _linear(x, w, b)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, w = ctx.saved_tensors
        grad_x = grad.bmm(w) if ctx.needs_input_grad[0] else None
        grad_w = grad.transpose(1, 2).bmm(x) if ctx.needs_input_grad[1] else None
        grad_b = grad.sum(1) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b


class StackedMLP:
    """K copies of one ``policy.mlp`` ReLU MLP: ``weights[i]`` (K, out, in), ``biases[i]`` (K, out)."""

    def __init__(self, modules: Sequence[nn.Sequential], device: torch.device) -> None:
        self.template = copy.deepcopy(modules[0]).requires_grad_(False)
        layers = list(zip(*([m for m in seq if isinstance(m, nn.Linear)] for seq in modules)))  # K per layer

        def stacked(ts: list[torch.Tensor]) -> torch.Tensor:
            return torch.stack([t.detach() for t in ts]).to(device).requires_grad_()

        self.weights = [stacked([m.weight for m in ms]) for ms in layers]
        self.biases = [stacked([m.bias for m in ms]) for ms in layers]

    def parameters(self) -> list[torch.Tensor]:
        """The stacked tensors in ``nn.Sequential.parameters()`` order (weight, bias per layer)."""
        return [p for wb in zip(self.weights, self.biases) for p in wb]

    def narrow(self, start: int, stop: int) -> StackedMLP:
        """Members ``start..stop-1`` as a StackedMLP of new leaf tensors sharing this one's storage."""
        out = copy.copy(self)
        out.weights = [w[start:stop].detach().requires_grad_() for w in self.weights]
        out.biases = [b[start:stop].detach().requires_grad_() for b in self.biases]
        return out

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(K, B, in) -> (K, B, out): member k's rows through member k's layers.

        A one-output layer (the critics' heads) runs member by member: ``nn.Linear`` computes it as a
        matrix-vector product, which no batched product reproduces bit for bit.
        """
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.shape[1] == 1:  # unbind, not x[k]: its backward stacks instead of adding K zero-padded grads
                x = torch.stack(
                    [nn.functional.linear(*m) for m in zip(x.unbind(0), w.unbind(0), b.unbind(0))]
                )
            elif torch.is_grad_enabled():
                x = _StackedLinear.apply(x, w, b)
            else:
                x = _linear(x, w, b)
            if i < last:
                x = torch.relu_(x)
        return x

    def member_forward(self, k: int, x: torch.Tensor) -> torch.Tensor:
        """(B, in) -> (B, out) through member k alone: its ``nn.Sequential`` on its weights."""
        return torch.func.functional_call(self.template, self.member_params(k), (x,))

    def member_params(self, k: int) -> dict[str, torch.Tensor]:
        """Member k's weights as views (gradients reach the stacked tensors), named as in the template."""
        names = [n for n, _ in self.template.named_parameters()]
        return {n: p[k] for n, p in zip(names, self.parameters())}

    def member(self, k: int) -> nn.Sequential:
        """A detached CPU ``nn.Sequential`` copy of member k."""
        seq = copy.deepcopy(self.template).cpu()
        with torch.no_grad():
            for dst, src in zip(seq.parameters(), self.parameters()):
                dst.copy_(src[k].detach().cpu())
        return seq.requires_grad_(True)


class StackedActorCritic:
    """K ``ActorCritic``s as stacked MLPs; every method takes and returns (K, B, ...) tensors."""

    def __init__(self, agents: Sequence[ActorCritic], device: torch.device) -> None:
        self.actor = StackedMLP([a.actor for a in agents], device)
        self.critic = StackedMLP([a.critic for a in agents], device)
        costs = [a.cost_critic for a in agents if a.cost_critic is not None]
        self.cost_critic = StackedMLP(costs, device) if costs else None
        self.hidden = agents[0].hidden
        self.n_inputs = agents[0].n_inputs

    def parameters(self) -> list[torch.Tensor]:
        """Stacked tensors in ``ActorCritic.parameters()`` order."""
        nets = [self.actor, self.critic] + ([self.cost_critic] if self.cost_critic is not None else [])
        return [p for net in nets for p in net.parameters()]

    def narrow(self, start: int, stop: int) -> StackedActorCritic:
        """Members ``start..stop-1`` on new leaf tensors (their ``.grad`` is that chunk's gradient)."""
        out = copy.copy(self)
        out.actor = self.actor.narrow(start, stop)
        out.critic = self.critic.narrow(start, stop)
        out.cost_critic = self.cost_critic.narrow(start, stop) if self.cost_critic is not None else None
        return out

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), (K, B)."""
        return self.critic(obs).squeeze(-1)

    def cost_value(self, obs: torch.Tensor) -> torch.Tensor:
        """V_c(s), (K, B); zeros without a cost critic."""
        if self.cost_critic is None:
            return torch.zeros(obs.shape[:2], dtype=obs.dtype, device=obs.device)
        return self.cost_critic(obs).squeeze(-1)

    def act(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample from softmax(logits) given Exp(1) ``noise`` (K, B, 5) as ``argmax(p / noise)``, as
        ``torch.multinomial`` does: with member k's noise the actions are ``ActorCritic.act``'s."""
        logp_all = torch.log_softmax(self.actor(obs), dim=-1)
        actions = (logp_all.exp() / noise).argmax(-1)
        return actions, logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)

    def evaluate(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a|s) (K, B), entropy (K, B))``."""
        logp_all = torch.log_softmax(self.actor(obs), dim=-1)
        entropy = -(logp_all.exp() * logp_all).sum(-1)
        return logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1), entropy

    def critics(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.value(obs), self.cost_value(obs)

    def member_critics(self, k: int, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V(s), V_c(s))`` of member k alone on (B, C) rows (V_c zeros without a cost critic)."""
        value = self.critic.member_forward(k, obs).squeeze(-1)
        if self.cost_critic is None:
            return value, torch.zeros_like(value)
        return value, self.cost_critic.member_forward(k, obs).squeeze(-1)

    def member_agent(self, k: int) -> ActorCritic:
        """Member k as an ordinary CPU ``ActorCritic`` (exports with ``export_onnx(agent.actor, path)``)."""
        with torch.random.fork_rng(devices=[]):  # the throw-away initialisation leaves torch's RNG alone
            agent = ActorCritic(self.hidden, cost_critic=self.cost_critic is not None, n_inputs=self.n_inputs)
        agent.actor = self.actor.member(k)
        agent.critic = self.critic.member(k)
        if self.cost_critic is not None:
            agent.cost_critic = self.cost_critic.member(k)
        return agent


class StackedAdam:
    """Adam on stacked (K, ...) tensors that equals K separate ``torch.optim.Adam`` (CPU path) bit for bit.

    The step count (bias correction) is per member, so that a member can sit out steps (``target_kl``):
    ``step(grads, active)`` leaves the inactive members' parameters, moments and count untouched.
    """

    betas = (0.9, 0.999)

    def __init__(self, params: list[torch.Tensor], lr: float, eps: float = 1e-8) -> None:
        self.params = params
        self.lr = lr
        self.eps = eps
        self.steps = [0] * params[0].shape[0]
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]

    @torch.no_grad()
    def step(self, grads: Sequence[torch.Tensor], active: Sequence[bool] | None = None) -> None:
        """One Adam step with ``grads`` (one per parameter) of the members in ``active`` (default all)."""
        live = [True] * len(self.steps) if active is None else list(active)
        idle = [k for k, a in enumerate(live) if not a]
        if not any(live):
            return
        beta1, beta2 = self.betas
        self.steps = [s + a for s, a in zip(self.steps, live)]
        steps = [float(max(1, s)) for s in self.steps]  # an idle member's result is discarded below
        dev = self.params[0].device
        neg_step_size = torch.tensor([-(self.lr / (1 - beta1**s)) for s in steps], device=dev)
        bc2_sqrt = torch.tensor([(1 - beta2**s) ** 0.5 for s in steps], device=dev)
        idle_t = torch.tensor(idle, dtype=torch.long, device=dev)
        for p, g, m, v in zip(self.params, grads, self.exp_avg, self.exp_avg_sq):
            keep = [t[idle_t].clone() for t in (p, m, v)] if idle else []
            # torch.optim.Adam's single-tensor step, with the per-member scalars broadcast over each slice
            m.lerp_(g, 1 - beta1)
            v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            denom = (v.sqrt() / _bcast(bc2_sqrt, v)).add_(self.eps)
            p.add_(_bcast(neg_step_size, p) * m / denom)
            for t, old in zip((p, m, v), keep):
                t[idle_t] = old


def clip_grad_norm_per_member(grads: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``nn.utils.clip_grad_norm_`` applied to each member's own gradient (rows of the stacked grads).

    Returns the (K,) pre-clip norms; member k's clip equals ``clip_grad_norm_`` of its parameters alone.
    """
    n = grads[0].shape[0]
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(n, -1), dim=1) for g in grads], dim=1)
    total_norm = torch.linalg.vector_norm(norms, dim=1)
    clip_coef = torch.clamp(max_norm / (total_norm + 1e-6), max=1.0)
    for g in grads:
        g.mul_(_bcast(clip_coef, g))
    return total_norm


UPDATE_CHUNK = 8
"""Members per forward/backward pass of a minibatch on CPU (a GPU takes all): the time per member has a
minimum near 8, where the activations still fit the cache (benchmarks/README.md)."""

ExtraLoss = Callable[[dict[str, torch.Tensor]], torch.Tensor]
"""A member's extra loss term (``certify``'s property loss), given its actor's weights by parameter name
(views of the stacked tensors, gradients flow back)."""


def population_update(
    agent: StackedActorCritic,
    optimizer: StackedAdam,
    batch: Batch,
    cfg: Any,
    generators: Sequence[torch.Generator],
    extra_losses: Sequence[ExtraLoss | None] | None = None,
    chunk: int = UPDATE_CHUNK,
) -> list[dict[str, float]]:
    """``ppo.ppo_update`` for K members at once (``ppo.sgd_epochs``), ``chunk`` members per pass; one
    statistics dict each. Member k has its own loss mean and gradient clip, and no more
    ``extra_losses[k]`` after its ``target_kl`` stop."""
    k_ = batch.actions.shape[0]
    extras = list(extra_losses) if extra_losses is not None else [None] * k_
    grads = [torch.zeros_like(p) for p in agent.parameters()]
    last = torch.zeros((k_, len(UPDATE_STATS)))

    def step(mb: Batch, active: list[bool]) -> torch.Tensor:
        for a in range(0, k_, chunk):
            b = min(k_, a + chunk)
            if not any(active[a:b]):
                continue
            sub = agent.narrow(a, b)
            loss, stats = ppo_loss(sub, mb[a:b], cfg)
            total = loss.sum()  # d total / d member k's weights = d loss_k / d member k's weights
            for k in range(a, b):
                extra = extras[k]
                if extra is not None and active[k]:
                    total = total + extra(sub.actor.member_params(k - a))
            total.backward()
            for g, p in zip(grads, sub.parameters()):
                assert p.grad is not None  # every stacked tensor is in the loss
                g[a:b] = p.grad
            last[a:b] = stats.cpu()
        clip_grad_norm_per_member(grads, cfg.max_grad_norm)
        optimizer.step(grads, active)
        return last

    return sgd_epochs(batch, cfg, generators, step)


class _PropertyTerm(nn.Module):
    """``PropertyLoss.loss(actor)`` as a module, so that ``functional_call`` hands it a member's weights."""

    def __init__(self, actor: nn.Sequential, prop_loss: Any) -> None:
        super().__init__()
        self.actor = actor
        self.prop_loss = prop_loss

    def forward(self) -> torch.Tensor:
        return self.prop_loss.loss(self.actor)[0]


class PopulationKernel(Kernel):
    """``learn``'s kernel of K members: ``StackedActorCritic``, ``StackedAdam``, ``population_update``."""

    members: StackedActorCritic

    def __init__(
        self,
        config: TrainConfig,
        seeds: Sequence[int],
        agents: Sequence[ActorCritic],
        generators: Sequence[torch.Generator],
        device: torch.device,
    ) -> None:
        super().__init__(config, seeds, device)
        self.members = StackedActorCritic(agents, device)
        self.optimizer = StackedAdam(self.members.parameters(), lr=config.ppo.learning_rate, eps=1e-5)
        self.generators = generators
        self.chunk = UPDATE_CHUNK if device.type == "cpu" else len(agents)  # a GPU wants all per pass

    def sampler(self, num_steps: int) -> Sampler:
        # member k's sampling noise for the whole rollout, drawn as its T multinomial calls would draw it
        shape = (num_steps, self.env.num_envs, N_ACTIONS)
        noise = torch.stack([torch.empty(shape).exponential_(1, generator=g) for g in self.generators], dim=1)
        noise = noise.to(self.obs.device)
        return lambda t, obs: self.members.act(obs, noise[t])

    def update(self, batch: Batch, lr: float, prop_losses: Sequence[Any] | None) -> list[dict[str, float]]:
        self.optimizer.lr = lr
        extras = None if prop_losses is None else [self._property_term(p) for p in prop_losses]
        return population_update(
            self.members, self.optimizer, batch, self.cfg, self.generators, extras, self.chunk
        )

    def agent(self, k: int) -> ActorCritic:
        return self.members.member_agent(k)

    def _property_term(self, prop_loss: Any) -> ExtraLoss:
        """``prop_loss`` on given actor weights (its gradient reaches the stacked weights)."""
        term = _PropertyTerm(self.members.actor.template, prop_loss)
        return lambda params: torch.func.functional_call(
            term, {"actor." + n: p for n, p in params.items()}, ()
        )


def train_population(
    configs: Sequence[TrainConfig],
    progress: Callable[[int, int, list[dict[str, float | None]]], None] | None = None,
    device: str = "cpu",
) -> list[TrainResult]:
    """Train one PPO / L-PPO policy per config, all at once (``ppo.learn`` with a ``PopulationKernel``); the
    configs may differ only in ``seed``. One ``TrainResult`` per config, timings each member's share;
    ``device`` (``"cpu"`` or ``"cuda"``) holds the learner's tensors, the simulator stays on the CPU."""
    config = check_population(configs)
    dev = _device(device)
    if config.certify is not None and dev.type != "cpu":
        raise ValueError("certify (the property loss) runs on the CPU only; use device='cpu'")
    return learn(configs, partial(PopulationKernel, device=dev), progress)
