"""``colonverify repair MODEL -o OUT``: a proved-safe copy of a policy that keeps its behaviour."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from colonverify.atomic import check_output_path, refuse_inputs
from colonverify.cli._common import PropertyOption, check_choice, one_colon, plain, quiet_numpy, user_errors
from colonverify.cli._output import Column, print_table, print_title, stdout_console
from colonverify.cli.app import app
from colonverify.errors import UsageError


@app.command()
def repair(
    model: Annotated[Path, typer.Argument(
        help="Policy to repair: .onnx, .pt/.pth or SB3 .zip (a 16 -> 5 ReLU network).",
    )],
    output: Annotated[Path, typer.Option(
        "--output", "-o", metavar="FILE", help="Repaired policy (.onnx) + its .json sidecar.",
    )],
    prop: PropertyOption = None,
    colon: Annotated[str, typer.Option(
        metavar="COLON", help="Colon whose visited states the repair must keep.",
    )] = "colon3",
    rounds: Annotated[int, typer.Option(
        metavar="N", min=1, help="Verify -> counterexamples -> update rounds at most.",
    )] = 20,
    timeout: Annotated[float, typer.Option(
        metavar="SECONDS", min=0.1, help="Seconds per property of each round's exact check.",
    )] = 60.0,
    episodes: Annotated[int, typer.Option(
        metavar="N", min=1, help="Episodes of the before/after evaluation.",
    )] = 50,
    seed: Annotated[int, typer.Option(metavar="N", min=0, help="Seed of every random choice.")] = 0,
    strategy: Annotated[str, typer.Option(
        "--strategy", metavar="NAME",
        help="patch: add a local patch on each violated box (the original's scores are kept exactly outside "
        "them); finetune: retrain the weights, same architecture.",
    )] = "patch",
    band: Annotated[float, typer.Option(
        metavar="NUMBER", min=1e-6, help="patch: L1 width around a box over which its patch fades out.",
    )] = 0.01,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object.")] = False,
) -> None:  # fmt: skip
    """Repair a policy until every property is proved (exit 0), or the budget ends (exit 1, best attempt
    written and marked unverified). Exit 2 on bad input."""
    with user_errors(), quiet_numpy():
        from colonverify.executor import sigterm_interrupts
        from colonverify.properties import check_fits, load_properties
        from colonverify.train.repair import METHODS, repair_model

        if output.suffix.lower() != ".onnx":
            raise UsageError(f"--output {output} must end in .onnx (the repaired policy is written as ONNX)")
        if not math.isfinite(timeout):
            raise UsageError(f"--timeout must be finite, got {timeout}")
        check_choice("--strategy", strategy, METHODS)
        if not math.isfinite(band):
            raise UsageError(f"--band must be finite, got {band}")
        from colonverify.loaders import read_model_bytes

        refuse_inputs(output, "--output", [model, *(prop or [])])
        sidecar = output.with_suffix(".json")
        if sidecar.resolve() == model.with_suffix(".json").resolve() and output.resolve() != model.resolve():
            raise UsageError(
                f"--output {output} would replace {sidecar}, the sidecar of the input {model}; write to "
                "another path"
            )
        check_output_path(output, "--output", create=False)  # no folder made before the inputs are read
        one_colon(colon)
        props = [p for _, p in load_properties(prop)]
        for p in props:
            check_fits(p, 16, 5)
        read_model_bytes(model)  # a missing or unreadable model: exit 2, nothing created
        check_output_path(output, "--output")
        try:
            with sigterm_interrupts():  # ``kill`` acts as Ctrl-C
                doc = repair_model(
                    model, output, props, colon, seed, episodes, rounds, timeout, strategy, band
                )
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write(f"interrupted: {output} is as it was before this run\n")
            raise typer.Exit(code=130) from None
    if as_json:
        typer.echo(json.dumps(doc, indent=1))
    else:
        _print_result(doc)
    raise typer.Exit(code=0 if doc["verified"] else 1)


def _print_result(doc: dict) -> None:
    """What repair did, in short lines: the verdict and its cost, then behaviour before and after."""
    console = stdout_console()
    if doc.get("already_safe"):
        state = "already safe, unchanged (every property proved)"
    else:
        state = "verified" if doc["verified"] else "NOT verified (best attempt written)"
        rounds = f"{doc['rounds']} round{'' if doc['rounds'] == 1 else 's'}"
        patches = doc.get("patches") or 0
        made = f", {patches} patch{'' if patches == 1 else 'es'}" if doc["method"] == "patch" else ""
        state = f"{state} by {doc['method']} after {rounds}{made}"
    print_title(console, f"{state} in {doc['time_s']:.1f} s")
    print_title(console, f"wrote {plain(doc['output'])}")
    print_title(
        console,
        f"action agreement with the original: {doc['agreement']:.3f} on {doc['agreement_states']} "
        "visited states",
    )
    rows = [
        ["success", f"{doc['before']['success_rate']:.2f}", f"{doc['after']['success_rate']:.2f}"],
        ["contacts", f"{doc['before']['mean_contacts']:.1f}", f"{doc['after']['mean_contacts']:.1f}"],
    ]
    columns = [Column("metric", key=True), *(Column(h, justify="right") for h in ("before", "after"))]
    print_table(console, None, columns, rows)
