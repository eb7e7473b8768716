"""Train pools in groups of K members (``--population``): grouping, per-member outcomes, resume of a group.

The batched learner (``colonverify.train.population``) is replaced by a stand-in that trains each member
with ``ppo.train``: these tests check the pool around it (which seeds form a group, what each member
writes, what a re-run skips), not the learner.
"""

from __future__ import annotations

import json
import sys
import types
from dataclasses import replace

import numpy as np
import pytest

from colonverify.cli.train import check_device, parse_population
from colonverify.errors import UsageError
from colonverify.train import seeds
from colonverify.train.config import PPOConfig, TrainConfig
from colonverify.train.seeds import (
    is_finished,
    pool_name,
    population_size,
    run_pool,
    sidecar_curve,
    train_members,
    train_one,
)

TINY = TrainConfig(
    algo="ppo",
    colon="colon0",
    total_timesteps=256,
    eval_episodes=2,
    ppo=PPOConfig(num_envs=8, num_steps=32, update_epochs=1, num_minibatches=2),
)


def stand_in(monkeypatch: pytest.MonkeyPatch, fail: set[int] | None = None, auto: int = 2) -> list:
    """Install a fake ``colonverify.train.population``; returns the list of its calls (seeds, device)."""
    from colonverify.train.ppo import train

    calls: list = []

    def train_population(configs, progress=None, device="cpu"):
        calls.append(([c.seed for c in configs], device))
        if fail and fail & {c.seed for c in configs}:
            raise RuntimeError("out of GPU memory")
        results = [train(c) for c in configs]
        for r in results:  # a diagnostic the pool has never heard of reaches the sidecar as it is
            r.curve["my_diagnostic"] = [float("nan"), np.float32(0.5)] + [1.0] * (len(r.curve["update"]) - 2)
        if progress is not None:
            progress(results[0].env_steps, results[0].env_steps)
        return results

    module = types.ModuleType("colonverify.train.population")
    module.train_population = train_population
    module.auto_population = lambda n_seeds, cores: auto
    monkeypatch.setitem(sys.modules, "colonverify.train.population", module)
    return calls


def names(seed_list: list[int]) -> list[str]:
    return [pool_name(TINY.algo, TINY.colon, s) for s in seed_list]


def test_groups_of_k_write_every_member_like_solo_training(tmp_path, monkeypatch) -> None:
    calls = stand_in(monkeypatch)
    out = tmp_path / "pool"
    outcomes = run_pool(TINY, [0, 1, 2], out, workers=1, show_progress=False, population=2)
    assert [o.status for o in outcomes] == ["trained"] * 3
    assert calls == [([0, 1], "cpu")]  # seed 2 is a group of one on the CPU: plain ppo.train
    assert all(is_finished(out, n) for n in names([0, 1, 2]))
    solo = tmp_path / "solo"
    solo.mkdir()
    train_one(replace(TINY, seed=1), solo)
    name = names([1])[0]
    assert (out / f"{name}.onnx").read_bytes() == (solo / f"{name}.onnx").read_bytes()
    side = json.loads((out / f"{name}.json").read_text())
    assert side["seed"] == 1 and side["config"] == json.loads(json.dumps(replace(TINY, seed=1).to_dict()))
    assert side["curve"]["my_diagnostic"][:2] == [None, 0.5]
    assert "wall_s" not in side["curve"] and {"update", "return", "cost"} <= set(side["curve"])
    solo_side = json.loads((solo / f"{name}.json").read_text())
    assert set(side["curve"]) == set(solo_side["curve"]) | {"my_diagnostic"}
    # a member on CUDA goes to the batched learner even alone (the stand-in trains on the CPU)
    run_pool(TINY, [3], out, workers=1, show_progress=False, population=2, device="cuda")
    assert calls[-1] == ([3], "cuda")


def test_a_group_reports_progress_on_one_channel_for_all_its_members(tmp_path, monkeypatch) -> None:
    stand_in(monkeypatch)
    seen: list = []
    configs = [replace(TINY, seed=s) for s in (4, 5)]
    outcomes = train_members(
        configs, tmp_path, lambda ch, done, total, metrics: seen.append((ch, done, total))
    )
    assert [o.status for o in outcomes] == ["trained", "trained"]
    channel = pool_name(TINY.algo, TINY.colon, 4) + "..s005 (2 seeds, mean)"
    assert [s for s in seen if seeds.phase_member(s[0]) is None] == [(channel, 512, 512)]  # both members
    # then each member's evaluation on a phase channel of its own, ended by done == total
    a, b = (f"evaluating {n}" for n in names([4, 5]))
    assert [s for s in seen if seeds.phase_member(s[0])] == [(a, 0, 1), (a, 1, 1), (b, 0, 1), (b, 1, 1)]


