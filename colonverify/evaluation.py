"""Evaluate a pool (or one model) on several colons: the paper's Table I metrics, as rows, CSV and a summary.

Per (model, colon): success rate, mean contacts per episode (the cost) and the normalised distance
(``colonverify.env.baselines.evaluate_policy``: the fraction of the centreline covered, 1 at the colon
end), with the greedy (argmax) policy of the exported ONNX as loaded by the verification loader.

A row names its model by the path relative to the pool (``lppo_cert/lppo_colon3_s000.onnx``: two files of
the same name in two folders stay two models) and carries the model's ``group``, the one ``select``'s
Table II uses (``colonverify.pool.group_of``: ``lppo+certify`` for ``train --certify`` policies,
apart from plain ``lppo``). Summaries, figures and the report's Table I group by it (``row_group``).
The models are those of ``colonverify.pool.discover``, the rule ``select`` uses too.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.pool import PoolModel, group_of, read_sidecar

ROW_KEYS = (
    "model",
    "path",
    "group",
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


def row_group(row: dict[str, Any]) -> str:
    """The group of an evaluation row: its ``group`` (``group_of``), else (a CSV written before rows had
    one) its ``algo``, else ``unknown``."""
    return str(row.get("group") or row.get("algo") or "unknown")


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
    """One row per (model, colon) with the keys of ``ROW_KEYS`` (``algo`` from the sidecar or "unknown").

    ``models`` are ``PoolModel`` s (``colonverify.pool.discover``) or model paths. ``model`` is the path
    relative to the pool (a bare path: its file name), ``path`` the file as typed from the current
    directory, ``group`` the model's group (``colonverify.pool.group_of``).
    """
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
            rows.append(
                {
                    "model": pm.rel,
                    "path": display_path(model),
                    "group": pm.group,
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
    """Mean and std over the models of each (group, colon): success, contacts, distance, model count.

    The group is ``row_group`` (``lppo`` and ``lppo+certify`` apart); an entry's ``std`` over one model is
    0 by definition, so tables show the mean alone where ``models`` is 1.
    """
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
