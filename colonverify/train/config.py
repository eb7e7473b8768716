"""Training configuration: frozen dataclasses with a docstring under each field (CleanRL's ``Args``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from colonverify.env.config import EnvConfig

ALGOS = ("ppo", "lppo")
LAGRANGE_METHODS = ("pid", "normalized", "adam")


@dataclass(frozen=True)
class PPOConfig:
    """Proximal Policy Optimisation (Schulman et al. 2017) over the batched environment."""

    num_envs: int = 32
    """Tips stepped together in one ``ColonNavVectorEnv``; the policy forward is batched over all of them."""
    num_steps: int = 128
    """Steps per tip per rollout; one update consumes ``num_envs * num_steps`` transitions."""
    learning_rate: float = 1e-3
    """Adam learning rate of the actor and the critics."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to 0 over the run."""
    gamma: float = 0.99
    """Discount factor of rewards and costs."""
    gae_lambda: float = 0.95
    """lambda of generalised advantage estimation (Schulman et al. 2016)."""
    update_epochs: int = 4
    """Passes over the rollout per update."""
    num_minibatches: int = 4
    """Minibatches per epoch."""
    clip_coef: float = 0.2
    """epsilon of the clipped surrogate: the ratio is clipped to [1 - epsilon, 1 + epsilon]."""
    norm_adv: bool = True
    """Standardise the reward advantages over the rollout (mean 0, std 1)."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value losses (reward critic and, for L-PPO, cost critic)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float | None = None
    """Stop the epochs of an update early once the approximate KL exceeds this (None: never)."""


@dataclass(frozen=True)
class LagrangeConfig:
    """The Lagrange multiplier of Lagrangian PPO: lambda >= 0 prices the episodic cost above ``cost_limit``,
    driven by ``e = (J_c - d) / d`` (normalised by d, so the gains mean the same for any d)."""

    cost_limit: float = 25.0
    """d: episodic cost threshold (contact steps per episode); the paper's 500 never binds here
    (benchmarks/README.md)."""
    method: str = "pid"
    """``pid`` (PID Lagrangian on e), ``normalized`` (``lambda += lr * e``) or ``adam`` (OmniSafe's Adam step
    on ``-lambda * (J_c - d)``, kept for comparison)."""
    lambda_init: float = 0.0
    """Initial multiplier."""
    lambda_lr: float = 0.05
    """Step size of ``normalized`` and ``adam``."""
    kp: float = 0.5
    """PID proportional gain on e."""
    ki: float = 0.05
    """PID integral gain (the integral of e is clamped at 0 from below)."""
    kd: float = 0.1
    """PID derivative gain on the rise of the smoothed cost (only rises push lambda up)."""
    d_ema: float = 0.9
    """Smoothing of the cost used by the derivative term."""
    lambda_max: float = 100.0
    """Upper clamp of lambda."""


@dataclass(frozen=True)
class CertifyConfig:
    """Settings of the property loss and the repair loop (defaults chosen on colon3: benchmarks/README.md)."""

    margin: float = 0.1
    """Required gap in logits: every property point must have margin below ``-margin``."""
    warmup: float = 0.5
    """Fraction of the updates trained by PPO alone before the property loss starts (navigation first)."""
    samples: int = 128
    """Box samples per region per loss evaluation (half uniform, half corner-biased)."""
    ibp_boxes: int = 16
    """Random sub-boxes per region bounded (by CROWN-IBP, the name kept for old sidecars) per loss
    evaluation; 0 disables."""
    ibp_width: float = 0.1
    """Side of those sub-boxes, as a fraction of the region's side."""
    coef: float = 1.0
    """Initial (and minimum) weight of the property loss."""
    multiplier_lr: float = 2.0
    """Growth of the weight per update, times the fraction of violating samples."""
    multiplier_max: float = 50.0
    """Upper clamp of the weight."""
    falsify_every: int = 5
    """Updates between falsifier runs on the current actor."""
    falsify_starts: int = 64
    """Gradient-ascent starts per region per falsifier run."""
    buffer_size: int = 2048
    """Counterexamples (and near misses) kept, newest first."""
    check_timeout: float = 30.0
    """Seconds per property of the exact check of the exported model."""
    repair_rounds: int = 8
    """Verify -> counterexamples -> update rounds after training when a property is not yet proved."""
    repair_steps: int = 150
    """Gradient steps per repair round."""
    repair_lr: float = 1e-3
    """Adam learning rate of the repair steps."""
    patch_fallback: bool = True
    """A policy still not proved after the repair rounds gets local patches on the violated boxes
    (``colonverify.train.patch``); the sidecar says ``patched: true``."""
    polish_rounds: int = 0
    """After a repair is proved: rounds of distillation under a light property loss, each kept only if
    the exact check still proves it (raises the agreement with the original actions)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: algorithm, colon, seed, budget, network and evaluation."""

    algo: str = "lppo"
    """``ppo`` or ``lppo`` (Lagrangian PPO: PPO plus a cost critic and the multiplier below)."""
    colon: str = "colon3"
    """Training colon: colon0..colon3 or random:SEED."""
    grid: int = 4
    """Side of the observation grid (``EnvConfig.grid``): the policy has ``grid * grid`` inputs."""
    seed: int = 0
    """Seeds torch, numpy and the environment; same seed and config give a bit-identical policy."""
    total_timesteps: int = 500_000
    """Environment steps (transitions) of the run, rounded down to whole rollouts."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of the actor and critics (ReLU MLPs grid*grid -> hidden -> 5 / 1)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters."""
    lagrange: LagrangeConfig = field(default_factory=LagrangeConfig)
    """Multiplier settings (used by ``lppo`` only)."""
    eval_episodes: int = 100
    """Greedy (argmax) evaluation episodes after training, reported in the sidecar JSON."""
    eval_seed: int = 1_000_000
    """Start-state seed of the final evaluation (the same episodes for every policy of a pool)."""
    eval_every: int = 0
    """Also evaluate greedily every this many updates (0: never); the benchmark uses it."""
    eval_every_episodes: int = 32
    """Episodes of each periodic evaluation."""
    torch_threads: int = 1
    """torch intra-op threads (1 per process: the nets are tiny and the pool parallelises over processes)."""
    certify: CertifyConfig | None = None
    """Verification-guided training (``train --certify``): property loss, counterexamples, final repair."""
    properties: tuple[str, ...] = ()
    """Property files of ``certify`` (empty: the four shipped colon properties)."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["properties"] = list(self.properties)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict`` (unknown keys are ignored)."""
        known = {f.name for f in fields(TrainConfig)}
        kw = {k: v for k, v in d.items() if k in known}
        nested: dict[str, type] = {"ppo": PPOConfig, "lagrange": LagrangeConfig, "certify": CertifyConfig}
        for name, cls in nested.items():
            if isinstance(kw.get(name), dict):
                kw[name] = cls(**kw[name])
        for name in ("hidden", "properties"):
            if name in kw:
                kw[name] = tuple(kw[name])
        return TrainConfig(**kw)

    @property
    def n_inputs(self) -> int:
        """Policy inputs: the observation's ``grid * grid`` cells."""
        return self.grid * self.grid

    def env_config(self) -> EnvConfig:
        """The simulator configuration of this run (``EnvConfig`` on this grid)."""
        from colonverify.env.config import EnvConfig

        return EnvConfig(grid=self.grid)

    def property_list(self) -> list[Any]:
        """The Property objects of ``certify`` (empty ``properties``: the shipped four for this grid)."""
        from colonverify.properties import load_properties

        return [p for _, p in load_properties([Path(p) for p in self.properties] or None, self.n_inputs)]


def rollout_budget(config: TrainConfig) -> tuple[int, int, int]:
    """Steps per tip per rollout, transitions per update and updates of a run: ``total_timesteps`` rounded
    down to whole rollouts; a budget below one rollout (smoke tests) shortens the rollout instead."""
    cfg = config.ppo
    num_steps = min(cfg.num_steps, max(1, config.total_timesteps // cfg.num_envs))
    batch_size = cfg.num_envs * num_steps
    return num_steps, batch_size, max(1, config.total_timesteps // batch_size)
