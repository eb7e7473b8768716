"""The population learner: its environment, its per-member pieces, and member independence (bit for bit)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

import colonverify.env.population as env_population
import colonverify.env.vector as env_vector
import colonverify.train.population as population_module
import colonverify.train.ppo as ppo_module
from colonverify.env.config import EnvConfig
from colonverify.env.population import PopulationVectorEnv
from colonverify.env.vector import ColonNavVectorEnv
from colonverify.train.config import CertifyConfig, LagrangeConfig, PPOConfig, TrainConfig
from colonverify.train.policy import ActorCritic
from colonverify.train.population import (
    StackedActorCritic,
    StackedAdam,
    auto_population,
    check_population,
    clip_grad_norm_per_member,
    population_update,
    train_population,
)
from colonverify.train.ppo import DIAGNOSTICS, Batch, ppo_update, train

# L-PPO with a cost limit that binds at once (lambda moves every update) and a target KL that stops the
# epochs of some updates early: every per-member piece of the learner is exercised in a few hundred steps.
TINY = TrainConfig(
    algo="lppo",
    colon="colon0",
    total_timesteps=1024,
    eval_episodes=3,
    ppo=PPOConfig(num_envs=8, num_steps=32, update_epochs=3, num_minibatches=2, target_kl=3e-6),
    lagrange=LagrangeConfig(cost_limit=0.1),
)
TIMING = ("wall_s", "sps")


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Bit-identity is claimed for one torch thread, as training runs (``TrainConfig.torch_threads``):
    with several, the order of a matrix product's partial sums depends on how torch splits the work."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def short_episodes(monkeypatch):
    """A 30-step limit, so that time-limit truncations (and their bootstrap) happen in tiny runs."""
    short = lambda: EnvConfig(max_steps=30)  # noqa: E731
    monkeypatch.setattr(env_vector, "EnvConfig", short)
    monkeypatch.setattr(env_population, "EnvConfig", short)
    monkeypatch.setattr(TrainConfig, "env_config", lambda self: EnvConfig(max_steps=30, grid=self.grid))


def _same(a, b) -> None:
    """Two TrainResults of the same seed: bit-identical parameters and (timings aside) curves."""
    for (name, p), q in zip(a.agent.named_parameters(), b.agent.parameters(), strict=True):
        assert torch.equal(p, q), name
    assert a.env_steps == b.env_steps
    for key in a.curve:
        if key not in TIMING:
            assert a.curve[key] == b.curve[key], key


# --- the environment ---------------------------------------------------------------------------------


def test_population_env_members_equal_solo_envs_bit_for_bit():
    seeds, n = [4, 11, 4], 5
    cfg = EnvConfig(max_steps=9)  # resets every few steps
    pop = PopulationVectorEnv(seeds, n, colon="colon0", config=cfg)
    solos = [ColonNavVectorEnv(n, colon="colon0", seed=s, config=cfg) for s in seeds]
    obs, info = pop.reset()
    assert obs.shape == (3, n, 16) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[0], obs[2])  # members 0 and 2 share a seed
    for k, env in enumerate(solos):
        o, i = env.reset()
        np.testing.assert_array_equal(obs[k], o)
        for key in i:
            np.testing.assert_array_equal(info[key][k], i[key], err_msg=key)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(40):
        actions = rng.integers(0, 5, (3, n))
        obs, reward, term, trunc, info = pop.step(actions)
        for k, env in enumerate(solos):
            o, r, te, tr, i = env.step(actions[k])
            np.testing.assert_array_equal(obs[k], o)
            np.testing.assert_array_equal(reward[k], r)
            np.testing.assert_array_equal(term[k], te)
            np.testing.assert_array_equal(trunc[k], tr)
            assert set(info) == set(i)
            for key in i:
                np.testing.assert_array_equal(info[key][k], i[key], err_msg=key)
        ended += int((term | trunc).sum())
    assert ended > 10  # the auto-resets were exercised


def test_population_env_reset_seeds_and_bad_actions():
    pop = PopulationVectorEnv([1, 2], 3, colon="colon0")
    a, _ = pop.reset(seeds=[7, 7])
    np.testing.assert_array_equal(a[0], a[1])
    np.testing.assert_array_equal(a[0], ColonNavVectorEnv(3, colon="colon0", seed=7).reset()[0])
    with pytest.raises(ValueError):
        pop.step(np.zeros(6, dtype=int))
    with pytest.raises(ValueError):
        pop.reset(seeds=[1])


# --- per-member pieces -------------------------------------------------------------------------------


def test_sampling_reproduces_multinomial_streams():
    """argmax(p / Exp(1) noise) with the noise of T steps drawn at once == T torch.multinomial calls."""
    agents = [ActorCritic() for _ in range(2)]
    stacked = StackedActorCritic(agents, torch.device("cpu"))
    steps, n = 6, 7
    obs = torch.rand(steps, 2, n, 16)
    gens = [torch.Generator().manual_seed(s) for s in (3, 4)]
    noise = torch.stack([torch.empty((steps, n, 5)).exponential_(1, generator=g) for g in gens], dim=1)
    with torch.no_grad():
        got = [stacked.act(obs[t], noise[t]) for t in range(steps)]
        for k, s in enumerate((3, 4)):
            g = torch.Generator().manual_seed(s)
            for t in range(steps):
                actions, logprob = agents[k].act(obs[t, k], g)
                assert torch.equal(got[t][0][k], actions) and torch.equal(got[t][1][k], logprob)


def test_stacked_forward_and_gradients_equal_each_agent():
    agents = [ActorCritic(cost_critic=True) for _ in range(3)]
    stacked = StackedActorCritic(agents, torch.device("cpu"))
    obs, actions = torch.rand(3, 64, 16), torch.randint(0, 5, (3, 64))
    logp, ent = stacked.evaluate(obs, actions)
    loss = (logp * ent).mean(1) + stacked.value(obs).pow(2).mean(1) + stacked.cost_value(obs).mean(1)
    loss.sum().backward()
    for k, agent in enumerate(agents):
        lp, e = agent.evaluate(obs[k], actions[k])
        assert torch.equal(lp, logp[k]) and torch.equal(e, ent[k])
        ((lp * e).mean() + agent.value(obs[k]).pow(2).mean() + agent.cost_value(obs[k]).mean()).backward()
        for p, q in zip(agent.parameters(), stacked.parameters(), strict=True):
            assert torch.equal(p.grad, q.grad[k])
        member = stacked.member_agent(k)
        for p, q in zip(agent.parameters(), member.parameters(), strict=True):
            assert torch.equal(p, q)


def _grads(k, scale):
    g = torch.Generator().manual_seed(k)
    return [torch.randn(p.shape, generator=g) * scale for p in ActorCritic().parameters()]


def test_stacked_adam_and_clip_equal_k_separate_torch_adams():
    """Adam is elementwise: one stacked Adam (per-member step counts) == K torch.optim.Adam, bit for bit;
    the clip is per member: member 1's huge gradient leaves member 0's update unchanged."""
    steps = 4
    for huge in (1.0, 1e6):
        torch.manual_seed(0)
        agents = [ActorCritic() for _ in range(3)]
        ref = copy.deepcopy(agents)
        stacked = StackedActorCritic(agents, torch.device("cpu"))
        opt = StackedAdam(stacked.parameters(), lr=1e-3, eps=1e-5)
        opts = [torch.optim.Adam(a.parameters(), lr=1e-3, eps=1e-5) for a in ref]
        for step in range(steps):
            per = [_grads(10 * step + k, huge if k == 1 else 1.0) for k in range(3)]
            grads = [torch.stack(gs) for gs in zip(*per)]
            norms = clip_grad_norm_per_member(grads, 0.5)
            opt.lr = opts[0].param_groups[0]["lr"] = 1e-3 * (1 - step / steps)
            for o in opts:
                o.param_groups[0]["lr"] = opt.lr
            opt.step(grads)
            for k, (agent, o) in enumerate(zip(ref, opts)):
                for p, g in zip(agent.parameters(), per[k]):
                    p.grad = g.clone()
                norm = nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                assert torch.equal(norm, norms[k])
                o.step()
        for k, agent in enumerate(ref):
            for p, q in zip(agent.parameters(), stacked.parameters(), strict=True):
                assert torch.equal(p, q[k])
        if huge == 1.0:
            member0 = [q[0].clone() for q in stacked.parameters()]
        else:
            assert all(torch.equal(a, q[0]) for a, q in zip(member0, stacked.parameters()))


def test_stacked_adam_idle_member_is_untouched():
    agents = [ActorCritic() for _ in range(2)]
    stacked = StackedActorCritic(agents, torch.device("cpu"))
    opt = StackedAdam(stacked.parameters(), lr=1e-2)
    grads = [torch.ones_like(p) for p in stacked.parameters()]
    before = [p[1].clone() for p in stacked.parameters()]
    opt.step(grads, active=[True, False])
    assert opt.steps == [1, 0]
    assert all(torch.equal(b, p[1]) for b, p in zip(before, stacked.parameters()))
    assert all(float(m[1].abs().max()) == 0.0 for m in opt.exp_avg)
    assert not torch.equal(before[0], stacked.parameters()[0][0])


def test_population_update_early_stops_each_member_as_ppo_update_does():
    """Two members, one with huge advantages (its KL passes target_kl after the first epoch), one with tiny:
    each member's result equals ppo_update on that member alone, epochs included."""
    cfg = PPOConfig(update_epochs=4, num_minibatches=2, target_kl=1e-4)
    b = 256
    agents = [ActorCritic(cost_critic=True) for _ in range(2)]
    solo = copy.deepcopy(agents)
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(2, b, 16, generator=g)
    actions = torch.randint(0, 5, (2, b), generator=g)
    with torch.no_grad():
        logprobs = torch.stack([a.evaluate(obs[k], actions[k])[0] for k, a in enumerate(agents)])
    adv = torch.randn(2, b, generator=g) * torch.tensor([[100.0], [1e-4]])
    ret, cret = torch.randn(2, b, generator=g), torch.randn(2, b, generator=g)
    stacked = StackedActorCritic(agents, torch.device("cpu"))
    opt = StackedAdam(stacked.parameters(), lr=1e-3, eps=1e-5)
    batch = Batch(obs, actions, logprobs, adv, ret, cret)
    stats = population_update(stacked, opt, batch, cfg, [torch.Generator().manual_seed(s) for s in (5, 6)])
    for k, s in enumerate((5, 6)):
        o = torch.optim.Adam(solo[k].parameters(), lr=1e-3, eps=1e-5)
        one = Batch(obs[k], actions[k], logprobs[k], adv[k], ret[k], cret[k])
        ref = ppo_update(solo[k], o, one, cfg, torch.Generator().manual_seed(s))
        assert ref["epochs"] == stats[k]["epochs"]
        for key in ("policy_loss", "value_loss", "approx_kl_mean", "clip_fraction"):
            assert ref[key] == stats[k][key], key
        for p, q in zip(solo[k].parameters(), stacked.parameters()):
            assert torch.equal(p, q[k])
    assert stats[0]["epochs"] < stats[1]["epochs"] == 4.0


