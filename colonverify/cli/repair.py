"""``colonverify repair MODEL -o OUT``: a proved-safe copy of a policy that keeps its behaviour."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from colonverify.cli import app
from colonverify.cli._common import PropertyOption, one_colon, quiet_numpy, user_errors


@app.command()
def repair(
    model: Annotated[
        Path, typer.Argument(help="Policy to repair: .onnx, .pt/.pth or SB3 .zip (a 16 -> 5 ReLU network).")
    ],
    output: Annotated[
        Path,
        typer.Option("--output", "-o", metavar="OUT", help="Repaired policy (.onnx) + OUT.json sidecar."),
    ],
    prop: PropertyOption = None,
    colon: Annotated[
        str, typer.Option(metavar="COLON", help="Colon whose visited states the repair must keep.")
    ] = "colon3",
    rounds: Annotated[
        int, typer.Option(metavar="N", help="Verify -> counterexamples -> update rounds at most.", min=1)
    ] = 20,
    timeout: Annotated[
        float, typer.Option(metavar="SECONDS", help="Seconds per property of each exact check.", min=0.1)
    ] = 30.0,
    episodes: Annotated[
        int, typer.Option(metavar="N", help="Episodes of the before/after evaluation.", min=1)
    ] = 50,
    seed: Annotated[int, typer.Option(metavar="N", help="Seed of every random choice.", min=0)] = 0,
    method: Annotated[
        str,
        typer.Option(
            metavar="NAME",
            help="patch: add a local patch on each violated box (the original's scores are kept exactly "
            "outside them); finetune: retrain the weights, same architecture.",
        ),
    ] = "patch",
    band: Annotated[
        float,
        typer.Option(
            metavar="WIDTH", help="patch: L1 width around a box over which its patch fades out.", min=1e-6
        ),
    ] = 0.01,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object.")] = False,
) -> None:
    """Repair a policy until every property is proved (exit 0), or the budget ends (exit 1, best attempt
    written and marked unverified). Exit 2 on bad input."""
    with user_errors(), quiet_numpy():
        import math

        from colonverify.atomic import check_output_path, refuse_inputs
        from colonverify.errors import UsageError
        from colonverify.properties import check_fits, load_properties
        from colonverify.train.repair import METHODS, repair_model

        if output.suffix.lower() != ".onnx":
            raise UsageError(f"--output {output} must end in .onnx (the repaired policy is written as ONNX)")
        if not math.isfinite(timeout):
            raise UsageError(f"--timeout must be finite, got {timeout}")
        if method not in METHODS:
            raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
        if not math.isfinite(band):
            raise UsageError(f"--band must be finite, got {band}")
        refuse_inputs(output, "--output", [model, *(prop or [])])
        check_output_path(output, "--output")
        one_colon(colon)
        props = [p for _, p in load_properties(prop)]
        for p in props:
            check_fits(p, 16, 5)
        from colonverify.executor import raise_interrupt

        old_term = signal.signal(signal.SIGTERM, raise_interrupt)  # ``kill`` acts as Ctrl-C
        try:
            doc = repair_model(model, output, props, colon, seed, episodes, rounds, timeout, method, band)
        except KeyboardInterrupt:  # here, not in main(): Typer turns it into a silent exit 130
            sys.stderr.write(f"interrupted: {output} is as it was before this run\n")
            raise typer.Exit(code=130) from None
        finally:
            signal.signal(signal.SIGTERM, old_term)
    if as_json:
        typer.echo(json.dumps(doc, indent=1))
    else:
        state = "verified" if doc["verified"] else "NOT verified (best attempt written)"
        typer.echo(
            f"{doc['output']}: {state} by {doc['method']} after {doc['rounds']} rounds; action agreement "
            f"{doc['agreement']:.3f} on {doc['agreement_states']} visited states; success "
            f"{doc['before']['success_rate']:.2f} -> "
            f"{doc['after']['success_rate']:.2f}, contacts {doc['before']['mean_contacts']:.1f} -> "
            f"{doc['after']['mean_contacts']:.1f} ({doc['time_s']:.1f} s)"
        )
    raise typer.Exit(code=0 if doc["verified"] else 1)
