"""Discover the models of a pool folder, their training sidecars and their groups.

The pool rule, the one ``select`` and ``eval`` both use (``pool_files``): a pool is either one model file
(``*.onnx`` / ``*.pt`` / ``*.pth`` / SB3 ``*.zip``) or a folder searched recursively for such files,
skipping hidden files and folders (such as the results store ``.colonverify/``), sorted by path.
``NAME.json`` next to ``NAME.onnx`` is the sidecar written by ``colonverify train`` (``read_sidecar``); a
model without one is still verified, it just has no metrics. The group of a model (a row of Table II) is
the sidecar's ``algo`` (``lppo+certify`` for ``train --certify`` policies), else the name of the folder
that holds the model.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.loaders import MODEL_SUFFIXES

METRIC_KEYS = (
    "algo",
    "seed",
    "colon",
    "success_rate",
    "mean_contacts",
    "mean_cost",
    "normalized_distance",
    "mean_path_ratio",
    "env_steps",
)
"""Sidecar fields copied into a model's ``metrics`` (``select --json``) and used for ranking."""


@dataclass(frozen=True)
class PoolModel:
    """One model file of a pool."""

    path: Path
    """The file, as found below the pool path given by the user."""
    rel: str
    """Path relative to the pool root, with ``/`` separators (stable across machines)."""
    group: str
    """Table II row: sidecar ``algo``, else the parent folder's name."""
    sidecar: dict[str, Any] | None = field(default=None, compare=False, repr=False)
    """The parsed ``NAME.json`` (None when absent or unreadable)."""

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
    """The model files of a pool and the folder their relative paths start from (see the module doc).

    Returns ``([pool], pool.parent)`` for a model file, else every model below the folder (hidden parts
    skipped), sorted, and the folder itself.

    Raises:
        UsageError: the path is missing, is not a model file or folder, or the folder holds no model.
    """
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
    """Every model of ``pool`` (``pool_files``) with its relative path, sidecar and group.

    Raises:
        UsageError: the path is missing, is not a model file or folder, or the folder holds no model.
    """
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
