"""``colonverify train`` (pools of PPO / L-PPO policies) and ``colonverify eval`` (Table I, curves)."""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer

from colonverify.atomic import check_output_path, refuse_inputs
from colonverify.cli._common import (
    MAX_PROCESSES,
    METRIC_LABELS,
    AddressOption,
    ColonsOption,
    ExecutorOption,
    about_option,
    check_choice,
    check_executor,
    check_output_dir,
    colon_list,
    one_colon,
    plain,
    print_error,
    print_warning,
    quiet_numpy,
    user_errors,
)
from colonverify.cli._output import Column, print_table, print_title, stderr_progress, stdout_console
from colonverify.cli.app import app
from colonverify.errors import UsageError
from colonverify.numbers import SHARES, fixed, format_seconds
from colonverify.paths import display_path
from colonverify.train.seeds import DEFAULT_POPULATION  # no torch: the pool module imports it lazily

_DEFAULTS_DOC = "see colonverify/train/config.py"


def _parse_hidden(spec: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(p) for p in spec.split(","))
    except ValueError:
        raise UsageError(f"--hidden must be comma-separated widths such as 64,64, got {spec!r}") from None
    if not sizes or any(s < 1 for s in sizes):
        raise UsageError(f"--hidden widths must be positive, got {spec!r}")
    return sizes


def parse_population(spec: str) -> int | str:
    """``--population``: ``"auto"`` or a positive integer K (UsageError for anything else)."""
    text = spec.strip().lower()
    if text == "auto":
        return "auto"
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise UsageError(f"--population must be a positive integer or auto, got {spec!r}")
    return k


def check_device(device: str, available: bool = True) -> str:
    """``--device``, if in ``train.seeds.DEVICES`` (and, with ``available``, usable here); else UsageError."""
    from colonverify.train.seeds import DEVICES

    if check_choice("--device", device, DEVICES) == "cuda" and available:
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: torch sees no CUDA device on this machine (use --device cpu)")
    return device


