"""``colonverify check MODEL``: verify one model against property files."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from colonverify.atomic import check_output_path, refuse_inputs, write_atomic
from colonverify.cli._common import (
    MAX_PROCESSES,
    CountMethodOption,
    CountTimeoutOption,
    MethodOption,
    NoProgressOption,
    PropertyOption,
    SeedOption,
    count_options,
    plain,
    print_warning,
    quiet_numpy,
    user_errors,
    verify_options,
)
from colonverify.cli._output import Column, print_table, print_title, stderr_progress, stdout_console
from colonverify.cli.app import app
from colonverify.errors import UsageError
from colonverify.numbers import format_margin, format_seconds
from colonverify.paths import display_path, file_stem

if TYPE_CHECKING:
    from colonverify.loaders import LoadedModel
    from colonverify.network import Network
    from colonverify.properties.property import Property
    from colonverify.verify.count import CountOptions
    from colonverify.verify.verdict import Verdict

Checked = list[tuple[Path | None, "Property", "Verdict"]]
"""Each property's file (None: built in), the property and its verdict."""


@app.command()
def check(
    model: Annotated[Path, typer.Argument(
        help="Policy model: .onnx, TorchScript .pt/.pth or an SB3 model.zip (a pickled module or a "
        "state_dict: `colonverify export` it first).",
    )],
    properties: Annotated[list[Path] | None, typer.Argument(
        metavar="PROPERTY", show_default=False, help="Property files (.vnnlib/.vnnlib.gz/.toml) or folders, "
        "as in VNN-COMP's `check net.onnx prop.vnnlib`; the same as -p.",
    )] = None,
    prop: PropertyOption = None,
    method: MethodOption = "auto",
    timeout: Annotated[float, typer.Option(metavar="SECONDS", min=0.0, help="Seconds per property.")] = 60.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as one JSON object.")] = False,
    result_file: Annotated[Path | None, typer.Option(
        metavar="FILE", help="Also write the VNN-COMP result file (needs exactly one property).",
    )] = None,
    count: Annotated[bool, typer.Option(
        "--count",
        help="Also measure each property's violation rate after its verdict: bounds on the fractions of the "
        "precondition that violate / hold (a column of the table; violation_rate in --json).",
    )] = False,
    count_timeout: CountTimeoutOption = None,
    count_method: CountMethodOption = "auto",
    seed: SeedOption = 0,
    certificate: Annotated[Path | None, typer.Option(
        "--certificate", metavar="DIR", help="Write the checked certificate of every property that holds to "
        "DIR/<property>.cert.npz (re-check one with `colonverify check-proof`).",
    )] = None,
    jobs: Annotated[int, typer.Option(
        metavar="N", min=1, max=MAX_PROCESSES, help="Worker processes per query: a query not decided within "
        "a short first try is split into pieces decided on N cores (default 1: in this process).",
    )] = 1,
    no_progress: NoProgressOption = False,
) -> None:  # fmt: skip
    """Verify one model against safety properties.

    Exit code: 0 every property holds, 1 some property is violated, 2 bad input, 3 some answer is
    unknown or timed out (and none is violated).
    """
    with user_errors(), quiet_numpy():
        from colonverify.loaders import load_model
        from colonverify.properties import check_distinct_names, check_fits, load_properties
        from colonverify.verify.pair import PairResult
        from colonverify.verify.parallel import verify_parallel
        from colonverify.verify.verdict_text import exit_code, vnncomp_result

        options = verify_options(method, timeout, seed)
        counting = count_options(count, count_method, count_timeout, timeout, seed)
        if certificate is not None and certificate.exists() and not certificate.is_dir():
            raise UsageError(f"--certificate {certificate} is not a folder")
        if certificate is not None:  # writable (or creatable) before any work
            try:
                check_output_path(certificate / "x.cert.npz", "--certificate", create=False)
            except UsageError as exc:
                why = str(exc).rpartition(": ")[2] if ": " in str(exc) else "cannot be written"
                raise UsageError(f"--certificate {certificate}: {why}") from None
        given = [*(properties or []), *(prop or [])]
        if result_file is not None:
            check_output_path(result_file, "--result-file", create=False)  # folders: when it is written
            refuse_inputs(result_file, "--result-file", [model, *given])
        loaded = load_model(model)
        # default: the shipped four for the model's input size (16: 4x4, 64: properties/grid8/)
        props = load_properties(given or None, loaded.network.input_dim, model=model)
        check_distinct_names(props)
        for _, p in props:
            check_fits(p, loaded.network.input_dim, loaded.network.output_dim, model)
        if result_file is not None and len(props) != 1:
            raise UsageError(f"--result-file needs exactly one property, got {len(props)} (pick one with -p)")
        quiet = as_json or no_progress  # no progress bars on stderr
        try:
            results: Checked = [
                (path, p, verify_parallel(loaded, p, options, jobs)) for path, p in _progress(props, quiet)
            ]
            rates: list[dict[str, Any] | None] = [None] * len(results)
            if counting is not None:
                rates = _rates(loaded, results, counting, quiet)
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write("interrupted: no verdict was printed and nothing was written\n")
            raise typer.Exit(code=130) from None
        if result_file is not None:
            write_atomic(result_file, vnncomp_result(results[0][2]))
        if certificate is not None:
            for _path, p, v in results:
                cert = certificate / f"{file_stem(p.name)}.cert.npz"
                if v.status.holds and v.certificate is not None:
                    write_atomic(cert, v.certificate.to_bytes())
                else:  # an earlier run's proof under this name is not this model's: it must not read as one
                    cert.unlink(missing_ok=True)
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


