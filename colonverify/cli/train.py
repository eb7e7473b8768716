"""``colonverify train`` (pools of PPO / L-PPO policies) and ``colonverify eval`` (Table I, curves)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from colonverify.cli import app
from colonverify.cli._common import (
    MAX_PROCESSES,
    METRIC_LABELS,
    ColonsAliasOption,
    ColonsOption,
    check_output_dir,
    colon_list,
    one_colon,
    plain,
    print_error,
    print_warning,
    quiet_numpy,
    user_errors,
)
from colonverify.train.pool import DEFAULT_POPULATION  # no torch: the pool module imports it lazily

_DEFAULTS_DOC = "see colonverify/train/config.py"


def _parse_hidden(spec: str) -> tuple[int, ...]:
    from colonverify.errors import UsageError

    try:
        sizes = tuple(int(p) for p in spec.split(","))
    except ValueError:
        raise UsageError(f"--hidden must be comma-separated widths such as 64,64, got {spec!r}") from None
    if not sizes or any(s < 1 for s in sizes):
        raise UsageError(f"--hidden widths must be positive, got {spec!r}")
    return sizes


@app.command()
def train(
    algo: Annotated[
        str, typer.Option(metavar="NAME", help="ppo or lppo (Lagrangian PPO with a cost constraint).")
    ] = "lppo",
    colon: Annotated[
        str, typer.Option(metavar="COLON", help="Training colon: colon0..colon3 or random:SEED.")
    ] = "colon3",
    seeds: Annotated[
        str, typer.Option(metavar="SEEDS", help="Seeds, one policy each: 0-31, 0,3,5 or 7.")
    ] = "0",
    out: Annotated[
        Path, typer.Option(metavar="DIR", help="Pool folder (created; finished seeds are skipped).")
    ] = Path("pool"),
    workers: Annotated[
        int | None,
        typer.Option(
            metavar="N", help="Training processes (default: number of cores).", min=1, max=MAX_PROCESSES
        ),
    ] = None,
    total_timesteps: Annotated[
        int | None,
        typer.Option(metavar="N", help=f"Env steps per policy (default 500000; {_DEFAULTS_DOC}).", min=1),
    ] = None,
    hidden: Annotated[str, typer.Option(metavar="WIDTHS", help="Hidden widths of the MLPs.")] = "64,64",
    grid: Annotated[
        int,
        typer.Option(
            metavar="N",
            min=2,
            max=32,
            help="Observation grid: the policy sees N x N cells (4: 16 inputs; 8: 64 inputs, checked "
            "against properties/grid8/).",
        ),
    ] = 4,
    cost_limit: Annotated[
        float,
        typer.Option(
            metavar="D", help="L-PPO episodic cost threshold d (default 25 binds here; the paper's: 500)."
        ),
    ] = 25.0,
    lagrange: Annotated[
        str, typer.Option(metavar="NAME", help="Multiplier update: pid (PID Lagrangian), normalized or adam.")
    ] = "pid",
    eval_episodes: Annotated[
        int, typer.Option(metavar="N", help="Greedy evaluation episodes per policy.", min=1)
    ] = 100,
    as_json: Annotated[bool, typer.Option("--json", help="Per-seed summary as JSON on stdout.")] = False,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bars on stderr.")] = False,
    population: Annotated[
        str,
        typer.Option(metavar="K", help="Seeds trained together as one batched learner (a job): K or auto."),
    ] = str(DEFAULT_POPULATION),
    device: Annotated[str, typer.Option(metavar="NAME", help="Where the learner runs: cpu or cuda.")] = "cpu",
    executor: Annotated[
        str, typer.Option(metavar="NAME", help="local (processes) or ray (colonverify[cluster]).")
    ] = "local",
    address: Annotated[
        str | None, typer.Option(metavar="HOST:PORT", help="Ray cluster address (default: a local Ray).")
    ] = None,
    certify: Annotated[
        bool,
        typer.Option(
            "--certify",
            help="Verification-guided training: property loss, counterexamples, exact check, repair.",
        ),
    ] = False,
    prop: Annotated[
        list[Path] | None,
        typer.Option(
            "--property",
            "-p",
            metavar="PROPERTY",
            help="Properties of --certify (default: the four colon properties).",
        ),
    ] = None,
    repair_rounds: Annotated[
        int | None,
        typer.Option(
            metavar="N", help="--certify: repair rounds after training if not yet proved (default 8).", min=0
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Retrain seeds that are already finished (overwrites them).")
    ] = False,
) -> None:
    """Train one policy per seed into a pool folder: NAME.onnx (the argmax policy's logits) + NAME.json.

    Seeds are trained in groups of --population members, one group per worker at a time. Re-running the
    same command resumes: seeds whose NAME.onnx and NAME.json exist are skipped (also within a group).
    Exit code 0 when every seed is trained or skipped, 1 when some seed failed, 2 on bad input,
    130 interrupted (Ctrl-C or SIGTERM; finished policies are kept).
    """
    with user_errors(), quiet_numpy():
        import math
        from dataclasses import replace

        from colonverify.errors import UsageError
        from colonverify.executor import BACKENDS
        from colonverify.paths import display_path
        from colonverify.train.config import ALGOS, LAGRANGE_METHODS, LagrangeConfig, TrainConfig
        from colonverify.train.pool import check_device, parse_population, parse_seeds, run_pool

        if algo not in ALGOS:
            raise UsageError(f"--algo must be one of {', '.join(ALGOS)}, got {algo!r}")
        if lagrange not in LAGRANGE_METHODS:
            raise UsageError(f"--lagrange must be one of {', '.join(LAGRANGE_METHODS)}, got {lagrange!r}")
        if not (math.isfinite(cost_limit) and cost_limit > 0):
            raise UsageError(f"--cost-limit must be a positive finite number, got {cost_limit}")
        if executor not in BACKENDS:
            raise UsageError(f"--executor must be one of {', '.join(BACKENDS)}, got {executor!r}")
        members = parse_population(population)
        check_device(device, available=executor == "local")  # a Ray cluster's nodes may have GPUs we lack
        if executor == "ray":
            from colonverify.cluster import import_ray

            import_ray()
        one_colon(colon)  # raises UsageError for an unknown colon or a list
        seed_list = parse_seeds(seeds)
        from colonverify.properties import check_fits, load_properties

        if not certify:  # each policy is checked against this grid's shipped properties when it is saved
            load_properties(None, grid * grid, model=f"--grid {grid}")
        check_output_dir(out, "--out", create=True)  # before any training: not after the first policy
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
        if certify:
            paths = tuple(str(Path(p).resolve()) for p in prop or [])
            n_in = base.n_inputs  # bad files (or no shipped properties for this grid) fail now, not later
            for _, p in load_properties([Path(p) for p in paths] or None, n_in, model=f"--grid {grid}"):
                check_fits(p, n_in, 5)
            from colonverify.train.certify import CertifyConfig  # imports torch: after the checks

            cc = CertifyConfig()
            if repair_rounds is not None:
                cc = replace(cc, repair_rounds=repair_rounds)
            base = replace(base, certify=cc, properties=paths)
        elif prop or repair_rounds is not None:
            raise UsageError("--property and --repair-rounds need --certify")
        try:
            outcomes = run_pool(
                base,
                seed_list,
                out,
                workers=workers or os.cpu_count() or 1,
                show_progress=not no_progress,
                warn=print_warning,
                executor=executor,
                address=address,
                population=members,
                device=device,
                force=force,
            )
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write("interrupted: finished results are kept; re-run the same command to resume\n")
            raise typer.Exit(code=130) from None
        summary = [_summary_row(o) for o in outcomes]
        if as_json:
            typer.echo(json.dumps(summary, indent=1))
        else:
            _print_rows(
                f"{algo} on {colon} -> {display_path(out)}",
                summary,
                (
                    "name",
                    "status",
                    "success_rate",
                    "mean_contacts",
                    "normalized_distance",
                    "env_steps",
                    "wall_time_s",
                ),
            )
        failed = [o for o in outcomes if o.status == "failed"]
        for o in failed:
            print_error(f"{o.name}: {o.error}")
    if failed:
        raise typer.Exit(code=1)


def _summary_row(outcome: Any) -> dict[str, Any]:
    row: dict[str, Any] = {"name": outcome.name, "seed": outcome.seed, "status": outcome.status}
    side = outcome.sidecar or {}
    for key in (
        "algo",
        "colon",
        "success_rate",
        "mean_contacts",
        "mean_cost",
        "normalized_distance",
        "env_steps",
        "wall_time_s",
    ):
        row[key] = side.get(key)
    if outcome.error:
        row["error"] = outcome.error
    return row


EVAL_COLONS = ("colon0", "colon1", "colon2", "colon3")
"""The colons ``eval`` runs in when no ``--colon`` is given (the paper's Table I)."""


@app.command("eval")
def eval_(
    pool: Annotated[
        Path, typer.Argument(metavar="POOL", help="A pool folder (searched recursively) or one .onnx model.")
    ],
    colon: ColonsOption = None,
    episodes: Annotated[
        int, typer.Option(metavar="N", help="Episodes per model and colon.", min=1, max=10**6)
    ] = 20,
    seed: Annotated[
        int,
        typer.Option(
            metavar="N", help="Start-state seed (the same episodes for every model).", min=0, max=2**32 - 1
        ),
    ] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the rows as a JSON list on stdout.")] = False,
    csv_path: Annotated[
        Path | None, typer.Option("--csv", metavar="FILE", help="Also write the rows as CSV.")
    ] = None,
    eval_plot: Annotated[
        Path | None,
        typer.Option(
            "--eval-plot",
            metavar="PNG",
            help="Also draw this evaluation (success rate and contacts per colon and group) into this PNG.",
        ),
    ] = None,
    curves: Annotated[
        Path | None,
        typer.Option(
            "--curves", metavar="PNG", help="Also draw the learning curves (return and cost) into this PNG."
        ),
    ] = None,
    curves_alias: Annotated[Path | None, typer.Option("--plot", hidden=True)] = None,
    colons_alias: ColonsAliasOption = None,
) -> None:
    """Success rate, mean contacts and normalised distance of every model on every colon (greedy policy).

    Default colons: colon0..colon3. Rows have keys model, path, algo, colon, success_rate, mean_contacts,
    normalized_distance (and seed, episodes, mean_path_ratio, mean_steps). The table also summarises each
    (algo, colon) as mean +- std over models. --eval-plot draws this evaluation; --curves draws the
    training curves of the sidecars (--plot is its old name, still accepted).
    """
    with user_errors(), quiet_numpy():
        from colonverify.atomic import check_output_path, refuse_inputs
        from colonverify.errors import UsageError
        from colonverify.paths import display_path
        from colonverify.train.evaluate import find_models, read_sidecar, summarize, write_csv

        colons = colon_list(colon, colons_alias, default=EVAL_COLONS)
        if curves is not None and curves_alias is not None:
            raise UsageError("--plot is the old name of --curves: give one of them")
        curves_option = "--curves" if curves_alias is None else "--plot"
        curves = curves if curves_alias is None else curves_alias
        outputs = [("--csv", csv_path), (curves_option, curves), ("--eval-plot", eval_plot)]
        for i, (option, path) in enumerate(outputs):
            if path is not None:  # before the episodes are run
                check_output_path(path, option, create=False)  # folders: when it is written
                refuse_inputs(path, option, [pool])
                if any(q is not None and Path(q).resolve() == Path(path).resolve() for _, q in outputs[:i]):
                    raise UsageError(f"{option} {path} is also another output of this command")
        models = find_models(pool)
        if curves is not None:
            sidecars = {m: read_sidecar(m) for m in models}
            if not any(d and d.get("curve") for d in sidecars.values()):
                raise UsageError(f"{curves_option}: no sidecar JSON with a learning curve in {pool}")
        rows = _eval_with_progress(models, colons, episodes, seed, quiet=as_json)
        if csv_path is not None:
            write_csv(rows, csv_path)
        if curves is not None:
            from colonverify.train.plots import plot_curves

            docs = [{"name": m.name, **d} for m, d in sidecars.items() if d]
            lacking = [m.name for m, d in sidecars.items() if not d]
            for note in plot_curves(docs, curves, without_sidecar=lacking):
                print_warning(f"{curves_option} {display_path(curves)}: {note}")
        if eval_plot is not None:
            from colonverify.train.plots import plot_evaluation

            for note in plot_evaluation(rows, eval_plot):
                print_warning(f"--eval-plot {display_path(eval_plot)}: {note}")
        if as_json:
            typer.echo(json.dumps(rows, indent=1))
        else:
            keys = ("model", "algo", "colon", "success_rate", "mean_contacts", "normalized_distance")
            if len(rows) <= 40:
                _print_rows(f"{display_path(pool)}: {episodes} episodes per colon", rows, keys)
            _print_rows(
                f"{display_path(pool)}: mean +- std over models",
                [_pm(r) for r in summarize(rows)],
                (
                    "algo",
                    "colon",
                    "models",
                    "success_rate",
                    "mean_contacts",
                    "normalized_distance",
                    "share_90",
                ),
            )
            for path in (csv_path, curves, eval_plot):
                if path is not None:
                    typer.echo(f"wrote {display_path(path)}")


def _eval_with_progress(models: list[Path], colons: list[str], episodes: int, seed: int, quiet: bool) -> list:
    from rich.console import Console
    from rich.progress import Progress

    from colonverify.train.evaluate import evaluate_models

    with Progress(transient=True, console=Console(stderr=True), disable=quiet) as bar:
        task = bar.add_task("evaluating", total=len(models) * len(colons))
        return evaluate_models(models, colons, episodes, seed, on_done=lambda n: bar.advance(task, n))


def _pm(entry: dict[str, Any]) -> dict[str, Any]:
    out = dict(entry)
    for key in ("success_rate", "mean_contacts", "normalized_distance"):
        out[key] = f"{entry[key]:.3f} +- {entry[key + '_std']:.3f}"
    return out


def _print_rows(title: str, rows: list[dict[str, Any]], keys: tuple[str, ...]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=plain(title))
    for key in keys:
        left = key in ("model", "name", "algo", "colon", "status")
        table.add_column(METRIC_LABELS.get(key, key), justify="left" if left else "right")
    for row in rows:
        cells = []
        for key in keys:
            v = row.get(key)
            cells.append("-" if v is None else f"{v:.3f}" if isinstance(v, float) else plain(v))
        table.add_row(*cells)
    Console().print(table)