@app.command()
def train(
    algo: Annotated[str, typer.Option(
        metavar="NAME", help="ppo or lppo (Lagrangian PPO with a cost constraint).",
    )] = "lppo",
    colon: Annotated[str, typer.Option(
        metavar="COLON", help="Training colon: colon0..colon3 or random:SEED.",
    )] = "colon3",
    seeds: Annotated[str, typer.Option(
        metavar="LIST", help="Seeds, one policy each: 0-31, 0,3,5 or 7.",
    )] = "0",
    out: Annotated[Path, typer.Option(
        "--output", "-o", metavar="DIR", help="Pool folder (created; finished seeds are skipped).",
    )] = Path("pool"),
    workers: Annotated[int | None, typer.Option(
        metavar="N", min=1, max=MAX_PROCESSES, help="Training processes (default: number of cores).",
    )] = None,
    total_timesteps: Annotated[int | None, typer.Option(
        metavar="N", help=f"Env steps per policy (default 500000; {_DEFAULTS_DOC}).", min=1,
    )] = None,
    hidden: Annotated[str, typer.Option(
        metavar="LIST", help="Hidden widths of the MLPs, comma-separated.",
    )] = "64,64",
    grid: Annotated[int, typer.Option(
        metavar="N", min=2, max=32,
        help="Observation grid: the policy sees N x N cells (4: 16 inputs; 8: 64 inputs, checked against "
        "properties/grid8/).",
    )] = 4,
    cost_limit: Annotated[float, typer.Option(
        metavar="NUMBER", help="L-PPO episodic cost threshold d (default 25 binds here; the paper's: 500).",
    )] = 25.0,
    lagrange: Annotated[str, typer.Option(
        metavar="NAME", help="Multiplier update: pid (PID Lagrangian), normalized or adam.",
    )] = "pid",
    eval_episodes: Annotated[int, typer.Option(
        metavar="N", min=1, help="Greedy evaluation episodes per policy.",
    )] = 100,
    as_json: Annotated[bool, typer.Option("--json", help="Per-seed summary as JSON on stdout.")] = False,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bars on stderr.")] = False,
    population: Annotated[str, typer.Option(
        metavar="N", help="Seeds trained together as one batched learner (a job): N or auto.",
    )] = str(DEFAULT_POPULATION),
    device: Annotated[str, typer.Option(metavar="NAME", help="Where the learner runs: cpu or cuda.")] = "cpu",
    executor: ExecutorOption = "local",
    address: AddressOption = None,
    certify: Annotated[bool, typer.Option(
        "--certify",
        help="Verification-guided training: property loss, counterexamples, exact check, repair.",
    )] = False,
    prop: Annotated[list[Path] | None, typer.Option(
        "--property", "-p", metavar="PROPERTY",
        help="Properties of --certify (default: the four colon properties).",
    )] = None,
    repair_rounds: Annotated[int | None, typer.Option(
        metavar="N", min=0, help="--certify: repair rounds after training if not yet proved (default 8).",
    )] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Retrain seeds that are already finished (overwrites them).",
    )] = False,
) -> None:  # fmt: skip
    """Train one policy per seed into a pool folder: NAME.onnx (the argmax policy's logits) + NAME.json.

    Seeds are trained in groups of --population members, one group per worker at a time. Re-running the
    same command resumes: seeds whose NAME.onnx and NAME.json exist are skipped (also within a group).
    The table and --json give per seed its status and metrics and, for --certify policies, certified
    (every property proved), repair_rounds, patches and certify_time_s (null without --certify).
    Exit code 0 when every seed is trained or skipped, 1 when some seed failed, 2 on bad input,
    130 interrupted (Ctrl-C or SIGTERM; finished policies are kept).
    """
    with user_errors(), quiet_numpy():
        from colonverify.properties import load_properties
        from colonverify.train.seeds import parse_seeds, run_pool

        _check_choices(algo, lagrange, cost_limit)
        check_executor(executor, address)
        members = parse_population(population)
        check_device(device, available=executor == "local")  # a Ray cluster's nodes may have GPUs we lack
        one_colon(colon)  # raises UsageError for an unknown colon or a list
        with about_option("--seeds: "):
            seed_list = parse_seeds(seeds)
        if not certify:  # each policy is checked against this grid's shipped properties when it is saved
            load_properties(None, grid * grid, model=f"--grid {grid}")
        check_output_dir(out, "--output", create=True)  # before any training: not after the first policy
        base = _base_config(algo, colon, grid, hidden, cost_limit, lagrange, eval_episodes, total_timesteps)
        base = _certify_config(base, certify, prop, repair_rounds)
        try:
            outcomes = run_pool(
                base, seed_list, out, workers=workers or os.cpu_count() or 1, show_progress=not no_progress,
                warn=print_warning, executor=executor, address=address, population=members, device=device,
                force=force,
            )  # fmt: skip
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write("interrupted: finished results are kept; re-run the same command to resume\n")
            raise typer.Exit(code=130) from None
        summary = [_summary_row(o) for o in outcomes]
        if as_json:
            typer.echo(json.dumps(summary, indent=1))
        else:
            _print_summary(stdout_console(), f"{algo} on {colon} -> {display_path(out)}", summary)
        failed = [o for o in outcomes if o.status == "failed"]
        for o in failed:
            print_error(f"{o.name}: {o.error}")
    if failed:
        raise typer.Exit(code=1)


def _check_choices(algo: str, lagrange: str, cost_limit: float) -> None:
    """``--algo`` and ``--lagrange`` name known choices; ``--cost-limit`` is positive."""
    from colonverify.train.config import ALGOS, LAGRANGE_METHODS

    check_choice("--algo", algo, ALGOS)
    check_choice("--lagrange", lagrange, LAGRANGE_METHODS)
    if not (math.isfinite(cost_limit) and cost_limit > 0):
        raise UsageError(f"--cost-limit must be a positive finite number, got {cost_limit}")