def _progress(items: list[tuple[Path, Property]], quiet: bool) -> Iterator[tuple[Path, Property]]:
    """The items, with a progress bar on stderr (none when ``quiet``: --json, --no-progress)."""
    if quiet or len(items) < 2:  # one property (a VNN-COMP instance): no bar, no import of it
        yield from items
        return
    with stderr_progress() as progress:
        task = progress.add_task("verifying", total=len(items))
        for item in items:
            progress.update(task, description=f"verifying {plain(item[1].name)}")
            yield item
            progress.advance(task)


def _rates(
    loaded: LoadedModel, results: Checked, counting: CountOptions, quiet: bool
) -> list[dict[str, Any] | None]:
    """Each property's violation rate (JSON), measured after every verdict, with a progress bar on stderr."""
    from rich.progress import BarColumn, TaskID, TextColumn, TimeElapsedColumn

    from colonverify.verify.count import RateUndefined, measure_rate

    rates: list[dict[str, Any] | None] = []
    columns = (TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn())
    with stderr_progress(*columns, quiet=quiet) as progress:
        for _path, p, v in results:
            task = progress.add_task(f"counting {plain(p.name)}", total=1.0)

            def moved(fraction: float, task: TaskID = task) -> None:
                progress.update(task, completed=fraction)

            try:
                rates.append(measure_rate(loaded, p, v.status, counting, moved).to_json())
            except RateUndefined as exc:  # the verdict stands; the rate is not defined for it
                print_warning(str(exc))
                rates.append(None)
            progress.remove_task(task)
    return rates


def _print_table(
    model: str, network: Network, results: Checked, rates: list[dict[str, Any] | None] | None
) -> None:
    """One row per property (short cells only), then what each verdict rests on below it: the
    counterexample as the image it is, the reason of an unknown, the violation rate."""
    from colonverify.verify.count import format_rate
    from colonverify.verify.verdict_text import STATUS_STYLE, STATUS_WORD, counterexample_summary

    console = stdout_console()
    columns = [Column("property", key=True), Column("verdict"), Column("engine")]
    columns += [Column("time", justify="right"), Column("margin", justify="right")]
    rows = []
    for _path, p, v in results:
        verdict, seconds = f"[{STATUS_STYLE[v.status]}]{STATUS_WORD[v.status]}[/]", format_seconds(v.time_s)
        rows.append([plain(p.name), verdict, plain(v.method), f"{seconds} s", format_margin(v.margin)])
    print_table(console, plain(f"{model} ({network.describe()})"), columns, rows)
    for i, (_path, p, v) in enumerate(results):
        summary = _proof_line(v) if v.status.holds else counterexample_summary(v, network.output_dim)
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


def _proof_line(v: Verdict) -> str:
    """What a "holds" rests on: the independent checker's report on its certificate."""
    report = v.checked
    if report is None or v.certificate is None or not report.accepted:
        return v.reason
    leaves = f"{report.leaves} " + ("leaf" if report.leaves == 1 else "leaves")
    return (
        f"proof checked ({v.certificate.engine} certificate, {leaves}, certified margin "
        f"{format_margin(report.worst)}, checked in {format_seconds(report.seconds)} s)"
    )