# --- member independence -----------------------------------------------------------------------------


def test_member_equals_solo_train_whatever_the_other_members(short_episodes, monkeypatch):
    """Member s of [s, a, b] == member s of [s, c, d] == member s of [x, s] (another K) == train(s),
    bit for bit, with truncations, moving multipliers and early stopping in play."""
    cfgs = lambda seeds: [replace(TINY, seed=s) for s in seeds]  # noqa: E731
    epochs = []

    def recording_update(*args, **kwargs):
        stats = ppo_update(*args, **kwargs)
        epochs.append(stats["epochs"])
        return stats

    monkeypatch.setattr(ppo_module, "ppo_update", recording_update)
    solo = train(replace(TINY, seed=3))
    assert min(epochs) < TINY.ppo.update_epochs == max(epochs)  # target_kl stopped some updates early
    assert solo.curve["success"][-1] == 0.0  # every episode hit the 30-step limit (the bootstrap ran)
    first = train_population(cfgs([3, 5, 9]))
    other = train_population(cfgs([3, 8, 1]))
    k2 = train_population(cfgs([7, 3]))
    _same(first[0], other[0])
    _same(first[0], k2[1])
    _same(first[0], solo)
    lams = [r.curve["lambda"] for r in first]
    assert max(lams[0]) > 0 and lams[0] != lams[1]  # per-member multipliers, each as in its solo run
    assert first[1].curve["return"] != first[0].curve["return"]
    assert set(first[0].curve) == set(solo.curve)


