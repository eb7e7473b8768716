"""``colonverify sim``: run baselines or models in the colon simulator, benchmark it, draw a run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from colonverify.cli._common import METRIC_LABELS, ColonOption, PropertyOption, one_colon, plain, user_errors
from colonverify.cli._help import CliTyper
from colonverify.cli._output import Column, print_table, stderr_progress, stdout_console
from colonverify.cli.app import app
from colonverify.errors import UsageError
from colonverify.paths import display_path

sim_app = CliTyper(
    name="sim",
    help="The colon navigation simulator: evaluate policies, benchmark, render a run.",
    no_args_is_help=True,
)
app.add_typer(sim_app, name="sim")

PolicyArg = Annotated[str, typer.Argument(
    metavar="MODEL|lumen|random", show_default=False,
    help="A model file (.onnx, .pt/.pth, SB3 .zip), lumen (lumen-following) or random. Default: lumen.",
)]  # fmt: skip
SeedOpt = Annotated[int, typer.Option(
    metavar="N", min=0, max=2**32 - 1, help="Seed of the start states (and of the random policy).",
)]  # fmt: skip
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of a table.")]
GridOpt = Annotated[int | None, typer.Option(
    metavar="N", min=2, max=32, show_default=False,
    help="Observation grid: N x N cells (default 4, or the model's own: 64 inputs are 8x8).",
)]  # fmt: skip


def _env_config(policy: Any, grid: int | None) -> Any:
    """The simulator configuration: ``--grid``, else the grid a model's input size implies, else 4x4
    (UsageError: ``--grid`` contradicts the model's input size)."""
    from colonverify.env.baselines import env_config_for
    from colonverify.env.config import EnvConfig

    try:
        return env_config_for(policy, None if grid is None else EnvConfig(grid=grid))
    except ValueError as exc:
        raise UsageError(f"--grid {grid}: {exc}") from None


def _monitored(prop: list[Path] | None, config: Any) -> list:
    """The properties counted along the run: ``-p``'s files (they must fit the grid), else the four colon
    properties of the grid (``colonverify.properties.grid``: the shipped ones at 4x4 and 8x8)."""
    from colonverify.properties import check_fits, load_properties
    from colonverify.properties.grid import colon_properties

    if not prop:
        return colon_properties(config.grid)
    props = [p for _, p in load_properties(prop)]
    for p in props:
        check_fits(p, config.n_cells, 5, f"({config.grid}x{config.grid} observation)")
    return props


def _policy_name(spec: str) -> str:
    """How a policy is written in outputs: its name, or a model file's path as typed from here."""
    return spec if spec in ("lumen", "random") else display_path(spec)


def _colon(name: str) -> Any:
    from colonverify.env.geometry import make_colon

    return make_colon(one_colon(name))


def _print_result(result: dict[str, Any], as_json: bool, config: Any, title: str) -> None:
    """``result`` with its grid, as one JSON line or as a table under ``title``."""
    result["grid"] = config.grid
    if as_json:
        typer.echo(json.dumps(result))
    else:
        _print_table(title, result)


def _print_table(title: str, rows: dict[str, Any]) -> None:
    table = []
    for key, value in rows.items():
        if key == "runtime":  # per property: steps in the precondition / forbidden actions taken
            for name, counts in value.items():
                hits = f"{counts['theta_hits']} / {counts['theta_violations']}"
                table.append([plain(f"{name} hits / violations"), hits])
            continue
        table.append([plain(METRIC_LABELS.get(key, key)), _value(value)])
    columns = [Column("metric", key=True), Column("value", justify="right")]
    print_table(stdout_console(), plain(title), columns, table)


def _value(value: Any) -> str:
    """A metric for people: a rate of thousands without false decimals, a small value with three."""
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3f}"
    return plain(value)