def _base_config(
    algo: str, colon: str, grid: int, hidden: str, cost_limit: float, lagrange: str, eval_episodes: int,
    total_timesteps: int | None,
) -> Any:  # fmt: skip
    """The training config of every seed (without ``--certify``); a warning when ``--total-timesteps`` is
    rounded to whole rollouts."""
    from colonverify.train.config import LagrangeConfig, TrainConfig

    base = TrainConfig(
        algo=algo,
        colon=colon,
        grid=grid,
        hidden=_parse_hidden(hidden),
        lagrange=replace(LagrangeConfig(), cost_limit=cost_limit, method=lagrange),
        eval_episodes=eval_episodes,
    )
    if total_timesteps is not None:
        from colonverify.train.ppo import rollout_budget

        base = replace(base, total_timesteps=total_timesteps)
        num_steps, batch, updates = rollout_budget(base)
        if batch * updates != total_timesteps:
            print_warning(
                f"--total-timesteps {total_timesteps} is trained as {batch * updates} env steps: "
                f"{updates} update(s) of {base.ppo.num_envs} tips x {num_steps} steps (whole rollouts)"
            )
    return base


def _certify_config(base: Any, certify: bool, prop: list[Path] | None, repair_rounds: int | None) -> Any:
    """``base`` with ``--certify``'s config and properties (read and checked now, not after training);
    ``--property`` or ``--repair-rounds`` without ``--certify`` is a usage error."""
    from colonverify.properties import check_fits, load_properties

    if certify:
        paths = tuple(str(Path(p).resolve()) for p in prop or [])
        n_in = base.n_inputs  # bad files (or no shipped properties for this grid) fail now, not later
        for _, p in load_properties([Path(p) for p in paths] or None, n_in, model=f"--grid {base.grid}"):
            check_fits(p, n_in, 5)
        from colonverify.train.certify import CertifyConfig  # imports torch: after the checks

        cc = CertifyConfig() if repair_rounds is None else CertifyConfig(repair_rounds=repair_rounds)
        return replace(base, certify=cc, properties=paths)
    if prop or repair_rounds is not None:
        raise UsageError("--property and --repair-rounds need --certify")
    return base


_SUMMARY_KEYS = ("algo", "colon", "success_rate", "mean_contacts", "mean_cost", "normalized_distance",
                 "env_steps", "wall_time_s")  # fmt: skip
"""The sidecar numbers of a seed in ``train --json``."""


def _summary_row(outcome: Any) -> dict[str, Any]:
    """One seed of ``train --json``: sidecar numbers, ``SeedOutcome.certification`` and ``certify_time_s``."""
    row: dict[str, Any] = {"name": outcome.name, "seed": outcome.seed, "status": outcome.status}
    side = outcome.sidecar or {}
    row.update({key: side.get(key) for key in _SUMMARY_KEYS})
    row.update(outcome.certification)
    row["certify_time_s"] = side.get("certify_time_s") if row["certified"] is not None else None
    if outcome.error:
        row["error"] = outcome.error
    return row


