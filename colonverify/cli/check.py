"""``colonverify check MODEL``: verify one model against property files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from colonverify.cli._common import (
    MAX_PROCESSES,
    MethodOption,
    PropertyOption,
    check_method,
    count_options,
    plain,
    quiet_numpy,
    user_errors,
)
from colonverify.cli.app import app


@app.command()
def check(
    model: Annotated[
        Path,
        typer.Argument(
            help="Policy model: .onnx, TorchScript .pt/.pth or an SB3 model.zip (a pickled module or a "
            "state_dict: `colonverify export` it first)."
        ),
    ],
    properties: Annotated[
        list[Path] | None,
        typer.Argument(
            metavar="PROPERTY",
            help="Property files (.vnnlib/.vnnlib.gz/.toml) or folders, as in VNN-COMP's "
            "`check net.onnx prop.vnnlib`; the same as -p.",
            show_default=False,
        ),
    ] = None,
    prop: PropertyOption = None,
    method: MethodOption = "auto",
    timeout: Annotated[float, typer.Option(metavar="SECONDS", help="Seconds per property.", min=0.0)] = 60.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as one JSON object.")] = False,
    result_file: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE", help="Also write the VNN-COMP result file (needs exactly one property)."
        ),
    ] = None,
    count: Annotated[
        bool,
        typer.Option(
            "--count",
            help="Also measure each property's violation rate after its verdict: bounds on the fractions "
            "of the precondition that violate / hold (a column of the table; violation_rate in --json).",
        ),
    ] = False,
    count_timeout: Annotated[
        float | None,
        typer.Option(
            metavar="SECONDS",
            help="Seconds per property for --count, besides --timeout (default: --timeout).",
            min=0.0,
        ),
    ] = None,
    count_method: Annotated[
        str,
        typer.Option(
            metavar="NAME",
            help="--count: auto (exact bookkeeping if it settles quickly, else the estimate), exact (the "
            "split engine's bisection bookkeeping, certain bounds) or estimate (CountingProVe sampling, "
            "bounds at a stated confidence).",
        ),
    ] = "auto",
    seed: Annotated[int, typer.Option(metavar="N", help="Seed for the engines' random choices.", min=0)] = 0,
    certificate: Annotated[
        Path | None,
        typer.Option(
            "--certificate",
            metavar="DIR",
            help="Write the checked certificate of every property that holds to DIR/<property>.cert.npz "
            "(re-check one with `colonverify check-proof`).",
        ),
    ] = None,
    jobs: Annotated[
        int,
        typer.Option(
            metavar="N",
            help="Worker processes per query: a query not decided within a short first try is split "
            "into pieces decided on N cores (default 1: in this process).",
            min=1,
            max=MAX_PROCESSES,
        ),
    ] = 1,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bar on stderr.")] = False,
) -> None:
    """Verify one model against safety properties.

    Exit code: 0 every property holds, 1 some property is violated, 2 bad input, 3 some answer is
    unknown or timed out (and none is violated).
    """
    with user_errors(), quiet_numpy():
        import math

        from colonverify.atomic import check_output_path, refuse_inputs
        from colonverify.errors import UsageError
        from colonverify.loaders import load_model
        from colonverify.paths import display_path
        from colonverify.properties import check_fits, load_properties
        from colonverify.verify import VerifyOptions
        from colonverify.verify.pair import PairResult
        from colonverify.verify.parallel import verify_parallel
        from colonverify.verify.verdict_text import exit_code, vnncomp_result, write_atomic

        check_method(method)
        if not math.isfinite(timeout) or timeout <= 0:
            raise UsageError(f"--timeout must be a positive number of seconds, got {timeout}")
        counting = count_options(count, count_method, count_timeout, timeout, seed)
        if certificate is not None and certificate.exists() and not certificate.is_dir():
            raise UsageError(f"--certificate {certificate} is not a folder")
        if result_file is not None:
            check_output_path(result_file, "--result-file", create=False)  # folders: when it is written
            refuse_inputs(result_file, "--result-file", [model, *(properties or []), *(prop or [])])
        loaded = load_model(model)
        # default: the shipped four for the model's input size (16: 4x4, 64: properties/grid8/)
        props = load_properties(
            [*(properties or []), *(prop or [])] or None, loaded.network.input_dim, model=model
        )
        for _, p in props:
            check_fits(p, loaded.network.input_dim, loaded.network.output_dim, model)
        if result_file is not None and len(props) != 1:
            raise UsageError(f"--result-file needs exactly one property, got {len(props)} (pick one with -p)")
        options = VerifyOptions(method=method, timeout=timeout, seed=seed)
        results = []
        quiet = as_json or no_progress  # no progress bars on stderr
        for path, p in _progress(props, quiet):
            results.append((path, p, verify_parallel(loaded, p, options, jobs)))
        rates = [None] * len(results) if counting is None else _rates(loaded, results, counting, quiet)
        if result_file is not None:
            write_atomic(result_file, vnncomp_result(results[0][2]))
        if certificate is not None:
            for _path, p, v in results:
                if v.status.holds and v.certificate is not None:
                    write_atomic(certificate / f"{p.name}.cert.npz", v.certificate.to_bytes())
        if as_json:
            doc = {
                "model": display_path(model),
                "network": loaded.network.describe(),
                "results": [
                    PairResult(p.name, None if path is None else display_path(path), v, rate).to_json()
                    for (path, p, v), rate in zip(results, rates, strict=True)
                ],
            }
            typer.echo(json.dumps(doc, indent=2))
        else:
            _print_table(display_path(model), loaded.network, results, rates if counting else None)
    raise typer.Exit(code=exit_code([v.status for _, _, v in results]))


def _progress(items: list, quiet: bool):
    """The items, with a progress bar on stderr (none when ``quiet``: --json, --no-progress)."""
    if quiet or len(items) < 2:  # one property (a VNN-COMP instance): no bar, no import of it
        yield from items
        return
    from colonverify.cli._output import stderr_progress

    with stderr_progress() as progress:
        task = progress.add_task("verifying", total=len(items))
        for item in items:
            progress.update(task, description=f"verifying {plain(item[1].name)}")
            yield item
            progress.advance(task)


def _rates(loaded, results: list, counting, quiet: bool) -> list:
    """Each property's violation rate (JSON), measured after every verdict, with a progress bar on stderr."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    from colonverify.cli._output import stderr_progress
    from colonverify.verify.count import measure_rate

    rates = []
    columns = (TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn())
    with stderr_progress(*columns, quiet=quiet) as progress:
        for _path, p, v in results:
            task = progress.add_task(f"counting {plain(p.name)}", total=1.0)
            rate = measure_rate(
                loaded, p, v.status, counting, lambda f, t=task: progress.update(t, completed=f)
            )
            progress.remove_task(task)
            rates.append(rate.to_json())
    return rates


