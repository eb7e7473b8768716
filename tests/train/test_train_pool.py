"""Determinism, seeds parsing, resume and the process pool (tiny budgets: a few hundred env steps)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from suite import fast_and_slow

from colonverify.errors import UsageError
from colonverify.train.config import PPOConfig, TrainConfig
from colonverify.train.seeds import is_finished, parse_seeds, pool_name, run_pool, train_one

TINY = TrainConfig(
    algo="lppo",
    colon="colon0",
    total_timesteps=512,
    eval_episodes=3,
    ppo=PPOConfig(num_envs=8, num_steps=32, update_epochs=2, num_minibatches=2),
)


TIMINGS = ("sps",)
"""Curve keys that are timings (steps per second): equal runs differ there and only there."""


def untimed(curve: dict) -> dict:
    return {k: v for k, v in curve.items() if k not in TIMINGS}


def test_parse_seeds_forms():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("0,3,5") == [0, 3, 5]
    assert parse_seeds("7") == [7]
    assert parse_seeds("5,0-2,2") == [0, 1, 2, 5]


@pytest.mark.parametrize("bad", ["", "a", "3-1", "1-", "0,,2", "-1", "1.5"])
def test_parse_seeds_rejects_malformed(bad):
    with pytest.raises(UsageError):
        parse_seeds(bad)


def test_pool_name():
    assert pool_name("lppo", "colon3", 7) == "lppo_colon3_s007"
    assert pool_name("ppo", "random:12", 123) == "ppo_random-12_s123"


@pytest.mark.parametrize("algo", fast_and_slow(["ppo", "lppo"], fast={"lppo"}))
def test_same_seed_and_config_give_identical_onnx(tmp_path, algo):
    cfg = replace(TINY, algo=algo, seed=3)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b, c):
        d.mkdir()
    doc_a = train_one(cfg, a)
    doc_b = train_one(cfg, b)
    train_one(replace(cfg, seed=4), c)
    name = pool_name(algo, "colon0", 3)
    assert (a / f"{name}.onnx").read_bytes() == (b / f"{name}.onnx").read_bytes()
    assert untimed(doc_a["curve"]) == untimed(doc_b["curve"])
    assert doc_a["success_rate"] == doc_b["success_rate"]
    other = (c / f"{pool_name(algo, 'colon0', 4)}.onnx").read_bytes()
    assert other != (a / f"{name}.onnx").read_bytes()


def test_sidecar_keys_and_types(tmp_path):
    doc = train_one(TINY, tmp_path)
    side = json.loads((tmp_path / f"{doc['name']}.json").read_text())
    required = {
        "name",
        "algo",
        "seed",
        "colon",
        "config",
        "version",
        "env_steps",
        "wall_time_s",
        "success_rate",
        "mean_contacts",
        "mean_cost",
        "normalized_distance",
        "curve",
    }
    assert required <= set(side)
    assert side["env_steps"] == 512 and side["algo"] == "lppo" and side["seed"] == 0
    assert set(side["curve"]) >= {"update", "return", "cost"}
    assert len(side["curve"]["update"]) == len(side["curve"]["return"]) == len(side["curve"]["cost"]) == 2
    assert TrainConfig.from_dict(side["config"]) == TINY
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.slow
def test_resume_retrains_an_unfinished_seed_and_skips_finished(tmp_path):
    first = run_pool(TINY, [0, 1], tmp_path, workers=1, show_progress=False)
    assert [o.status for o in first] == ["trained", "trained"]
    name1 = pool_name("lppo", "colon0", 1)
    (tmp_path / f"{name1}.json").unlink()  # as if interrupted between the ONNX and the sidecar
    assert not is_finished(tmp_path, name1)
    second = run_pool(TINY, [0, 1], tmp_path, workers=1, show_progress=False)
    assert [o.status for o in second] == ["skipped", "trained"]


@pytest.mark.slow
def test_process_pool_matches_inline_training(tmp_path):
    """Two spawned workers produce the same bytes as training in this process."""
    outcomes = run_pool(TINY, [0, 1], tmp_path / "par", workers=2, show_progress=False)
    assert [o.status for o in outcomes] == ["trained", "trained"]
    train_one(replace(TINY, seed=1), _mk(tmp_path / "seq"))
    name = pool_name("lppo", "colon0", 1)
    par = (tmp_path / "par" / f"{name}.onnx").read_bytes()
    assert par == (tmp_path / "seq" / f"{name}.onnx").read_bytes()


def _mk(path):
    path.mkdir(parents=True)
    return path


def test_out_is_a_file_is_usage_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(UsageError):
        run_pool(TINY, [0], f, workers=1, show_progress=False)
