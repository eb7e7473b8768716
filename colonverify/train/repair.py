"""``colonverify repair``: make an existing policy provably satisfy the properties, keeping its behaviour.

``patch`` (default) adds local patches on the violated boxes (``colonverify.train.patch``); ``finetune``
retrains the weights (``certify.repair_policy``). An unproved patch falls back to fine-tuning; a policy
already proved is written unchanged (method ``unchanged``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from colonverify.atomic import write_atomic
from colonverify.env.baselines import NetworkPolicy, evaluate_policy, visited_observations
from colonverify.errors import ModelLoadError
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Network
from colonverify.paths import display_path
from colonverify.properties.property import Property
from colonverify.train.certificate import PolicyCertificate, exact_certificate
from colonverify.train.certify import CertifyConfig, repair_policy
from colonverify.train.onnx_export import actor_to_network, export_onnx, network_to_actor
from colonverify.train.patch import BAND, patch_until_proved

METHODS = ("patch", "finetune")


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
    method: str = "patch",
    band: float = BAND,
) -> dict[str, Any]:
    """Repair ``model_path`` into ``output`` (ONNX) and its sidecar; return the ``--json`` document.
    Candidates are checked in a hidden file; only the final one is moved onto ``output`` (old sidecar
    removed first, new one written after), so an interrupted run never leaves a sidecar for other bytes."""
    work = output.with_name(f".{output.stem}.candidate.onnx")
    try:
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        t0 = time.perf_counter()
        torch.manual_seed(seed)
        original, policy = _load_original(model_path)
        before = evaluate_policy(policy, colon, episodes=episodes, seed=seed, properties=props)
        held_out = visited_observations(policy, colon, 10_000, seed=seed + 10_007)

        def write_check(net: Network) -> PolicyCertificate:
            save_onnx(net, work)
            return exact_certificate(load_model(work), props, check_timeout)

        initial = exact_certificate(original, props, check_timeout)
        used, rounds_used, n_patches = method, 0, 0
        repaired, cert = original.network, initial
        already_safe = initial.certified
        if already_safe:  # nothing to repair: written as it is (as ONNX), and that file checked again
            cert = write_check(original.network)
            already_safe = cert.certified
            used = "unchanged" if already_safe else used
        if method == "patch" and not already_safe:
            repaired, cert, rounds_used, n_patches = patch_until_proved(
                original.network, props, initial, write_check, band
            )
            if not cert.certified:
                used = "finetune"  # the patch was not proved: retrain the weights instead
        if used == "finetune":
            repaired, cert, rounds_used = _finetune(
                original, policy, props, colon, seed, rounds, check_timeout, work, initial
            )
        same = np.argmax(repaired.forward(held_out), 1) == np.argmax(original.network.forward(held_out), 1)
        after = evaluate_policy(
            NetworkPolicy(repaired), colon, episodes=episodes, seed=seed, properties=props
        )
        doc = {
            "model": display_path(model_path),
            "output": display_path(output),
            "verified": cert.certified,
            "method": used,
            "already_safe": already_safe,
            "results": cert.to_json(),
            "agreement": float(np.mean(same)),
            "agreement_states": int(len(held_out)),
            "rounds": rounds_used,
            "patches": n_patches if used == "patch" else 0,
            "band": band if used == "patch" else None,
            "hidden": list(repaired.hidden_sizes),
            "colon": colon,
            "before": _metrics(before),
            "after": _metrics(after),
            "original_sha256": original.sha256(),
            "time_s": round(time.perf_counter() - t0, 3),
        }
        _move_into_place(work, output, doc)
        return doc
    finally:
        work.unlink(missing_ok=True)


def _load_original(model_path: Path) -> tuple[Any, Any]:
    """The model to repair (a 4x4 policy: 16 inputs) and its greedy policy for the simulator."""
    original = load_model(model_path)
    if original.network.input_dim != 16:  # the repair loop runs the 4x4 simulator and its properties
        n_in = original.network.input_dim
        raise ModelLoadError(model_path, f"repair works on 4x4 policies (16 inputs); this one has {n_in}")
    try:
        policy = NetworkPolicy(original.network)
    except ValueError as exc:
        raise ModelLoadError(model_path, str(exc)) from None
    return original, policy


def _finetune(
    original: Any, policy: Any, props: list[Property], colon: str, seed: int, rounds: int,
    check_timeout: float, work: Path, initial: PolicyCertificate,
) -> tuple[Network, PolicyCertificate, int]:  # fmt: skip
    """Retrain the weights (``repair_policy``), checking each candidate in ``work``; network, cert, rounds."""
    cfg = replace(CertifyConfig(), repair_rounds=rounds, check_timeout=check_timeout, margin=0.05)
    anchors = visited_observations(policy, colon, 10_000, seed=seed)
    safe_samples = _safe_samples(original.network, props, np.random.default_rng(seed))
    actor = network_to_actor(original.network)

    def export_check(a: Any) -> PolicyCertificate:
        export_onnx(a, work)
        return exact_certificate(load_model(work), props, check_timeout)

    export_onnx(actor, work)
    result = repair_policy(
        actor, props, cfg, np.vstack([anchors, *safe_samples]), seed, export_check, initial=initial
    )
    return actor_to_network(actor), result.certificate, result.rounds


def _safe_samples(net: Network, props: list[Property], rng: np.random.Generator) -> list[np.ndarray]:
    """Per property region, 512 precondition points less the ones ``net`` violates: where the original is
    already safe, fine-tuning keeps its scores."""
    safe_samples = []
    for p in props:
        for region in p.regions:
            X = rng.uniform(region.box.lo, region.box.hi, (512, region.box.dim))
            ok = np.array([p.margin(x, y) < 0 for x, y in zip(X, net.forward(X))])
            safe_samples.append(X[ok])
    return safe_samples


def _move_into_place(work: Path, output: Path, doc: dict[str, Any]) -> None:
    """``work`` (the candidate the document is about) becomes ``output``; its sidecar is written after."""
    sidecar = output.with_suffix(".json")
    sidecar.unlink(missing_ok=True)  # from here on no sidecar vouches for bytes it was not written for
    os.replace(work, output)
    write_atomic(sidecar, json.dumps(doc, indent=1, allow_nan=False) + "\n")