@pytest.mark.slow
def test_a_killed_group_resumes_its_unfinished_members(tmp_path, monkeypatch) -> None:
    calls = stand_in(monkeypatch)
    finish = seeds.finish_member

    def killed_at_seed_1(result, config, out, progress=None):
        if config.seed == 1:
            raise KeyboardInterrupt  # Ctrl-C after member 0 was written, before member 1
        return finish(result, config, out, progress)

    monkeypatch.setattr(seeds, "finish_member", killed_at_seed_1)
    with pytest.raises(KeyboardInterrupt):
        run_pool(TINY, [0, 1], tmp_path, workers=1, show_progress=False, population=2)
    monkeypatch.setattr(seeds, "finish_member", finish)
    assert is_finished(tmp_path, names([0])[0]) and not is_finished(tmp_path, names([1])[0])
    assert not list(tmp_path.glob("*.tmp"))
    again = run_pool(TINY, [0, 1, 2, 3], tmp_path, workers=1, show_progress=False, population=2)
    assert [o.status for o in again] == ["skipped", "trained", "trained", "trained"]
    assert calls == [([0, 1], "cpu"), ([1, 2], "cpu")]  # the finished member 0 is never retrained


def test_a_failed_group_fails_its_members_only(tmp_path, monkeypatch) -> None:
    stand_in(monkeypatch, fail={0})
    outcomes = run_pool(TINY, [0, 1, 2], tmp_path, workers=1, show_progress=False, population=2)
    assert [o.status for o in outcomes] == ["failed", "failed", "trained"]
    assert outcomes[0].error == "RuntimeError: out of GPU memory (population of seeds 0, 1)"
    assert not is_finished(tmp_path, names([0])[0]) and is_finished(tmp_path, names([2])[0])


def test_a_member_that_fails_to_finish_does_not_lose_the_others(tmp_path, monkeypatch) -> None:
    stand_in(monkeypatch)
    finish = seeds.finish_member

    def broken_export(result, config, out, progress=None):
        if config.seed == 0:
            raise ValueError("NaN in the actor")
        return finish(result, config, out, progress)

    monkeypatch.setattr(seeds, "finish_member", broken_export)
    outcomes = run_pool(TINY, [0, 1], tmp_path, workers=1, show_progress=False, population=2)
    assert [(o.status, o.error) for o in outcomes] == [
        ("failed", "ValueError: NaN in the actor"),
        ("trained", None),
    ]


def test_population_size_k_auto_and_the_fallback(monkeypatch) -> None:
    assert population_size(4, 10) == 4 and population_size(32, 3) == 3 and population_size(1, 5) == 1
    stand_in(monkeypatch, auto=8)
    assert population_size("auto", 20) == 8 and population_size("auto", 5) == 5
    monkeypatch.setitem(sys.modules, "colonverify.train.population", None)  # no population learner
    assert population_size("auto", 20) == 1
    for bad in (0, -2, True, 1.5, "4", "many"):
        with pytest.raises(UsageError, match="population must be a positive integer or auto"):
            population_size(bad, 3)


def test_parse_population_and_check_device() -> None:
    assert parse_population("auto") == "auto" and parse_population(" 16 ") == 16
    for bad in ("0", "-1", "x", "2.5", ""):
        with pytest.raises(UsageError, match="--population"):
            parse_population(bad)
    assert check_device("cpu") == "cpu" and check_device("cuda", available=False) == "cuda"
    with pytest.raises(UsageError, match="--device"):
        check_device("tpu")


def test_bad_population_or_device_fails_before_anything_is_written(tmp_path) -> None:
    with pytest.raises(UsageError, match="population must be"):
        run_pool(TINY, [0], tmp_path / "a", show_progress=False, population=0)
    with pytest.raises(UsageError, match="device must be one of cpu, cuda, got 'gpu'"):
        run_pool(TINY, [0], tmp_path / "b", show_progress=False, device="gpu")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_sidecar_curve_copies_every_key_json_safe() -> None:
    curve = {
        "update": [1, 2],
        "return": [float("nan"), 2.5],
        "lambda": [np.float64(0.25), float("inf")],
        "approx_kl": [np.float32(0.5), None],
        "steps": [np.int64(3), 4],
        "wall_s": [0.1, 0.2],
    }
    side = sidecar_curve(curve)
    assert side == {
        "update": [1, 2],
        "return": [None, 2.5],
        "lambda": [0.25, None],
        "approx_kl": [0.5, None],
        "steps": [3, 4],
    }
    assert type(side["steps"][0]) is int and type(side["approx_kl"][0]) is float
    json.dumps(side, allow_nan=False)
