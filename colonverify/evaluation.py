"""Evaluate a pool (or one model) on several colons: the paper's Table I metrics, as rows, CSV and a summary.

Per (model, colon), the greedy policy of the exported file (``env.baselines.evaluate_policy``). A row
names its model by its path in the pool and carries its ``group`` (``colonverify.pool.group_of``).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.pool import PoolModel, group_of, read_sidecar

METRICS = ("success_rate", "mean_contacts", "normalized_distance", "mean_path_ratio", "mean_steps")
"""The ``evaluate_policy`` metrics of a row."""

ROW_KEYS = ("model", "path", "group", "algo", "seed", "colon", "episodes", *METRICS)


def row_group(row: dict[str, Any]) -> str:
    """The group of an evaluation row or a sidecar: its ``group`` when set, else ``group_of`` it (an old
    CSV row: its ``algo``; a sidecar: ``lppo+certify`` for ``train --certify`` policies), else ``unknown``."""
    return str(row.get("group") or group_of(row, "unknown"))


def _as_pool_model(model: PoolModel | str | Path) -> PoolModel:
    """``model`` as a ``PoolModel``: a bare path is named by its file name, grouped as ``discover`` would."""
    if isinstance(model, PoolModel):
        return model
    path = Path(model)
    side = read_sidecar(path)
    return PoolModel(path, path.name, group_of(side, path.resolve().parent.name or "pool"), side)


def evaluate_models(
    models: Sequence[PoolModel | str | Path],
    colons: list[str],
    episodes: int,
    seed: int = 0,
    on_done: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (model, colon) with the keys of ``ROW_KEYS``, of ``PoolModel`` s (``pool.discover``) or
    model paths: ``model`` is the path in the pool (a bare path: its file name), ``path`` the file as
    typed, ``algo`` and ``seed`` from the sidecar."""
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy
    from colonverify.env.geometry import make_colon
    from colonverify.errors import ModelLoadError
    from colonverify.loaders import load_model
    from colonverify.paths import display_path

    colon_objs = {c: make_colon(c) for c in colons}
    rows = []
    for entry in models:
        pm = _as_pool_model(entry)
        model, side = pm.path, pm.sidecar or {}
        loaded = load_model(model)
        try:
            policy = NetworkPolicy(loaded.network)
        except ValueError as exc:
            raise ModelLoadError(model, str(exc)) from None
        for colon in colons:
            ev = evaluate_policy(policy, colon_objs[colon], episodes=episodes, seed=seed)
            ident = (pm.rel, display_path(model), pm.group, side.get("algo", "unknown"), side.get("seed"))
            rows.append(dict(zip(ROW_KEYS, (*ident, colon, episodes, *(ev[key] for key in METRICS)))))
            if on_done is not None:
                on_done(1)
    return rows


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and std over the models of each (``row_group``, colon): success, contacts, distance, model
    count, and the share with success >= 0.9."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((row_group(r), r["colon"]), []).append(r)
    out = []
    for (group, colon), rs in sorted(groups.items()):
        entry: dict[str, Any] = {"group": group, "colon": colon, "models": len(rs)}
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
