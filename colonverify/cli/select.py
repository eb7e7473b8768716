"""``colonverify select POOL``: verify a pool, print Table II and rank the safe policies."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from colonverify.atomic import check_output_path, refuse_inputs, write_atomic
from colonverify.cli._common import (
    MAX_PROCESSES,
    METRIC_LABELS,
    AddressOption,
    CountMethodOption,
    CountTimeoutOption,
    ExecutorOption,
    MethodOption,
    NoProgressOption,
    PropertyOption,
    SeedOption,
    about_option,
    check_executor,
    check_output_dir,
    count_options,
    plain,
    print_warning,
    quiet_numpy,
    user_errors,
    verify_options,
)
from colonverify.cli._output import (
    Column,
    common_prefix_labels,
    model_names,
    print_table,
    print_title,
    stdout_console,
)
from colonverify.cli.app import app
from colonverify.errors import ColonverifyError, UsageError
from colonverify.numbers import SHARES, fixed, format_seconds
from colonverify.paths import display_path
from colonverify.version import __version__


@app.command("select")
def select(
    pool: Annotated[Path, typer.Argument(
        help="Pool folder: every *.onnx / *.pt / *.pth below it (or one model).",
    )],
    prop: PropertyOption = None,
    method: MethodOption = "auto",
    timeout: Annotated[float, typer.Option(
        metavar="SECONDS", min=0.0, help="Seconds per (model, property).",
    )] = 60.0,
    workers: Annotated[int | None, typer.Option(
        metavar="N", min=0, max=MAX_PROCESSES,
        help="Worker processes (default: number of cores; 0: in this process).",
    )] = None,
    jobs: Annotated[int, typer.Option(
        metavar="N", min=1, max=MAX_PROCESSES,
        help="Processes per hard query when fewer pairs are left to verify than --workers (e.g. one new "
        "model in a verified pool): the idle cores split it, as check --jobs (default 1: off).",
    )] = 1,
    top: Annotated[int | None, typer.Option(
        metavar="N", min=1, help="Keep only the N best safe models in the selection.",
    )] = None,
    as_json: Annotated[bool, typer.Option(
        "--json", help="Print the selection as one JSON object on stdout.",
    )] = False,
    csv_path: Annotated[Path | None, typer.Option(
        "--csv", metavar="FILE", help="Also write one row per (model, property).",
    )] = None,
    report: Annotated[Path | None, typer.Option(
        metavar="PATH", help="Write an HTML report (tables and figures) into this folder (or .html file).",
    )] = None,
    export_safe: Annotated[Path | None, typer.Option(
        metavar="DIR", help="Copy the selected models, sidecars and certificates into this folder.",
    )] = None,
    store: Annotated[Path | None, typer.Option(
        metavar="FILE", help="Results database (default: POOL/.colonverify/results.sqlite).",
    )] = None,
    rebuild: Annotated[bool, typer.Option(
        "--rebuild", help="Ignore stored results; verify everything again.",
    )] = False,
    count: Annotated[bool, typer.Option(
        "--count", help="Also measure each pair's violation rate after its verdict (bounds on the fractions "
        "of the precondition that violate / hold; stored and resumed like the verdicts).",
    )] = False,
    count_timeout: CountTimeoutOption = None,
    count_method: CountMethodOption = "auto",
    seed: SeedOption = 0,
    executor: ExecutorOption = "local",
    address: AddressOption = None,
    eval_csv: Annotated[Path | None, typer.Option(
        metavar="FILE", help="`colonverify eval --csv` output to show as Table I in the report.",
    )] = None,
    no_progress: NoProgressOption = False,
) -> None:  # fmt: skip
    """Verify every model of a pool against every property and select the safe ones (every property holds).

    Results are kept in a SQLite store, so a re-run only verifies new or changed models and an
    interrupted run resumes. Exit code: 0 at least one model is safe, 1 none is, 2 bad input
    (a pool none of whose models could be verified included), 130 interrupted.
    """
    with user_errors(), quiet_numpy():
        from colonverify.properties import check_distinct_names, load_properties
        from colonverify.select import discover

        options = verify_options(method, timeout, seed)
        check_executor(executor, address)
        counting = count_options(count, count_method, count_timeout, timeout, seed)
        # every output is checked before the work, so a bad path fails in milliseconds, not after it
        _check_outputs(pool, prop, csv_path, report, export_safe, eval_csv)
        models = discover(pool)
        models, props = (models, load_properties(prop)) if prop else _default_selection(pool, models)
        props = _unique_properties(props)
        check_distinct_names(props)
        n_workers = workers if workers is not None else os.cpu_count() or 1
        results, db, stats = _verify_pool(
            pool, models, props, options, store, rebuild=rebuild, workers=n_workers,
            executor=executor, address=address, counting=counting, jobs=jobs,
            progress=not (no_progress or as_json),
        )  # fmt: skip
        names = list(dict.fromkeys(p.name for _, p in props))
        doc = _document(results, names, top, stats, db, options, counting)
        try:
            report_path = _write_outputs(
                results, props, options, doc, top, export_safe, csv_path, report, eval_csv
            )
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write(
                "interrupted while writing the outputs: every verdict is in the store, and each output is "
                "whole or as it was; re-run to write them\n"
            )
            raise typer.Exit(code=130) from None
        if as_json:
            typer.echo(json.dumps(doc, indent=1))
        else:
            _print_tables(results, doc, names, top)
            _print_written(csv_path, report_path, export_safe)
        _warn_unverified(results)
    raise typer.Exit(code=0 if doc["selected"] else 1)


def _check_outputs(
    pool: Path, prop: list[Path] | None, csv_path: Path | None, report: Path | None,
    export_safe: Path | None, eval_csv: Path | None,
) -> None:  # fmt: skip
    """Refuse, before any work, an output that cannot be written or would overwrite an input, and an
    ``--eval-csv`` that does not read."""
    from colonverify.select.report import report_paths
    from colonverify.select.tables import read_eval_csv

    if csv_path is not None:
        check_output_path(csv_path, "--csv", create=False)
        refuse_inputs(csv_path, "--csv", [pool, *(prop or [])])
    if report is not None:
        if report.is_file() and report.suffix.lower() not in (".html", ".htm"):  # not ours to overwrite
            raise UsageError(f"--report {report} is a file, expected a folder (or an .html file)")
        html_path, folder = report_paths(report)
        if folder is None:
            check_output_path(html_path, "--report", create=False)
            refuse_inputs(html_path, "--report", [pool, *(prop or [])])
        else:
            check_output_dir(folder, "--report")
    if export_safe is not None:
        check_output_dir(export_safe, "--export-safe")
    if eval_csv is not None:
        with about_option("--eval-csv "):
            read_eval_csv(eval_csv)


def _verify_pool(
    pool: Path, models: list, props: list, options: Any, store: Path | None, *, rebuild: bool, workers: int,
    executor: str, address: str | None, counting: Any, jobs: int, progress: bool,
) -> tuple[list, Any, Any]:  # fmt: skip
    """``select_pool`` with the results store open and a progress bar (on a terminal, with ``progress``):
    the results, the store (closed) and the run's stats. Ctrl-C exits 130 keeping what was stored; a pool
    none of whose models could be verified is bad input (a store this run made and left empty is removed)."""
    from colonverify.executor import Display
    from colonverify.select import RunStats, select_pool

    stats = RunStats()
    db, created = _open_store(store, pool)
    try:
        shown = progress and sys.stderr.isatty()
        with Display("verifying", enabled=shown, count=True) as bar:
            results = select_pool(
                models, props, options, store=db, rebuild=rebuild, workers=workers, executor=executor,
                address=address, stats=stats, on_start=bar.start, count=counting, jobs=jobs,
                on_done=lambda m, v: bar.advance(1, note=plain(m.rel)),
            )  # fmt: skip
        if results and all(m.broken for m in results):  # nothing verified: bad input, not "no safe model"
            first = results[0].errors[0]
            raise UsageError(
                f"{pool}: no model of the pool could be verified ({len(results)} tried); first problem: "
                f"{first.reason or 'unknown error'}"
            )
    except KeyboardInterrupt:
        sys.stderr.write(f"interrupted: {db.count()} results kept; re-run to resume\n")
        raise typer.Exit(code=130) from None
    except ColonverifyError:
        if stats.stored == 0:  # errors are never stored: a store this run made holds nothing
            db.close()
            _remove_created(created)
        raise
    finally:
        db.close()
    return results, db, stats


def _write_outputs(
    results: list, props: list, options: Any, doc: dict, top: int | None, export_safe: Path | None,
    csv_path: Path | None, report: Path | None, eval_csv: Path | None,
) -> Path | None:  # fmt: skip
    """The exported models (``--export-safe``), the CSV (``--csv``) and the report (``--report``): the
    report's HTML path, or None without ``--report``."""
    from colonverify.select import ranked_safe

    if export_safe is not None:  # first: it refuses (exit 2) a model file changed since it was verified
        from colonverify.select.deploy import export_selected

        export_selected(export_safe, ranked_safe(results)[: top or None], props, options)
    if csv_path is not None:
        from colonverify.select.tables import pairs_csv

        write_atomic(csv_path, pairs_csv(results))
    if report is None:
        return None
    from colonverify.select.report import write_report

    return write_report(report, results, props, doc, eval_csv=eval_csv)