def _print_summary(console: Any, title: str, rows: list[dict[str, Any]]) -> None:
    """``train``'s table, one row per seed; the certify columns when some seed went through ``--certify``."""

    def number(value: Any, digits: int | None = None, share: bool = False) -> str:
        return "-" if value is None else str(value) if digits is None else fixed(value, digits, share)

    metrics = [METRIC_LABELS[k] for k in ("success_rate", "mean_contacts", "normalized_distance")]
    columns = [Column("name", key=True), Column("status")]
    columns += [Column(h.replace(" ", "\n"), justify="right") for h in metrics]
    columns += [Column(h, justify="right") for h in ("env steps", "train s")]
    certify = any(r["certified"] is not None for r in rows)
    if certify:
        columns.append(Column("certified"))
        columns += [Column(h, justify="right") for h in ("repair\nrounds", "patches", "certify s")]
    cells = []
    for r in rows:
        row = [plain(r["name"]), plain(r["status"]), number(r["success_rate"], 3, share=True)]
        row += [number(r["mean_contacts"], 2), number(r["normalized_distance"], 3, share=True)]
        row.append(number(r["env_steps"]))
        row.append(format_seconds(r["wall_time_s"]))
        if certify:
            proved = r["certified"]
            row.append("-" if proved is None else "yes" if proved else "[bold]no[/bold]")
            row += [number(r["repair_rounds"]), number(r["patches"]), format_seconds(r["certify_time_s"])]
        cells.append(row)
    print_table(console, plain(title), columns, cells)


EVAL_COLONS = ("colon0", "colon1", "colon2", "colon3")
"""The colons ``eval`` runs in when no ``--colon`` is given (the paper's Table I)."""


@app.command("eval")
def eval_(
    pool: Annotated[Path, typer.Argument(
        metavar="POOL", help="A pool folder (searched recursively) or one .onnx model.",
    )],
    colon: ColonsOption = None,
    episodes: Annotated[int, typer.Option(
        metavar="N", min=1, max=10**6, help="Episodes per model and colon.",
    )] = 20,
    seed: Annotated[int, typer.Option(
        metavar="N", min=0, max=2**32 - 1, help="Start-state seed (the same episodes for every model).",
    )] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the rows as a JSON list on stdout.")] = False,
    csv_path: Annotated[Path | None, typer.Option(
        "--csv", metavar="FILE", help="Also write the rows as CSV.",
    )] = None,
    eval_plot: Annotated[Path | None, typer.Option(
        "--eval-plot", metavar="FILE",
        help="Also draw this evaluation (success rate and contacts per colon and group) into this PNG.",
    )] = None,
    curves: Annotated[Path | None, typer.Option(
        "--curves", metavar="FILE", help="Also draw the learning curves (return and cost) into this PNG.",
    )] = None,
) -> None:  # fmt: skip
    """Success rate, mean contacts and normalised distance of every model on every colon (greedy policy).

    Default colons: colon0..colon3. Rows have keys model (the path relative to the pool), path, group
    (as in select's Table II: lppo+certify for train --certify policies), algo, colon, success_rate,
    mean_contacts, normalized_distance (and seed, episodes, mean_path_ratio, mean_steps). With several
    models the table also summarises each (group, colon) as mean ± std over models. --eval-plot draws
    this evaluation; --curves draws the training curves of the sidecars.
    """
    with user_errors(), quiet_numpy():
        from colonverify.evaluation import evaluate_models, write_csv
        from colonverify.pool import discover

        colons = colon_list(colon, default=EVAL_COLONS)
        outputs = [("--csv", csv_path), ("--curves", curves), ("--eval-plot", eval_plot)]
        for i, (option, path) in enumerate(outputs):
            if path is not None:  # before the episodes are run
                check_output_path(path, option, create=False)  # folders: when it is written
                refuse_inputs(path, option, [pool])
                if any(q is not None and Path(q).resolve() == Path(path).resolve() for _, q in outputs[:i]):
                    raise UsageError(f"{option} {path} is also another output of this command")
        models = discover(pool)
        if curves is not None and not any(m.sidecar and m.sidecar.get("curve") for m in models):
            raise UsageError(f"--curves: no sidecar JSON with a learning curve in {pool}")
        with stderr_progress(quiet=as_json) as bar:
            task = bar.add_task("evaluating", total=len(models) * len(colons))
            rows = evaluate_models(models, colons, episodes, seed, on_done=lambda n: bar.advance(task, n))
        if csv_path is not None:
            write_csv(rows, csv_path)
        if curves is not None:
            from colonverify.pool_figures import plot_curves

            docs = [{"name": m.rel, **m.sidecar, "group": m.group} for m in models if m.sidecar]
            lacking = [m.rel for m in models if not m.sidecar]
            for note in plot_curves(docs, curves, without_sidecar=lacking):
                print_warning(f"--curves {display_path(curves)}: {note}")
        if eval_plot is not None:
            from colonverify.pool_figures import plot_evaluation

            for note in plot_evaluation(rows, eval_plot):
                print_warning(f"--eval-plot {display_path(eval_plot)}: {note}")
        if as_json:
            typer.echo(json.dumps(rows, indent=1))
        else:
            _print_eval(stdout_console(), display_path(pool), rows, len(models), episodes, csv_path)
            for path in (csv_path, curves, eval_plot):
                if path is not None:
                    typer.echo(f"wrote {display_path(path)}")


