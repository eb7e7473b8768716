"""Bit-identity of the learner across refactors: SHA-256 of every parameter tensor and of the curves.

Run: ``python benchmarks/learner_identity.py record OUT.json`` before a change to the learner and
``python benchmarks/learner_identity.py check OUT.json`` after it (exit status 1 on any difference).
``results/learner_identity.json`` is the record of issue 27 (torch 2.13.0+cpu, this project's machine):
the bits depend on torch's version and the CPU's kernels, so record afresh elsewhere.

Tiny budgets, on colon0 (and one colon3 run at the default hyperparameters), one torch thread, covering
every path of the learner: solo ``train`` with PPO and L-PPO (early stopping by ``target_kl``, a binding
cost limit, time-limit truncations), with the certify property loss, with periodic evaluation; and
``train_population`` of 2 and 3 members, chunked (``UPDATE_CHUNK`` 2), with and without certify. The
curves are compared without their timings (``wall_s``, ``sps``), the property losses by their buffers,
frontier and multiplier.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import replace
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

from colonverify.env.config import EnvConfig  # noqa: E402
from colonverify.train.config import CertifyConfig, LagrangeConfig, PPOConfig, TrainConfig  # noqa: E402

TIMING = ("wall_s", "sps")
TINY = TrainConfig(
    algo="lppo",
    colon="colon0",
    total_timesteps=1024,
    eval_episodes=3,
    ppo=PPOConfig(num_envs=8, num_steps=32, update_epochs=3, num_minibatches=2, target_kl=3e-6),
    lagrange=LagrangeConfig(cost_limit=0.1),
)
CERT = CertifyConfig(warmup=0.25, falsify_every=2, samples=16, ibp_boxes=2, falsify_starts=4)
PPO = replace(TINY, algo="ppo", ppo=replace(TINY.ppo, target_kl=None), eval_every=2, eval_every_episodes=2)


def _sha(t: torch.Tensor) -> str:
    return hashlib.sha256(t.detach().cpu().contiguous().numpy().tobytes()).hexdigest()


def digest(res: Any) -> dict[str, Any]:
    """Parameters, curves (timings aside) and property-loss state of one TrainResult, as hashes."""
    out: dict[str, Any] = {n: _sha(p) for n, p in res.agent.named_parameters()}
    out["env_steps"] = res.env_steps
    curve = {k: v for k, v in res.curve.items() if k not in TIMING}
    out["curve_keys"] = list(res.curve)
    out["curve"] = hashlib.sha256(json.dumps(curve, sort_keys=True).encode()).hexdigest()
    out["return"] = res.curve["return"][-1]
    pl = res.property_loss
    if pl is not None:
        out["buffer"] = [_sha(b) for b in pl.buffer_x]
        out["frontier"] = [[_sha(a), _sha(b)] for a, b in pl.frontier]
        out["multiplier"] = pl.multiplier
        out["found"] = pl.counterexamples_found
    return out


def runs() -> dict[str, Any]:
    import colonverify.train.population as population
    from colonverify.train.population import train_population
    from colonverify.train.ppo import train

    short = lambda self: EnvConfig(max_steps=30, grid=self.grid)  # noqa: E731
    default_env = TrainConfig.env_config
    out: dict[str, Any] = {}

    def solo(name: str, cfg: TrainConfig) -> None:
        t0 = time.perf_counter()
        out[name] = digest(train(cfg))
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    def pop(name: str, cfgs: list[TrainConfig]) -> None:
        t0 = time.perf_counter()
        for k, r in enumerate(train_population(cfgs)):
            out[f"{name}[{k}]"] = digest(r)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    solo("ppo_eval", replace(PPO, seed=4))
    solo("ppo_colon3_default", TrainConfig(algo="ppo", seed=1, total_timesteps=8192))
    solo("lppo_colon3_default", TrainConfig(algo="lppo", seed=2, total_timesteps=12288))
    pop("pop_lppo_colon3_default", [TrainConfig(algo="lppo", seed=s, total_timesteps=8192) for s in (2, 6)])
    pop("pop1_ppo_eval", [replace(PPO, seed=4)])
    TrainConfig.env_config = short  # truncations (and their bootstrap) in tiny runs
    try:
        solo("lppo_short", replace(TINY, seed=3))
        solo("lppo_certify_short", replace(TINY, seed=3, total_timesteps=768, certify=CERT))
        solo("ppo_certify_short", replace(PPO, seed=5, total_timesteps=768, certify=CERT, eval_every=0))
        pop("pop_lppo_short", [replace(TINY, seed=s) for s in (3, 5)])
        pop("pop_certify_short", [replace(TINY, seed=s, total_timesteps=768, certify=CERT) for s in (3, 5)])
        chunk = population.UPDATE_CHUNK
        population.UPDATE_CHUNK = 2
        try:
            pop("pop_ppo_chunked", [replace(PPO, seed=s, total_timesteps=512) for s in (0, 1, 2)])
        finally:
            population.UPDATE_CHUNK = chunk
    finally:
        TrainConfig.env_config = default_env
    return out


def main(argv: list[str]) -> int:
    torch.set_num_threads(1)
    mode, path = argv[1], argv[2]
    got = runs()
    if mode == "record":
        with open(path, "w") as f:
            json.dump(got, f, indent=1, sort_keys=True)
        print(f"recorded {len(got)} runs to {path}")
        return 0
    with open(path) as f:
        ref = json.load(f)
    bad = [k for k in sorted(set(ref) | set(got)) if ref.get(k) != got.get(k)]
    for k in bad:
        a, b = ref.get(k, {}), got.get(k, {})
        diff = {f for f in set(a) | set(b) if a.get(f) != b.get(f)}
        print(f"DIFFERENT {k}: {sorted(diff)}")
    print(f"{len(ref) - len(bad)} / {len(ref)} runs bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