def _print_written(csv_path: Path | None, report_path: Path | None, export_safe: Path | None) -> None:
    """One line per file or folder written: ``csv: PATH``, ``report: PATH``, ``exported: DIR``."""
    for what, path in (("csv", csv_path), ("report", report_path), ("exported", export_safe)):
        if path is not None:
            typer.echo(f"{what}: {display_path(path)}")


def _warn_unverified(results: list) -> None:
    """Not fatal (the other models were verified): one warning per model with an error."""
    for m in results:
        if m.errors:
            r = m.errors[0]
            what = "could not be verified" if m.broken else f"could not be verified on {r.property}"
            print_warning(f"{display_path(m.model.path)} {what}: {r.reason or 'unknown error'}")


def _open_store(store: Path | None, pool: Path) -> tuple[Any, list[Path]]:
    """The results store (``--store`` or the pool's own; never silently somewhere else) and the paths that
    opening it created, deepest first, for ``_remove_created`` when a run fails before storing anything."""
    from colonverify.select import Store, default_store_path

    if store is not None:
        path = check_output_path(store, "--store", create=False)
        prefix, suffix = "--store ", ""
    else:  # e.g. a read-only pool: the user says where results go
        path = default_store_path(pool)
        prefix, suffix = "", "; pass --store PATH to keep the results elsewhere"
        with about_option(prefix, suffix):
            check_output_path(path, "the results store", create=False)
    created = []
    missing = path
    while not os.path.lexists(missing) and missing != missing.parent:
        created.append(missing)
        missing = missing.parent
    try:
        # the pool's own store is colonverify's file: whatever it holds may be moved aside and rebuilt
        with about_option(prefix, suffix):
            return Store(path, warn=print_warning, owned=store is None), created
    except ColonverifyError:
        _remove_created(created)
        raise