@pytest.mark.slow
def test_ppo_member_of_a_chunked_population_equals_solo(monkeypatch):
    """K = 5 in update passes of 2, 2 and 1 members; plain PPO (no cost critic, no target_kl)."""
    monkeypatch.setattr(population_module, "UPDATE_CHUNK", 2)
    cfg = replace(TINY, algo="ppo", total_timesteps=512, ppo=replace(TINY.ppo, target_kl=None))
    cfg = replace(cfg, eval_every=1, eval_every_episodes=2)  # the periodic greedy evaluation too
    pop = train_population([replace(cfg, seed=s) for s in (0, 1, 2, 3, 4)])
    _same(pop[4], train(replace(cfg, seed=4)))
    assert pop[4].agent.cost_critic is None and pop[4].curve["eval_success"][-1] is not None


@pytest.mark.slow
def test_certify_member_depends_only_on_seed_and_k():
    """With the property loss (per member, through functional_call): same K => bit-identical; and close to
    train (its gradient is summed with PPO's in an order that may differ from train's)."""
    cert = CertifyConfig(warmup=0.25, falsify_every=2, samples=16, ibp_boxes=2, falsify_starts=4)
    cfg = replace(TINY, total_timesteps=768, certify=cert, ppo=replace(TINY.ppo, update_epochs=2))
    a = train_population([replace(cfg, seed=s) for s in (3, 5)])
    b = train_population([replace(cfg, seed=s) for s in (3, 8)])
    _same(a[0], b[0])
    assert a[0].property_loss is not a[1].property_loss
    assert a[0].curve["property_violation"][-1] is not None
    solo = train(replace(cfg, seed=3))
    for p, q in zip(solo.agent.parameters(), a[0].agent.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_results_are_plain_agents_with_train_curves(tmp_path):
    from colonverify.train.onnx_export import export_onnx

    calls = []
    configs = [replace(TINY, seed=s, total_timesteps=512) for s in (0, 1)]
    live = []
    res = train_population(
        configs, progress=lambda done, total, metrics: (calls.append((done, total)), live.append(metrics))
    )
    assert len(res) == 2 and res[0].env_steps == 512
    assert calls == [(256, 512), (512, 512)]  # one member's env steps (all advance together)
    assert live[-1] == [{k: r.curve[k][-1] for k in ("return", "cost", "success", "lambda")} for r in res]
    agent = res[0].agent
    assert isinstance(agent, ActorCritic) and isinstance(agent.actor, nn.Sequential)
    assert all(p.device.type == "cpu" for p in agent.parameters())
    net = export_onnx(agent.actor, tmp_path / "m.onnx")
    x = np.random.default_rng(0).random((4, 16)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(net.forward(x), agent.actor(torch.from_numpy(x)).numpy(), atol=1e-5)
    for key in DIAGNOSTICS:
        assert len(res[0].curve[key]) == 2, key
    assert res[0].curve["sps"][0] > 0 and res[0].wall_time_s > 0


def test_train_curve_has_the_diagnostics():
    res = train(replace(TINY, total_timesteps=512))
    for key in DIAGNOSTICS:
        assert len(res.curve[key]) == 2, key
    assert 0.0 <= res.curve["clip_fraction"][0] <= 1.0 and res.curve["approx_kl"][0] >= 0.0
    assert res.curve["entropy"][0] == pytest.approx(np.log(5), rel=0.05)  # near-uniform initial policy
    assert res.curve["explained_variance"][0] is None or res.curve["explained_variance"][0] <= 1.0


# --- validation and sizing ---------------------------------------------------------------------------


def test_configs_must_differ_in_seed_only():
    check_population([TINY, replace(TINY, seed=4)])
    with pytest.raises(ValueError, match="total_timesteps"):
        check_population([TINY, replace(TINY, seed=1, total_timesteps=2048)])
    with pytest.raises(ValueError, match="ppo"):
        train_population([TINY, replace(TINY, ppo=replace(TINY.ppo, num_envs=4))])
    with pytest.raises(ValueError):
        train_population([])


def test_device_checks():
    with pytest.raises(ValueError, match="unknown device"):
        train_population([TINY], device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            train_population([TINY], device="cuda")


def test_auto_population():
    assert auto_population(300, 2) == 32
    assert auto_population(4, 2) == 2
    assert auto_population(1, 8) == 1
    assert auto_population(33, 1) == 32
    assert auto_population(0, 2) == 1
