"""``colonverify repair``: make an existing policy provably satisfy the properties, keeping its behaviour.

The policy (any file the loaders accept) becomes a float32 Linear/ReLU actor. The repair loop of
``colonverify.train.certify.repair_policy`` then alternates an exact check of the exported candidate
with updates on a distillation loss to the ORIGINAL policy's actions (on states the original visits in
the simulator, plus precondition samples where the original is already safe) and the property loss
(counterexamples, box samples, IBP sub-boxes), until every property is proved or the budget ends. The
best attempt is always written; its sidecar says whether it is verified.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.spec.property import Property
from colonverify.train.certify import CertifyConfig, certified, exact_certificate, repair_policy


def _metrics(ev: dict[str, Any]) -> dict[str, Any]:
    keys = ("success_rate", "mean_contacts", "normalized_distance", "mean_steps", "runtime")
    return {k: ev[k] for k in keys if k in ev}


def repair_model(
    model_path: Path,
    output: Path,
    props: list[Property],
    colon: str = "colon3",
    seed: int = 0,
    episodes: int = 50,
    rounds: int = 20,
    check_timeout: float = 30.0,
) -> dict[str, Any]:
    """Repair ``model_path`` into ``output`` (ONNX) and its sidecar; return the ``--json`` document."""
    import torch

    from colonverify.atomic import write_atomic
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy, visited_observations
    from colonverify.errors import ModelLoadError
    from colonverify.loaders import load_model
    from colonverify.train.export import actor_to_network, export_onnx, network_to_actor

    t0 = time.perf_counter()
    torch.manual_seed(seed)
    original = load_model(model_path)
    try:
        policy = NetworkPolicy(original.network)
    except ValueError as exc:
        raise ModelLoadError(model_path, str(exc)) from None
    cfg = replace(CertifyConfig(), repair_rounds=rounds, check_timeout=check_timeout, margin=0.05)
    before = evaluate_policy(policy, colon, episodes=episodes, seed=seed, properties=props)
    anchors = visited_observations(policy, colon, 10_000, seed=seed)
    held_out = visited_observations(policy, colon, 10_000, seed=seed + 10_007)
    rng = np.random.default_rng(seed)
    safe_samples = []  # precondition points where the original is already safe keep its action there
    for p in props:
        for region in p.regions:
            X = rng.uniform(region.box.lo, region.box.hi, (512, region.box.dim))
            Y = original.network.forward(X)
            ok = np.array([p.margin(x, y) < 0 for x, y in zip(X, Y)])
            safe_samples.append(X[ok])
    anchor_obs = np.vstack([anchors, *safe_samples])
    anchor_actions = np.argmax(original.network.forward(anchor_obs), axis=1)
    actor = network_to_actor(original.network)

    def export_check(a: Any) -> list[dict[str, Any]]:
        export_onnx(a, output)
        return exact_certificate(load_model(output), props, check_timeout)

    initial = exact_certificate(original, props, check_timeout)
    export_onnx(actor, output)
    result = repair_policy(
        actor, props, cfg, anchor_obs, seed, export_check, anchor_actions=anchor_actions, initial=initial
    )
    repaired = actor_to_network(actor)
    agreement = float(
        np.mean(np.argmax(repaired.forward(held_out), 1) == np.argmax(original.network.forward(held_out), 1))
    )
    after = evaluate_policy(NetworkPolicy(repaired), colon, episodes=episodes, seed=seed, properties=props)
    doc = {
        "model": str(model_path),
        "output": str(output),
        "verified": certified(result.certificate),
        "results": [{k: v for k, v in c.items() if k != "counterexample"} for c in result.certificate],
        "agreement": agreement,
        "agreement_states": int(len(held_out)),
        "rounds": result.rounds,
        "colon": colon,
        "before": _metrics(before),
        "after": _metrics(after),
        "original_sha256": original.sha256(),
        "time_s": round(time.perf_counter() - t0, 3),
    }
    write_atomic(output.with_suffix(".json"), json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return doc
