"""The figures of a trained pool: learning curves (from the sidecars) and the greedy evaluation (Table I).

Both group the models as ``select``'s Table II does (``colonverify.pool.group_of``) and say in the figure
what they leave out. Used by ``eval --curves`` / ``--eval-plot`` and ``select --report``.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.atomic import write_atomic
from colonverify.evaluation import row_group

ALGO_LABELS = {"ppo": "PPO", "lppo": "L-PPO"}
"""How figures name the algorithms of ``TrainConfig.algo``."""

FEW_POINTS = 30
"""Curves with at most this many finite points are drawn with markers (a lone point is still seen)."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig: Any) -> bytes:
    """``fig`` as PNG bytes (110 dpi); the figure is closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    pyplot().close(fig)
    return buf.getvalue()


def algo_label(algo: str) -> str:
    """``PPO`` / ``L-PPO`` for the known algorithms (``L-PPO+certify`` for the group ``lppo+certify``),
    else the name as it is."""
    base, plus, rest = algo.partition("+")
    return ALGO_LABELS.get(base, base) + plus + rest


def group_series(docs: Sequence[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, mean, std)`` of curve ``key`` over a group's sidecars (cut to the shortest curve), at the
    updates where some member had a value (None: no episode finished yet); all empty if none ever had."""
    shortest = min(docs, key=lambda d: len(d["curve"][key]))["curve"]
    n = len(shortest[key])
    x = np.asarray(shortest["env_steps"] if "env_steps" in shortest else shortest["update"], dtype=float)[:n]
    vals = np.array([[np.nan if v is None else v for v in d["curve"][key][:n]] for d in docs], dtype=float)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # 'mean of empty slice' before the first episode
        mean, std = np.nanmean(vals, axis=0), np.nanstd(vals, axis=0)
    ok = np.isfinite(mean)
    return x[ok], mean[ok], std[ok]


def _has_curve(doc: dict[str, Any] | None) -> bool:
    curve = (doc or {}).get("curve") or {}
    return isinstance(curve.get("return"), list) and isinstance(curve.get("cost"), list)


def plot_curves(
    sidecars: Sequence[dict[str, Any]], out: Path, title: str | None = None,
    without_sidecar: Sequence[str] = (),
) -> list[str]:  # fmt: skip
    """``curves_figure`` drawn into the PNG ``out``; returns its notes on what is not drawn."""
    fig, notes = curves_figure(sidecars, title, without_sidecar)
    _save(fig, out)
    return notes