def _remove_created(created: list[Path]) -> None:
    """Remove a store file this run created (with its WAL/SHM files), then its folders if left empty."""
    if created:
        store = created[0]
        for side in (store, store.with_name(store.name + "-wal"), store.with_name(store.name + "-shm")):
            with contextlib.suppress(OSError):
                side.unlink()
    for folder in created[1:]:
        with contextlib.suppress(OSError):
            folder.rmdir()


def _default_selection(pool: Path, models: list) -> tuple[list, list]:
    """Without ``-p``: the models to select and the shipped four properties of their observation grid: the
    grid the sidecars record (no model is loaded: a warm re-run stays fast), else the input size of the
    first model that loads. A pool of several grids is selected for the grid most of its policies use, with
    one warning naming the others and the command that selects them."""
    from colonverify.loaders import load_model
    from colonverify.properties import load_properties

    by_grid: dict[int, list] = {}
    for m in models:
        if m.sidecar:
            by_grid.setdefault(_sidecar_grid(m.sidecar), []).append(m)
    if by_grid:
        main = max(sorted(by_grid), key=lambda g: len(by_grid[g]))
        for g, ms in sorted(by_grid.items()):
            if g != main:
                folder = display_path(os.path.commonpath([m.path.parent for m in ms]))
                print_warning(
                    f"{display_path(pool)}: {len(ms)} policies of {g}x{g} observations are not selected "
                    "here (the shipped properties are per grid): select them with "
                    f"`colonverify select {folder}`"
                )
        kept = [m for m in models if not m.sidecar or _sidecar_grid(m.sidecar) == main]
        return kept, load_properties(None, main * main, model=by_grid[main][0].path)
    for m in models:
        try:
            n_inputs = load_model(m.path).network.input_dim
        except ColonverifyError:
            continue
        return models, load_properties(None, n_inputs, model=m.path)
    return models, load_properties(None)


def _sidecar_grid(side: dict) -> int:
    """The observation grid a sidecar's training config records (4 before ``train --grid`` existed)."""
    config = side.get("config")
    grid = config.get("grid", 4) if isinstance(config, dict) else 4
    return grid if isinstance(grid, int) else 4


def _unique_properties(props: list) -> list:
    """Each property once: the same content given twice (``theta_up.vnnlib`` and ``theta_up.toml``) or
    under two names counts once in Table II; the first occurrence is kept."""
    first: dict[str, tuple] = {}
    for path, p in props:
        first.setdefault(p.fingerprint(), (path, p))
    return list(first.values())


def _document(
    results: list, names: list[str], top: int | None, stats: Any, db: Any, options: Any, counting: Any
) -> dict:
    from colonverify.select import selection_json

    doc = selection_json(results, names, top)
    doc["run"] = {
        **stats.to_json(),
        "store": display_path(db.path),
        "method": options.method,
        "timeout": options.timeout,
        "count": None if counting is None else {"method": counting.method, "timeout": counting.timeout},
        "version": __version__,
    }
    return doc