EVAL_MODEL_ROWS = 40
"""``eval`` prints the per-model table up to this many (model, colon) rows (all of them: --json, --csv)."""

_EVAL_METRICS = (("success_rate", "success", 3, 3), ("mean_contacts", "contacts", 2, 1),
                 ("normalized_distance", "normalised\ndistance", 3, 3))  # fmt: skip
"""The metrics of ``eval``'s tables: row key, column header, decimals of a model's number and of a
``mean ± std`` over models (contacts as Table I of ``select --report``)."""


def _print_eval(
    console: Any, pool: str, rows: list[dict[str, Any]], n_models: int, episodes: int, csv_path: Path | None
) -> None:
    """``eval``'s tables: the per-model numbers (one table per group, in the order of the groups), and,
    with several models, the mean ± std over the models of each (group, colon)."""
    from colonverify.evaluation import row_group, summarize

    per = f"{episodes} episode{'s' if episodes != 1 else ''} per colon"
    metric_columns = [Column(header, justify="right") for _, header, _, _ in _EVAL_METRICS]
    if len(rows) <= EVAL_MODEL_ROWS or n_models == 1:
        title = f"{plain(pool)}: {per}" + ("" if n_models == 1 else ", per model")
        print_title(console, title)
        for group in sorted({row_group(r) for r in rows}):
            mine = [r for r in rows if row_group(r) == group]
            cells = [[plain(r["model"]), plain(r["colon"]), *_metric_cells(r)] for r in mine]
            columns = [Column("model", key=True), Column("colon", key=True), *metric_columns]
            print_table(console, f"group {plain(group)}", columns, cells)
    else:
        where = f"in --csv {plain(csv_path)}" if csv_path is not None else "with --json or --csv"
        print_title(console, f"{plain(pool)}: {len(rows)} (model, colon) rows, each one {where}")
    if n_models == 1:
        return  # one model: its own numbers above, no spread over models to show
    columns = [Column("group", key=True), Column("colon", key=True), Column("models", justify="right")]
    columns += [*metric_columns, Column("share\n≥ 0.9", justify="right")]
    cells = []
    for e in summarize(rows):
        share = f"{e['share_90']:.2f}"
        cells.append([plain(e["group"]), plain(e["colon"]), str(e["models"]), *_metric_cells(e, True), share])
    title = (
        f"{plain(pool)}: mean ± std over the models of each group ({per}); "
        "share ≥ 0.9: of the models with success ≥ 0.9"
    )
    print_table(console, title, columns, cells)


def _metric_cells(entry: dict[str, Any], summary: bool = False) -> list[str]:
    """The metric cells of a row, or of a ``summary`` entry: ``mean ± std`` over its models, the mean alone
    for a group of one model (whose std over models says nothing)."""
    cells = []
    for key, _, one, spread in _EVAL_METRICS:
        value = entry.get(key)
        if value is None:
            cells.append("-")
            continue
        text = fixed(value, spread if summary else one, share=key in SHARES)
        if summary and entry["models"] > 1:
            text += f" ± {fixed(entry[key + '_std'], spread)}"
        cells.append(text)
    return cells
