"""Discover the models of a pool folder, their training sidecars and their groups.

A pool is one model file or a folder searched recursively for ``*.onnx`` / ``*.pt`` / ``*.pth`` / ``*.zip``,
hidden parts skipped, sorted by path (the rule of ``select`` and ``eval``). ``NAME.json`` next to a model
is its training sidecar; a model's group (a row of Table II) is its algorithm, else its folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.loaders import MODEL_SUFFIXES

METRIC_KEYS: tuple[str, ...] = ("algo", "seed", "colon", "success_rate", "mean_contacts", "mean_cost")
METRIC_KEYS += ("normalized_distance", "mean_path_ratio", "env_steps")
"""Sidecar fields copied into a model's ``metrics`` (``select --json``) and used for ranking."""


@dataclass(frozen=True)
class PoolModel:
    """One model file of a pool."""

    path: Path  # as found below the pool path given by the user
    rel: str  # relative to the pool root, with ``/`` separators (stable across machines)
    group: str  # the Table II row (``group_of``)
    sidecar: dict[str, Any] | None = field(default=None, compare=False, repr=False)  # ``NAME.json``

    @property
    def metrics(self) -> dict[str, Any]:
        """The sidecar's ranking metrics (empty without a sidecar)."""
        side = self.sidecar or {}
        return {k: side[k] for k in METRIC_KEYS if k in side}


def read_sidecar(model: Path) -> dict[str, Any] | None:
    """``NAME.json`` next to model ``NAME.*`` as a dict (None when absent, unreadable or not an object)."""
    side = Path(model).with_suffix(".json")
    if not side.is_file():
        return None
    try:
        doc = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def pool_files(pool: Path) -> tuple[list[Path], Path]:
    """The model files of a pool (see the module doc) and the folder their relative paths start from
    (``pool.parent`` for a model file). Raises UsageError for a missing path, a file that is not a model,
    or a folder without models."""
    pool = Path(pool)
    if not pool.exists():
        raise UsageError(f"{pool}: no such pool folder")
    if pool.is_file():
        if pool.suffix.lower() not in MODEL_SUFFIXES:
            raise UsageError(
                f"{pool}: not a pool folder or model file (expected {', '.join(MODEL_SUFFIXES)})"
            )
        return [pool], pool.parent
    files = sorted(
        p
        for p in pool.rglob("*")
        if p.suffix.lower() in MODEL_SUFFIXES
        and p.is_file()
        and not any(part.startswith(".") for part in p.relative_to(pool).parts)
    )
    if not files:
        raise UsageError(f"{pool}: the pool holds no models ({', '.join('*' + s for s in MODEL_SUFFIXES)})")
    return files, pool


def discover(pool: Path) -> list[PoolModel]:
    """Every model of ``pool`` (``pool_files``, whose UsageError it raises) with its path, sidecar, group."""
    files, root = pool_files(pool)
    models = []
    for f in files:
        side = read_sidecar(f)
        folder = f.parent.name if f.parent != root else (root.resolve().name or "pool")
        group = group_of(side, folder)
        models.append(PoolModel(f, f.relative_to(root).as_posix(), group, side))
    return models


def group_of(side: dict | None, folder: str) -> str:
    """Table II row of a model: its algorithm (``+certify`` when verification-guided), else its folder."""
    if not side or not side.get("algo"):
        return folder
    certify = isinstance(side.get("config"), dict) and side["config"].get("certify") is not None
    return f"{side['algo']}+certify" if certify else str(side["algo"])
