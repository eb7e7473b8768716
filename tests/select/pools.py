"""Tiny pools for the ``select`` tests: 16-12-5 ReLU policies written straight to ONNX (no torch)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network


def tiny_policy(seed: int, safe: bool = False) -> Network:
    """A random 16-12-5 net; ``safe`` adds 50 to the ``center`` logit: no forbidden action is ever chosen."""
    rng = np.random.default_rng(seed)
    W1, b1 = rng.normal(0, 0.5, (12, 16)), rng.normal(0, 0.1, 12)
    W2, b2 = rng.normal(0, 0.5, (5, 12)), rng.normal(0, 0.1, 5)
    if safe:
        b2 = b2 + np.array([50.0, 0, 0, 0, 0])
    return Network((Affine(W1, b1), Affine(W2, b2)))


def write_model(folder: Path, name: str, seed: int, safe: bool = False, sidecar: dict | None = None) -> Path:
    """``folder/name.onnx`` (+ ``name.json`` when ``sidecar`` is given)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.onnx"
    save_onnx(tiny_policy(seed, safe), path)
    if sidecar is not None:
        (folder / f"{name}.json").write_text(json.dumps({"name": name, **sidecar}))
    return path


def make_tiny_pool(folder: Path) -> Path:
    """The ``tiny_pool`` fixture's pool, written to ``folder/pool`` (for fixtures of a wider scope)."""
    pool = folder / "pool"
    for s in range(2):
        write_model(
            pool / "ppo",
            f"ppo_s{s}",
            s,
            sidecar={
                "algo": "ppo",
                "seed": s,
                "success_rate": 0.9,
                "mean_contacts": 10.0 + s,
                "normalized_distance": 1.0,
            },
        )
    write_model(
        pool / "lppo",
        "lppo_s0",
        10,
        safe=True,
        sidecar={
            "algo": "lppo",
            "seed": 0,
            "success_rate": 0.95,
            "mean_contacts": 30.0,
            "normalized_distance": 1.0,
        },
    )
    write_model(
        pool / "lppo",
        "lppo_s1",
        11,
        safe=True,
        sidecar={
            "algo": "lppo",
            "seed": 1,
            "success_rate": 0.95,
            "mean_contacts": 20.0,
            "normalized_distance": 1.0,
        },
    )
    write_model(pool / "extra", "nosidecar", 12, safe=True)
    return pool
