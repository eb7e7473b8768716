"""Evaluate a pool (or one model) on several colons: the paper's Table I metrics, as rows, CSV and a summary.

Per (model, colon): success rate, mean contacts per episode (the cost) and the normalised distance
(``colonverify.env.baselines.evaluate_policy``: mean final centreline progress, 1 at the colon end), with
the greedy (argmax) policy of the exported ONNX as loaded by the verification loader.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import UsageError

ROW_KEYS = (
    "model",
    "algo",
    "seed",
    "colon",
    "episodes",
    "success_rate",
    "mean_contacts",
    "normalized_distance",
    "mean_path_ratio",
    "mean_steps",
)


def find_models(path: Path) -> list[Path]:
    """``path`` itself if it is a model file, else every ``*.onnx`` below the folder (sorted).

    Raises:
        UsageError: the path does not exist or holds no ONNX model.
    """
    if not path.exists():
        raise UsageError(f"{path}: no such pool folder or model file")
    if path.is_file():
        return [path]
    models = sorted(p for p in path.rglob("*.onnx") if p.is_file())
    if not models:
        raise UsageError(f"{path}: no .onnx models in this folder")
    return models


def read_sidecar(model: Path) -> dict[str, Any] | None:
    """The ``NAME.json`` next to ``NAME.onnx`` (None when absent or unreadable)."""
    side = model.with_suffix(".json")
    try:
        return json.loads(side.read_text())
    except (OSError, ValueError):
        return None


def evaluate_models(
    models: list[Path],
    colons: list[str],
    episodes: int,
    seed: int = 0,
    on_done: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (model, colon) with the keys of ``ROW_KEYS`` (``algo`` from the sidecar or "unknown")."""
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy
    from colonverify.env.geometry import make_colon
    from colonverify.errors import ModelLoadError
    from colonverify.loaders import load_model

    colon_objs = {c: make_colon(c) for c in colons}
    rows = []
    for model in models:
        side = read_sidecar(model) or {}
        loaded = load_model(model)
        try:
            policy = NetworkPolicy(loaded.network)
        except ValueError as exc:
            raise ModelLoadError(model, str(exc)) from None
        for colon in colons:
            ev = evaluate_policy(policy, colon_objs[colon], episodes=episodes, seed=seed)
            rows.append(
                {
                    "model": model.stem,
                    "algo": side.get("algo", "unknown"),
                    "seed": side.get("seed"),
                    "colon": colon,
                    "episodes": episodes,
                    "success_rate": ev["success_rate"],
                    "mean_contacts": ev["mean_contacts"],
                    "normalized_distance": ev["normalized_distance"],
                    "mean_path_ratio": ev["mean_path_ratio"],
                    "mean_steps": ev["mean_steps"],
                }
            )
            if on_done is not None:
                on_done(1)
    return rows


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and std over the models of each (algo, colon): success, contacts, distance, model count."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["algo"], r["colon"]), []).append(r)
    out = []
    for (algo, colon), rs in sorted(groups.items()):
        entry: dict[str, Any] = {"algo": algo, "colon": colon, "models": len(rs)}
        for key in ("success_rate", "mean_contacts", "normalized_distance"):
            vals = np.array([r[key] for r in rs], dtype=float)
            entry[key] = float(vals.mean())
            entry[key + "_std"] = float(vals.std())
        entry["share_90"] = float(np.mean([r["success_rate"] >= 0.9 for r in rs]))
        out.append(entry)
    return out


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    """All rows as CSV (columns ``ROW_KEYS``), written whole or not at all (``colonverify.atomic``)."""
    from colonverify.atomic import write_atomic

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(ROW_KEYS), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())