def _print_table(model: str, network, results: list, rates: list | None) -> None:
    """One row per property (short cells only), then what each verdict rests on below it: the
    counterexample as the image it is, the reason of an unknown, the violation rate."""
    from colonverify.cli._output import Column, print_table, print_title, stdout_console
    from colonverify.numbers import format_margin, format_seconds
    from colonverify.verify.count import format_rate
    from colonverify.verify.verdict_text import STATUS_STYLE, STATUS_WORD, counterexample_summary

    console = stdout_console()
    columns = [
        Column("property", key=True),
        Column("verdict"),
        Column("engine"),
        Column("time", justify="right"),
        Column("margin", justify="right"),
    ]
    rows = [
        [
            plain(p.name),
            f"[{STATUS_STYLE[v.status]}]{STATUS_WORD[v.status]}[/]",
            plain(v.method),
            f"{format_seconds(v.time_s)} s",
            format_margin(v.margin),
        ]
        for _path, p, v in results
    ]
    print_table(console, plain(f"{model} ({network.describe()})"), columns, rows)
    for i, (_path, p, v) in enumerate(results):
        summary = "" if v.status.holds else counterexample_summary(v, network.output_dim)
        if v.status.holds:
            summary = _proof_line(v)
        rate = format_rate(rates[i], ", ") if rates is not None else ""
        if not summary and not rate:
            continue
        first, _, rest = summary.partition("\n")
        console.print()
        print_title(console, f"{plain(p.name)} {STATUS_WORD[v.status]}: {plain(first)}".rstrip(": "))
        for line in rest.split("\n") if rest else []:
            console.print(f"  {plain(line)}", overflow="fold")
        if rate:
            print_title(console, f"  violation rate: {plain(rate)}")


def _proof_line(v) -> str:
    """What a "holds" rests on: the independent checker's report on its certificate."""
    from colonverify.numbers import format_margin, format_seconds

    report = v.checked
    if report is None or v.certificate is None or not report.accepted:
        return v.reason
    leaves = f"{report.leaves} " + ("leaf" if report.leaves == 1 else "leaves")
    return (
        f"proof checked ({v.certificate.engine} certificate, {leaves}, certified margin "
        f"{format_margin(report.worst)}, checked in {format_seconds(report.seconds)} s)"
    )
