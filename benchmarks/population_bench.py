"""Population benchmark: per-policy wall time of K seeds trained as one population vs one policy by ``train``.

Run: ``python benchmarks/population_bench.py [--k 32] [--steps 16384] [--algo lppo] [--sweep 1,4,8,16,32]``
(``--device cuda`` for the learner on a GPU). One torch / BLAS thread, as the pool runs one learner per core.
``--floor`` also prints the fastest any learner could train one policy on this core: the matrix products
PPO must do per env step (rollout forward, and forward + backward per epoch, of the actor and critics),
timed as batched products of the population's shapes, plus the simulator's own steps; the solo time over
that floor is the largest speed-up that batching can give here.

Both learners get the same config (the defaults of ``TrainConfig``: 32 tips x 128 steps per rollout, 4 epochs
of 4 minibatches, 16-64-64-5 actor and 64-64 critics) and the same env-step budget per policy; the solo run
is member 0's seed, so the two runs compute the same policy (bit-identical on CPU). "per policy" is the
population's wall time / K; ``env`` the share of the wall time inside the simulator. The sweep is what
``colonverify.train.population.auto_population`` is tuned on.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

from colonverify.train.config import TrainConfig  # noqa: E402


def solo(cfg: TrainConfig) -> dict[str, float]:
    """One policy by ``train``."""
    from colonverify.train.ppo import train

    t0 = time.perf_counter()
    res = train(cfg)
    wall = time.perf_counter() - t0
    return {"per_policy_s": wall, "env_share": res.env_time_s / res.wall_time_s, "agent": res.agent}


def population(cfg: TrainConfig, k: int, device: str) -> dict[str, float]:
    """K policies (seeds cfg.seed .. cfg.seed + K - 1) by ``train_population``."""
    from colonverify.train.population import train_population

    t0 = time.perf_counter()
    res = train_population([replace(cfg, seed=cfg.seed + i) for i in range(k)], device=device)
    wall = time.perf_counter() - t0
    return {
        "per_policy_s": wall / k,
        "env_share": res[0].env_time_s / res[0].wall_time_s,
        "agent": res[0].agent,
    }


def _layers(cfg: TrainConfig) -> list[list[tuple[int, int]]]:
    """(in, out) of every linear layer of the actor and of each critic."""
    widths = [cfg.grid * cfg.grid, *cfg.hidden]
    body = list(zip(widths[:-1], widths[1:], strict=True))
    nets = [body + [(widths[-1], 5)], body + [(widths[-1], 1)]]
    if cfg.algo == "lppo":
        nets.append(body + [(widths[-1], 1)])  # the cost critic
    return nets


def _bmm_seconds(k: int, rows: int, n_in: int, n_out: int, backward: bool, grad_input: bool) -> float:
    """Seconds of one layer's products over ``rows`` samples for K members (bmm): the forward, and with
    ``backward`` the weight gradient and (``grad_input``) the input gradient."""
    x, w = torch.randn(k, rows, n_in), torch.randn(k, n_in, n_out)
    g = torch.randn(k, rows, n_out)

    def work() -> None:
        torch.bmm(x, w)
        if backward:
            torch.bmm(x.transpose(1, 2), g)
            if grad_input:
                torch.bmm(g, w.transpose(1, 2))

    work()
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < 0.2:
        work()
        n += 1
    return (time.perf_counter() - t0) / n


def flop_floor(cfg: TrainConfig, k: int) -> dict[str, float]:
    """The least time per policy of ``cfg.total_timesteps`` steps: its matrix products and simulator steps.

    Per update of ``num_envs x num_steps`` transitions: one forward of every net over them (the rollout)
    and ``update_epochs`` forward + backward passes in ``num_minibatches`` minibatches, the first layer
    without an input gradient. Everything else a learner does (losses, Adam, GAE, Python) is left out,
    so this is a floor, not an estimate.
    """
    from colonverify.env.bench import bench_vector
    from colonverify.env.geometry import make_colon

    ppo = cfg.ppo
    batch = ppo.num_envs * ppo.num_steps
    mini = batch // ppo.num_minibatches
    flops = learner = 0.0
    for net in _layers(cfg):
        for j, (n_in, n_out) in enumerate(net):
            epochs = _bmm_seconds(k, mini, n_in, n_out, True, j > 0) * ppo.num_minibatches * ppo.update_epochs
            learner += (epochs + _bmm_seconds(k, batch, n_in, n_out, False, False)) / k
            flops += 2 * n_in * n_out * batch * (1 + ppo.update_epochs * (3 if j > 0 else 2))
    updates = cfg.total_timesteps / batch
    sim = bench_vector(make_colon(cfg.colon), num_envs=ppo.num_envs * k, steps=200)["steps_per_s"]
    return {
        "learner_s": learner * updates,
        "sim_s": cfg.total_timesteps / sim,
        "gflop_per_policy": flops * updates / 1e9,
        "gflops": flops / 1e9 / learner,
        "sim_steps_per_s": sim,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, default=32, help="population size of the head-to-head run")
    ap.add_argument("--steps", type=int, default=16384, help="env steps per policy")
    ap.add_argument("--algo", default="lppo", choices=("ppo", "lppo"))
    ap.add_argument("--colon", default="colon3")
    ap.add_argument("--sweep", default="1,4,8,16,32", help="population sizes of the sweep ('' to skip)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--floor", action="store_true", help="also print the matrix-product + simulator floor")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = replace(TrainConfig(), algo=args.algo, colon=args.colon, total_timesteps=args.steps)
    print(f"{args.algo} on {args.colon}, {args.steps} env steps per policy, 1 torch thread, {args.device}")

    solo(replace(cfg, total_timesteps=256))  # warm-up: load the compiled simulator kernels
    # the machine may be shared: solo is timed before and after the population; the mean is the baseline
    s = solo(cfg)
    p = population(cfg, args.k, args.device)
    s2 = solo(cfg)
    base = (s["per_policy_s"] + s2["per_policy_s"]) / 2
    same = all(torch.equal(a, b) for a, b in zip(s["agent"].parameters(), p["agent"].parameters()))
    print(
        f"solo train():        {base:7.2f} s per policy (before {s['per_policy_s']:.2f}, "
        f"after {s2['per_policy_s']:.2f}; env {s['env_share']:.0%})"
    )
    print(
        f"population K={args.k:<3d}:   {p['per_policy_s']:7.2f} s per policy (env {p['env_share']:.0%})"
        f"  -> {base / p['per_policy_s']:.2f}x faster per policy; member 0 == solo: {same}"
    )
    if args.floor:
        f = flop_floor(cfg, args.k)
        least = f["learner_s"] + f["sim_s"]
        print(
            f"floor K={args.k}:       {least:7.2f} s per policy"
            f" ({f['gflop_per_policy']:.1f} GFLOP of products"
            f" at {f['gflops']:.0f} GFLOP/s = {f['learner_s']:.2f} s; simulator"
            f" {f['sim_steps_per_s'] / 1e3:.0f}k steps/s = {f['sim_s']:.2f} s)"
            f" -> at most {base / least:.2f}x faster than solo on this core"
        )
    if args.sweep:
        print("sweep (per-policy seconds, speed-up vs solo):")
        for k in (int(x) for x in args.sweep.split(",")):
            r = population(cfg, k, args.device)
            print(
                f"  K={k:<3d} {r['per_policy_s']:7.2f} s  {base / r['per_policy_s']:5.2f}x"
                f"  (env {r['env_share']:.0%})"
            )


if __name__ == "__main__":
    main()
