"""``select --report DIR``: one self-contained ``report.html`` (the tables of ``select.tables``, figures as
embedded base64 PNGs). A folder gets the PNGs, ``table1.csv`` and ``table2.csv`` too; a path ending in
``.html`` (or an existing file) is the page alone.
"""

from __future__ import annotations

import base64
import html
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.atomic import write_atomic
from colonverify.figures import ACTION_ARROWS, OUTLINE_COLOUR, constrained_cells, showing_note, text_colour_on
from colonverify.loaders import load_network
from colonverify.numbers import format_seconds, significant
from colonverify.observation import ACTION_NAMES, grid_side
from colonverify.paths import display_path
from colonverify.pool_figures import curves_figure, png_bytes, pyplot
from colonverify.properties.actions import forbidden_action_indices
from colonverify.properties.property import Box, Property
from colonverify.select.ranking import ModelResult, violation_rate
from colonverify.select.tables import (
    TABLE_TWO_TAIL,
    csv_text,
    not_safe_rows,
    safe_rows,
    table_one,
    table_two_rows,
)
from colonverify.verify.count import format_rate
from colonverify.verify.pair import PairResult
from colonverify.verify.verdict import Status

MAX_ADVERSARIAL = 8
"""Counterexample figures a report draws at most (those with the largest margins)."""


def report_paths(out: Path) -> tuple[Path, Path | None]:
    """``(html file, folder for the PNGs or None)`` of a ``--report`` target (module docstring)."""
    if out.is_file() or out.suffix.lower() in (".html", ".htm"):
        return out, None
    return out / "report.html", out


def _save(fig: Any, folder: Path | None, name: str) -> str:
    """The figure as base64 PNG, also written to ``folder / name`` with a folder."""
    data = png_bytes(fig)
    if folder is not None:
        write_atomic(folder / name, data)
    return base64.b64encode(data).decode()


def _box_of(prop: Property, x: np.ndarray) -> Box:
    """The precondition box that holds ``x`` (the first box when none does)."""
    return next((r.box for r in prop.regions if r.box.contains(x, tol=1e-9)), prop.regions[0].box)


def nearby_safe_input(net: Any, prop: Property, x: np.ndarray, seed: int = 0) -> np.ndarray | None:
    """The nearest of ~3000 samples around ``x`` (inside its precondition box) that is not violating."""
    rng = np.random.default_rng(seed)
    box = _box_of(prop, x)
    for radius in (0.02, 0.05, 0.1, 0.2, 0.4, 1.0):
        cand = box.clip(x + radius * rng.uniform(-1.0, 1.0, size=(512, x.size)))
        ys = net.forward(cand)
        ok = [i for i in range(len(cand)) if prop.margin(cand[i], ys[i]) < 0]
        if ok:
            dist = np.linalg.norm(cand[ok] - x, axis=1)
            return cand[ok[int(np.argmin(dist))]]
    return None


def action_label(k: int, n_outputs: int) -> str:
    """The colon action's name (``up``) for a 5-output policy, else ``a{k}``."""
    return ACTION_NAMES[k] if n_outputs == len(ACTION_NAMES) else f"a{k}"


def forbidden_actions(prop: Property) -> list[str]:
    """The actions a property forbids when its unsafe sets are "the policy picks action a"
    (``colonverify.properties.actions.picks_action``); empty for any other output constraint."""
    return [action_label(k, prop.n_outputs) for k in forbidden_action_indices(prop)]