def _fmt(v: Any, digits: int = 3, share: bool = False) -> str:
    if v is None:
        return "-"
    return fixed(v, digits, share) if isinstance(v, float) else str(v)


def _print_tables(results: list, doc: dict, names: list[str], top: int | None) -> None:
    """Table II, the ranked safe models and why the others are not safe, at the console's width; models
    named relative to their shared folder and properties by what tells them apart, never cut."""
    console = stdout_console()
    run = doc["run"]
    labels, prefix = common_prefix_labels(names)
    shown_names, root = model_names([m.model.path for m in results])
    name_of = {id(m): n for m, n in zip(results, shown_names, strict=True)}

    counted = f", {run['counted']} violation rates measured" if run["count"] else ""
    print_title(
        console,
        f"{run['pairs']} (model, property) pairs: {run['reused']} from the store, {run['verified']} verified"
        f"{counted}, in {format_seconds(run['wall_s'])} s",
    )
    if root:
        print_title(console, f"models in {plain(root)}")
    console.print()
    _print_table_two(console, doc, names, labels, prefix)
    console.print()
    _print_safe(console, results, top, name_of)
    _print_not_safe(console, results, run, name_of, dict(zip(names, labels, strict=True)))


def _print_table_two(console: Any, doc: dict, names: list[str], labels: list[str], prefix: str) -> None:
    """Table II: per group, the models violating each property (columns by their ``labels``)."""
    from colonverify.select.tables import TABLE_TWO_TAIL, table_two_rows

    title = "Table II: models violating each property"
    if prefix:
        title += f" (column X is property {plain(prefix)}X)"
    columns = [Column("group", key=True)]
    columns += [Column(plain(label), justify="right") for label in labels]
    columns += [Column(c, justify="right") for c in TABLE_TWO_TAIL]
    rows = []
    for group, *counts, undecided, errors, n_safe, total in table_two_rows(doc["table"], names):
        errors_cell = f"[bold red]{errors}[/]" if errors else "0"
        safe_cell = f"[bold green]{n_safe}[/]" if n_safe else "0"
        rows.append([plain(group), *map(str, counts), str(undecided), errors_cell, safe_cell, str(total)])
    print_table(console, title, columns, rows)


def _print_safe(console: Any, results: list, top: int | None, name_of: dict[int, str]) -> None:
    """The safe models, best first, with their metrics (the ``top`` best with ``--top``)."""
    from colonverify.select.tables import METRIC_DIGITS, METRICS, safe_rows

    n_safe = sum(m.safe for m in results)
    shown = safe_rows(results, top)
    title = f"Safe models (every property holds), best first: {n_safe} safe"
    title += f", top {top} selected" if top else ""
    if not shown:
        print_title(console, f"{title}\n[bold red]no safe model[/]")
        return
    columns = [Column("rank", justify="right", key=True), Column("model", key=True), Column("group")]
    columns += [Column(METRIC_LABELS[k].replace(" ", "\n"), justify="right") for k in METRICS]
    rows = []
    for i, m, values in shown:
        cells = [_fmt(v, METRIC_DIGITS.get(k, 3), k in SHARES) for k, v in zip(METRICS, values, strict=True)]
        rows.append([str(i), plain(name_of[id(m)]), plain(m.model.group), *cells])
    print_table(console, title, columns, rows)


def _print_not_safe(
    console: Any, results: list, run: dict, name_of: dict[int, str], label_of: dict[str, str]
) -> None:
    """Why each model that is not safe is not: violated, undecided or errors, and the measured rates."""
    from colonverify.select.tables import not_safe_rows
    from colonverify.verify.count import format_rate
    from colonverify.verify.pair import PairResult

    def label(r: PairResult) -> str:  # a pair's property as its column says it
        return label_of.get(r.property, r.property)

    unsafe = not_safe_rows(results)
    if not unsafe:
        return
    console.print()
    columns = [Column("model", key=True), Column("group"), Column("violated"), Column("undecided / errors")]
    if run["count"]:
        columns.insert(3, Column("violation rate"))
    rows = []
    for why in unsafe:
        violated = ", ".join(label(r) for r in why.violated) or "-"
        undecided = ", ".join(f"{label(r)}: {r.status.value}" for r in why.undecided + why.errors) or "-"
        row = [plain(text) for text in (name_of[id(why.model)], why.model.model.group, violated, undecided)]
        if run["count"]:
            rates = "\n".join(f"{label(r)}: {format_rate(r.rate, ', ')}" for r in why.rated)
            row.insert(3, plain(rates))
        rows.append(row)
    print_table(console, "Models that are not safe", columns, rows)