def curves_figure(
    sidecars: Sequence[dict[str, Any]], title: str | None = None, without_sidecar: Sequence[str] = ()
) -> tuple[Any, list[str]]:
    """Return and cost (mean ± std over each ``row_group``'s policies) against env steps, the cost panel
    marking each L-PPO cost threshold: the figure and the notes on what is not drawn (also at its foot).
    Raises ValueError when no sidecar has a learning curve."""
    plt = pyplot()
    groups: dict[str, list[dict[str, Any]]] = {}
    no_curve = list(without_sidecar)
    for doc in sidecars:
        if _has_curve(doc):
            groups.setdefault(row_group(doc), []).append(doc)
        else:
            no_curve.append(str(doc.get("name", "?")))
    if not groups:
        raise ValueError("no sidecar with a learning curve")
    notes = []
    if no_curve:
        notes.append(f"{len(no_curve)} model(s) without a learning curve, not drawn: {_names(no_curve)}")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    limits: set[float] = set()
    for algo, docs in sorted(groups.items()):
        label = f"{algo_label(algo)} (n={len(docs)})"
        drawn = False
        for ax, key in zip(axes, ("return", "cost"), strict=True):
            x, mean, std = group_series(docs, key)
            if not x.size:  # no member ever finished an episode: nothing to draw
                continue
            drawn = True
            marker = "o" if x.size <= FEW_POINTS else None
            line = ax.plot(x, mean, label=label, marker=marker, ms=3)[0]
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        if not drawn:
            notes.append(f"{label}: no episode finished during training, so no curve to draw")
        lppo = [d for d in docs if d.get("config", {}).get("algo") == "lppo"]
        limits.update(float(d["config"]["lagrange"]["cost_limit"]) for d in lppo)
    for limit in sorted(limits):
        axes[1].axhline(limit, color="k", ls="--", lw=1, label=f"cost threshold d = {limit:g}")
    axes[0].set_ylabel("episodic return")
    axes[1].set_ylabel("episodic cost (contact steps)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    colons = sorted({d.get("colon", "?") for docs in groups.values() for d in docs})
    fig.suptitle(title or f"learning curves on {', '.join(colons)} (mean ± std over seeds)")
    _foot(fig, notes)
    return fig, notes


def plot_evaluation(rows: Sequence[dict[str, Any]], out: Path, title: str | None = None) -> list[str]:
    """Per colon, success rate and mean contacts of each ``row_group``: bars (mean over its models) and a
    dot per model, into ``out``. Returns the notes on rows without a number (also at the figure's foot).
    Raises ValueError without rows."""
    if not rows:
        raise ValueError("no evaluation rows")
    plt = pyplot()
    colons = list(dict.fromkeys(r["colon"] for r in rows))
    algos = sorted({row_group(r) for r in rows})
    models = {a: {r.get("path", r["model"]) for r in rows if row_group(r) == a} for a in algos}
    panels = (
        ("success_rate", "success rate", (0.0, 1.05)),
        ("mean_contacts", "mean contacts per episode", None),
    )
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 2.4 * len(colons) + 3.5), 4.2), constrained_layout=True)
    width = 0.8 / len(algos)
    missing = {key: 0 for key, _, _ in panels}
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (key, ylabel, ylim) in zip(axes, panels, strict=True):
        for ai, algo in enumerate(algos):
            offset = (ai - (len(algos) - 1) / 2) * width
            means = []
            for ci, colon in enumerate(colons):
                cell = [r for r in rows if row_group(r) == algo and r["colon"] == colon]
                vals = [float(r[key]) for r in cell if r.get(key) is not None]
                missing[key] += len(cell) - len(vals)
                means.append(float(np.mean(vals)) if vals else np.nan)
                jitter = np.random.default_rng(ci * 101 + ai).uniform(-0.25, 0.25, len(vals)) * width
                ax.scatter(ci + offset + jitter, vals, s=12, color="black", zorder=3, linewidths=0)
            label = f"{algo_label(algo)} (n={len(models[algo])})"
            colour = cycle[ai % len(cycle)]
            ax.bar(np.arange(len(colons)) + offset, means, width, color=colour, alpha=0.85, label=label)
        ax.set_xticks(np.arange(len(colons)), colons)
        ax.set_ylabel(ylabel)
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.grid(axis="y", alpha=0.3)
    axes[0].scatter([], [], s=12, color="black", label="one model")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=9)
    episodes = sorted({e for r in rows if (e := r.get("episodes")) is not None})
    per = f"{episodes[0]} greedy episodes per model and colon" if len(episodes) == 1 else "greedy episodes"
    fig.suptitle(title or f"evaluation: bars = mean over models, dots = models ({per})")
    notes = [f"{n} (model, colon) row(s) without {key}" for key, n in missing.items() if n]
    _foot(fig, notes)
    _save(fig, out)
    return notes


def _names(names: Sequence[str], most: int = 6) -> str:
    shown = ", ".join(names[:most])
    return shown if len(names) <= most else f"{shown} and {len(names) - most} more"


def _foot(fig: Any, notes: Sequence[str]) -> None:
    """The notes on what is left out, under the axes (a dark red that reads on white)."""
    if notes:
        fig.supxlabel("not shown: " + "; ".join(notes), fontsize=8, color="#8b0000", wrap=True)


def _save(fig: Any, out: Path) -> None:
    data = png_bytes(fig)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, data)