def _heatmap(ax: Any, x: np.ndarray, y: np.ndarray, title: str, prop: Property | None) -> None:
    """A 4x4 input as a grey brightness image with its values (black on light, white on dark cells), the
    cells the property constrains outlined, an arrow for the chosen action and the two best scores."""
    from matplotlib.patches import Rectangle

    side = grid_side(x.size)
    img = x.reshape(side, side) if side else x.reshape(1, -1)
    ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0)
    for (i, j), v in np.ndenumerate(img):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=8, color=text_colour_on("gray", v))
    if prop is not None and prop.n_inputs == x.size:
        box = _box_of(prop, x)
        for flat in np.flatnonzero(constrained_cells(box.lo, box.hi)):
            i, j = divmod(int(flat), img.shape[1])
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor=OUTLINE_COLOUR, lw=2.5))
    order = np.argsort(-y)
    action, runner_up = int(order[0]), int(order[1]) if len(y) > 1 else None
    name = action_label(action, len(y))
    if name in ACTION_ARROWS and img.shape[0] > 1:
        import matplotlib.patheffects as pe

        dx, dy = ACTION_ARROWS[name]
        c = (img.shape[1] - 1) / 2, (img.shape[0] - 1) / 2
        halo = [pe.withStroke(linewidth=5, foreground="white")]
        arrow = {"arrowstyle": "-|>", "color": OUTLINE_COLOUR, "lw": 3, "path_effects": halo}
        ax.annotate("", xy=(c[0] + 1.3 * dx, c[1] + 1.3 * dy), xytext=c, arrowprops=arrow)
    scores = f"score {y[action]:.2f}"
    if runner_up is not None:
        scores += f", next {action_label(runner_up, len(y))} {y[runner_up]:.2f}"
    ax.set_title(f"{title}\npicks {name} ({scores})", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def counterexample_cases(results: list[ModelResult]) -> list[tuple[ModelResult, PairResult]]:
    """Every (model, violated result with a counterexample), the largest margin first (the clearest
    violations; a missing margin sorts last)."""
    cases = [(m, r) for m in results for r in m.violated if r.verdict.counterexample is not None]

    def margin(case: tuple[ModelResult, PairResult]) -> float:
        value = _shown_margin(case[1])
        return -float(value) if isinstance(value, (int, float)) and np.isfinite(value) else np.inf

    return sorted(cases, key=margin)


def _shown_margin(r: PairResult) -> float | None:
    """A violation's margin as shown: the deployed model's (``margin_lower``), else ``margin``."""
    v = r.verdict
    return v.margin_lower if v.margin_lower is not None else v.margin


def _adversarial(
    k: int, m: ModelResult, r: PairResult, prop: Property | None, out: Path | None
) -> str | None:
    """Case ``k``'s figure (base64): the counterexample next to a nearby safe input; None when the model
    file no longer loads."""
    cex = r.verdict.counterexample
    assert cex is not None  # counterexample_cases keeps only those
    x, y = np.asarray(cex.x, dtype=float), np.asarray(cex.y, dtype=float)
    try:
        net = load_network(m.model.path)
    except Exception:
        return None
    safe_x = None if prop is None else nearby_safe_input(net, prop, x, seed=k)
    fig, axes = pyplot().subplots(1, 2, figsize=(6.6, 4.0), constrained_layout=True)
    _heatmap(axes[0], x, y, "counterexample", prop)
    if safe_x is None:
        axes[1].axis("off")
        axes[1].text(0.5, 0.5, "no safe input found\nnear the counterexample", ha="center", va="center")
    else:
        dist = float(np.max(np.abs(safe_x - x)))
        _heatmap(axes[1], safe_x, net.forward(safe_x), f"nearby safe input (L-inf {dist:.3f})", prop)
    forbidden = forbidden_actions(prop) if prop is not None else []
    rule = f"forbids {' / '.join(forbidden)}" if forbidden else "violated"
    margin = _margin(_shown_margin(r))
    margin_text = f", margin {margin}" if margin else ""
    fig.suptitle(
        f"{display_path(m.model.path)}: {r.property} {rule}{margin_text}\n"
        "(outlined: the cells the property constrains)",
        fontsize=9,
    )
    return _save(fig, out, f"adversarial_{k}.png")


def _group_figure(results: list[ModelResult], names: list[str], out: Path | None) -> str:
    plt = pyplot()
    groups = sorted({m.model.group for m in results})
    counts = {g: [0] * len(names) for g in groups}  # per group and property: the violations
    rates: dict[str, list[float]] = {g: [] for g in groups}  # per group: the measured rates in %
    for i, n in enumerate(names):
        for m in results:
            sat = [r for r in m.results if r.property == n and r.status is Status.SAT]
            counts[m.model.group][i] += len(sat)
            rates[m.model.group] += [100 * rate for r in sat if (rate := violation_rate(r))]
    have_rates = any(rates.values())
    n_axes = 2 if have_rates else 1
    fig, axes = plt.subplots(1, n_axes, figsize=(5 * n_axes + 1, 3.8), constrained_layout=True, squeeze=False)
    ax = axes[0][0]
    width = 0.8 / max(1, len(groups))
    for gi, g in enumerate(groups):
        ax.bar(np.arange(len(names)) + gi * width, counts[g], width, label=g)
    ax.set_xticks(np.arange(len(names)) + width * (len(groups) - 1) / 2, names, rotation=20)
    ax.set_ylabel("models violating (SAT)")
    ax.legend()
    ax.set_title("SAT count per property and group")
    if have_rates:
        ax = axes[0][1]
        for gi, g in enumerate(groups):
            jitter = np.random.default_rng(gi).uniform(-0.15, 0.15, len(rates[g]))
            ax.scatter(np.full(len(rates[g]), gi) + jitter, rates[g], alpha=0.6, label=g)
        ax.set_xticks(range(len(groups)), groups)
        ax.set_ylabel("violation rate (% of precondition volume)")
        ax.set_title("violation rate of the violated properties")
    return _save(fig, out, "violations.png")


def _curves(results: list[ModelResult], out: Path | None) -> tuple[str | None, list[str]]:
    """The learning-curve figure (base64) and its notes on what it leaves out; None without any curve."""
    docs = [
        {"name": display_path(m.model.path), **m.model.sidecar, "group": m.model.group}
        for m in results
        if m.model.sidecar
    ]
    if not any(d.get("curve") for d in docs):
        return None, []
    lacking = [display_path(m.model.path) for m in results if not m.model.sidecar]
    fig, notes = curves_figure(docs, without_sidecar=lacking)
    return _save(fig, out, "learning_curves.png"), notes


def _number(v: float) -> str:
    """A float cell: 3 decimals, or 3 significant digits where 3 decimals would show a nonzero value as 0;
    never a negative zero."""
    text = f"{v:.3f}"
    if v != 0 and float(text) == 0:
        return significant(v)
    return "0.000" if text == "-0.000" else text


def _table(headers: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None:
            return "-"
        return html.escape(_number(v) if isinstance(v, float) else str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


_CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}
td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee}td:first-child{text-align:left}img{max-width:100%}figure{display:inline-block;margin:0.5em}
figcaption{font-size:0.85em;color:#555}.safe{color:#080;font-weight:bold}"""


def _word(status: str) -> str:
    """A verdict's status as the tables say it: ``violated`` / ``holds`` (``sat`` / ``unsat`` in JSON)."""
    return {"sat": "violated", "unsat": "holds"}.get(status, status)


def _margin(value: Any) -> str:
    """A certified margin with 3 significant digits (``-0.000483``): a margin of a proof is small and its
    sign is the evidence, so it is never rounded to 0; '' when unknown."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
        return ""
    return significant(float(value))


def _certificates(results: list[ModelResult]) -> str:
    """Per model with a training sidecar: its own certificate (``train --certify``) and the runtime
    violations measured along its evaluation episodes, next to this run's verdicts."""
    rows = []
    for m in results:
        side = m.model.sidecar or {}
        runtime = side.get("runtime") or {}
        cert = {c.get("property"): c for c in side.get("certificate") or []}
        if not runtime and not cert:
            continue
        certified = "yes" if side.get("certified") else ("no" if "certified" in side else "")
        for r in m.results:
            c, rt = cert.get(r.property, {}), runtime.get(r.property, {})
            row = [display_path(m.model.path), certified, r.property, _word(r.status.value)]
            row += [_word(c.get("status", "")), _margin(c.get("margin_upper", c.get("margin")))]
            rows.append([*row, rt.get("theta_hits", ""), rt.get("theta_violations", "")])
    if not rows:
        return ""
    headers = ["model", "certified in training", "property", "verdict (this run)", "training certificate",
               "certified margin", "runtime hits", "runtime violations"]  # fmt: skip
    intro = (
        "<h2>Certificates and runtime violations</h2><p>The training certificate is the exact check of the "
        "exported file at the end of <code>train --certify</code>; runtime hits / violations count the "
        "evaluation steps whose observation lay in the property's precondition / took the forbidden action "
        "(a proved-safe policy has 0 violations).</p>"
    )
    return intro + _table(headers, rows)


def write_report(
    out: Path, results: list[ModelResult], props: list[tuple[Path, Property]], doc: dict[str, Any],
    eval_csv: Path | None = None,
) -> Path:  # fmt: skip
    """Write ``out/report.html`` and its PNGs (or the HTML file ``out``); return the HTML path. At most
    ``MAX_ADVERSARIAL`` counterexample figures are drawn (the largest margins); the page says how many."""
    path, folder = report_paths(out)  # folder None: the figures are embedded only
    path.parent.mkdir(parents=True, exist_ok=True)
    if folder is None:
        return _write_page(path, None, results, props, doc, eval_csv)
    # built in a sibling folder, then moved in with report.html last: an interrupted run leaves the earlier
    # report as it was, and a finished one keeps none of the earlier run's figures
    stage = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        _write_page(stage / path.name, stage, results, props, doc, eval_csv)
        for old in folder.iterdir():
            if _written_by_report(old.name) and old.is_file():
                old.unlink()
        for new in sorted(stage.iterdir(), key=lambda f: f.name == path.name):
            os.replace(new, folder / new.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return path


def _written_by_report(name: str) -> bool:
    """Whether a file of a report folder is one ``write_report`` writes (the user's own files stay)."""
    fixed = ("report.html", "table1.csv", "table2.csv", "violations.png", "learning_curves.png")
    return name in fixed or re.fullmatch(r"adversarial_\d+\.png", name) is not None


def _write_page(
    path: Path, folder: Path | None, results: list[ModelResult], props: list[tuple[Path, Property]],
    doc: dict[str, Any], eval_csv: Path | None,
) -> Path:  # fmt: skip
    """The page at ``path`` and, with a ``folder``, its PNGs and CSVs there."""
    names = doc["properties"]
    by_name = {p.name: p for _, p in props}
    run = doc["run"]
    parts = [_heading(results, names, run)]
    parts += _tables_one_and_two(results, names, doc, eval_csv, folder)
    parts += _safe_section(results, set(doc["selected"]))
    parts.append(_certificates(results))
    parts += _not_safe_section(results, run)
    parts += _figures(results, names, folder)
    parts += _counterexamples(results, by_name, folder)
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>colonverify selection</title>"
        f"<style>{_CSS}</style></head><body>{''.join(parts)}</body></html>"
    )
    write_atomic(path, page)
    return path


def _heading(results: list[ModelResult], names: list[str], run: dict[str, Any]) -> str:
    """The page's title and its one paragraph on the run: models, properties, method, the store."""
    return (
        f"<h1>colonverify model selection</h1><p>{len(results)} models x {len(names)} properties, method "
        f"<b>{html.escape(run['method'])}</b>, timeout {run['timeout']:g}s, colonverify {run['version']}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}. {run['reused']} answers from the store, {run['verified']} "
        f"verified in {format_seconds(run['wall_s'])} s.</p>"
    )


def _tables_one_and_two(
    results: list[ModelResult], names: list[str], doc: dict[str, Any], eval_csv: Path | None,
    folder: Path | None,
) -> list[str]:  # fmt: skip
    """Table I (navigation, when there are evaluation rows) and Table II (verification); with a folder,
    both written there as CSV too (``table1.csv``, ``table2.csv``)."""
    headers, rows, source = table_one(results, eval_csv)
    t2_headers = ["group", *names, *TABLE_TWO_TAIL]
    t2_rows = table_two_rows(doc["table"], names)
    if folder is not None:  # the tables as CSV too, for papers and diffs
        if rows:
            write_atomic(folder / "table1.csv", csv_text(headers, rows))
        write_atomic(folder / "table2.csv", csv_text(t2_headers, t2_rows))
    parts = []
    if rows:
        parts.append(
            "<h2>Table I: navigation</h2><p>Mean ± std over the models of each group (groups as in "
            f"Table II; a group of one model: its own numbers); {html.escape(source)}.</p>"
            + _table(headers, rows)
        )
    parts.append(
        "<h2>Table II: formal verification</h2><p>Models violating each property, "
        "models with an undecided answer and no violation, models that could not be verified (errors), "
        'and safe models (every property holds; the paper\'s "completely safe").</p>'
        + _table(t2_headers, t2_rows)
    )
    return parts


def _safe_section(results: list[ModelResult], selected: set[str]) -> list[str]:
    """The safe models, ranked, with their navigation numbers and whether each was selected."""
    safe = safe_rows(results)
    heading = f"<h2>Safe models ({len(safe)})</h2>"
    if not safe:
        return [heading, "<p>None.</p>"]
    headers = ["rank", "model", "group", "success", "contacts", "path ratio", "normalised distance",
               "selected"]  # fmt: skip
    rows = []
    for i, m, values in safe:
        name = display_path(m.model.path)
        rows.append([i, name, m.model.group, *values, "yes" if name in selected else ""])
    return [heading, _table(headers, rows)]


def _not_safe_section(results: list[ModelResult], run: dict[str, Any]) -> list[str]:
    """The models that are not safe and why: violated, measured rates, undecided or errors (none: [])."""
    unsafe = not_safe_rows(results)
    if not unsafe:
        return []
    unmeasured = "-" if run.get("count") else "not measured (--count)"
    rows = []
    for why in unsafe:
        rates = "; ".join(f"{r.property}: {format_rate(r.rate, ', ')}" for r in why.rated) or unmeasured
        undecided = [f"{r.property}: {_word(r.status.value)}" for r in why.undecided]
        undecided += [f"{r.property}: error ({r.reason or '?'})" for r in why.errors]
        model = why.model.model
        violated = ", ".join(r.property for r in why.violated) or "-"
        rows.append([display_path(model.path), model.group, violated, rates, ", ".join(undecided) or "-"])
    headers = ["model", "group", "violated", "violation rate", "undecided / errors"]
    return ["<h2>Models that are not safe</h2>", _table(headers, rows)]


def _figures(results: list[ModelResult], names: list[str], folder: Path | None) -> list[str]:
    """The figures: SAT counts per group, and the learning curves where the sidecars have them."""
    groups = _group_figure(results, names, folder)
    parts = ["<h2>Figures</h2>", _figure(groups, "SAT counts (and violation rates, with --count) per group")]
    curves, curve_notes = _curves(results, folder)
    if curves:
        parts.append(
            _figure(curves, "learning curves from the sidecars" + "".join(f"; {n}" for n in curve_notes))
        )
    return parts


def _figure(png_b64: str, caption: str) -> str:
    image = f'<img src="data:image/png;base64,{png_b64}">'
    return f"<figure>{image}<figcaption>{html.escape(caption)}</figcaption></figure>"


def _counterexamples(
    results: list[ModelResult], by_name: dict[str, Property], folder: Path | None
) -> list[str]:
    """At most ``MAX_ADVERSARIAL`` counterexample figures (the largest margins), saying how many there are."""
    cases = counterexample_cases(results)
    if not cases:
        return []
    adv = []
    for k, (m, r) in enumerate(cases[:MAX_ADVERSARIAL]):
        png = _adversarial(k, m, r, by_name.get(r.property), folder)
        if png is not None:
            adv.append(_figure(png, f"{display_path(m.model.path)}: {r.property}"))
    where = "the table of models that are not safe and in select --json"
    shown = showing_note(
        len(adv), len(cases), "counterexamples", f"the {len(adv)} with the largest margin", where
    )
    parts = [
        f"<h3>Counterexamples</h3><p>{html.escape(shown[0].upper() + shown[1:])}. Left: an input of "
        "the property's precondition where the policy picks the forbidden action (replayed on the model "
        "file); the outlined cells are those the property constrains. Right: the nearest sampled input "
        "of the same precondition where it acts safely.</p>"
    ]
    return parts + adv