@sim_app.command("run")
def run(
    policy: PolicyArg = "lumen",
    colon: ColonOption = "colon3",
    episodes: Annotated[int, typer.Option(
        "--episodes", metavar="N", min=1, max=10**6, help="Number of episodes.",
    )] = 10,
    seed: SeedOpt = 0,
    as_json: JsonOpt = False,
    prop: PropertyOption = None,
    grid: GridOpt = None,
) -> None:  # fmt: skip
    """Evaluate a policy: success rate, mean steps, mean contacts, normalised distance, path ratio.

    Also counts, per property (default: the four colon properties), the steps whose observation lay in
    its precondition (theta_hits) and those where the policy took the forbidden action (theta_violations).
    """
    with user_errors():
        from colonverify.env.baselines import evaluate_policy, make_policy

        model = _colon(colon)
        pol = make_policy(policy, seed)
        config = _env_config(pol, grid)
        props = _monitored(prop, config)
        with stderr_progress() as bar:
            task = bar.add_task(f"{colon}: episodes", total=episodes)
            result = evaluate_policy(
                pol, model, episodes=episodes, seed=seed, on_episode=lambda n: bar.advance(task, n),
                properties=props, config=config,
            )  # fmt: skip
        result["policy"] = _policy_name(policy)
        result["seed"] = seed
        _print_result(result, as_json, config, f"{result['policy']} on {colon} ({episodes} episodes)")


@sim_app.command("bench")
def bench(
    envs: Annotated[int, typer.Option(
        "--envs", metavar="N", min=1, max=2**16, help="Tips stepped together.",
    )] = 64,
    steps: Annotated[int, typer.Option("--steps", metavar="N", min=1, help="Batched steps to time.")] = 2000,
    colon: ColonOption = "colon3",
    seed: SeedOpt = 0,
    policy: Annotated[str, typer.Option(
        "--policy", metavar="NAME", help="random (precomputed actions) or lumen (policy time included).",
    )] = "random",
    as_json: JsonOpt = False,
    grid: GridOpt = None,
) -> None:  # fmt: skip
    """Measure env steps per second of the batched environment (rendering the observation included)."""
    with user_errors():
        from colonverify.env.bench import bench_vector

        if policy not in ("random", "lumen"):
            raise UsageError(f"--policy for bench must be random or lumen, got {policy!r}")
        config = _env_config(None, grid)
        result = bench_vector(
            _colon(colon), num_envs=envs, steps=steps, seed=seed, config=config, policy=policy
        )
        _print_result(result, as_json, config, f"batched simulator, {envs} tips x {steps} steps on {colon}")


@sim_app.command("render")
def render(
    policy: PolicyArg = "lumen",
    colon: ColonOption = "colon3",
    out: Annotated[Path, typer.Option(
        "--output", "-o", metavar="FILE", dir_okay=False, help="Output image (.png, .pdf or .svg).",
    )] = Path("run.png"),
    seed: SeedOpt = 0,
    frames: Annotated[int, typer.Option(
        "--frames", metavar="N", min=1, max=8, help="Endoscope frames to show (1-8).",
    )] = 4,
    prop: PropertyOption = None,
    grid: GridOpt = None,
) -> None:  # fmt: skip
    """Run one episode and draw the colon, the tip's trajectory, contact points and endoscope frames.

    Steps decided inside a property's precondition are circled, and those that took the forbidden
    action (runtime violations; default properties: the four colon ones) are crossed.
    """
    with user_errors():
        from colonverify.env.baselines import make_policy
        from colonverify.env.plot import plot_run, record_episode

        if out.suffix.lower() not in (".png", ".pdf", ".svg"):  # what matplotlib writes
            raise UsageError(f"--output {out} must end in .png, .pdf or .svg")
        colon_model = _colon(colon)
        pol = make_policy(policy, seed)
        config = _env_config(pol, grid)
        run_ = record_episode(
            pol, colon_model, seed=seed, n_frames=frames, config=config, properties=_monitored(prop, config)
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        plot_run(run_, out, title=f"{_policy_name(policy)} on {colon} (seed {seed})")
        _print_table(
            f"{_policy_name(policy)} on {colon} (seed {seed}), one episode",
            {
                "success": bool(run_.success),
                "steps": int(run_.steps),
                "contacts": int(run_.contacts),
                "normalized_distance": float(run_.normalized_distance),
                "mean_path_ratio": float(run_.path_ratio),
                "theta hits": _count(run_.theta_hit),
                "theta violations": _count(run_.theta_violation),
            },
        )
        typer.echo(f"wrote {display_path(out)}")


def _count(steps: Any) -> int:
    """How many steps a per-step mask marks (0 when nothing was monitored)."""
    return 0 if steps is None else int(steps.sum())
