"""Learning curves of a pool: mean +- std of episodic return and cost per algorithm (paper's training figure).

The curves come from the sidecars (``curve.return`` / ``curve.cost``: per update, the mean over the episodes
that ended in that rollout). The cost panel draws each L-PPO cost threshold as a dashed line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

ALGO_LABELS = {"ppo": "PPO", "lppo": "L-PPO"}


def _stack(docs: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(x (T,), values (n, T)) over the shortest curve of the group; None becomes NaN."""
    n = min(len(d["curve"][key]) for d in docs)
    x = np.asarray(docs[0]["curve"].get("env_steps", docs[0]["curve"]["update"])[:n], dtype=float)
    vals = np.array([[np.nan if v is None else v for v in d["curve"][key][:n]] for d in docs], dtype=float)
    return x, vals


def plot_curves(sidecars: list[dict[str, Any]], out: Path, title: str | None = None) -> Path:
    """Draw return and cost (mean +- std over each algorithm's policies) against env steps into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[dict[str, Any]]] = {}
    for doc in sidecars:
        if doc.get("curve"):
            groups.setdefault(doc.get("algo", "unknown"), []).append(doc)
    if not groups:
        raise ValueError("no sidecar with a learning curve")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    limits: set[float] = set()
    for algo, docs in sorted(groups.items()):
        label = f"{ALGO_LABELS.get(algo, algo)} (n={len(docs)})"
        for ax, key in zip(axes, ("return", "cost"), strict=True):
            x, vals = _stack(docs, key)
            with np.errstate(all="ignore"), _quiet():
                mean, std = np.nanmean(vals, axis=0), np.nanstd(vals, axis=0)
            line = ax.plot(x, mean, label=label)[0]
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        lppo = [d for d in docs if d.get("config", {}).get("algo") == "lppo"]
        limits.update(float(d["config"]["lagrange"]["cost_limit"]) for d in lppo)
    for limit in sorted(limits):
        axes[1].axhline(limit, color="k", ls="--", lw=1, label=f"cost threshold d = {limit:g}")
    axes[0].set_ylabel("episodic return")
    axes[1].set_ylabel("episodic cost (contact steps)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend()
    colons = sorted({d.get("colon", "?") for docs in groups.values() for d in docs})
    fig.suptitle(title or f"learning curves on {', '.join(colons)} (mean +- std over seeds)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


class _quiet:
    """Silence numpy's 'mean of empty slice' warnings (columns before the first finished episode)."""

    def __enter__(self) -> None:
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: object) -> None:
        self._ctx.__exit__(*exc)
