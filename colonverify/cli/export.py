"""``colonverify export MODEL -o OUT.onnx``: a pickled module or a state_dict -> a closed ONNX artifact."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from colonverify.cli._common import plain, quiet_numpy, user_errors
from colonverify.cli.app import app


@app.command()
def export(
    model: Annotated[
        Path,
        typer.Argument(
            help="A PyTorch .pt/.pth file: a pickled nn.Module (torch.save(module)) or a state_dict."
        ),
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="FILE", help="The ONNX file to write (.onnx).")
    ],
    activation: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help="For a state_dict: the activation between its Linear layers (relu; colonverify verifies "
            "ReLU networks, so tanh is refused). A state_dict is refused without it.",
        ),
    ] = None,
) -> None:
    """Export a pickled PyTorch module or a state_dict to ONNX, a file whose bytes alone fix what it
    computes, so that check can verify it (check refuses both kinds of file, with this command as the fix).

    A module is loaded with torch.load(weights_only=False) (export only files you trust), put in eval mode
    and traced as deployment runs it, module(x) under torch.no_grad(); a state_dict becomes its Linear
    layers in key order with --activation between them. The export is refused (exit 2, nothing written)
    if the tracer warns (data-dependent control flow), if forward is random, has hooks or asks whether it
    is traced, or if onnxruntime on the written bytes and module(x) disagree on 512 inputs from [0, 1]^n
    and [-10, 10]^n. ONNX, TorchScript and SB3 model.zip files are already closed artifacts: they are not
    converted (exit 2); check them directly.
    """
    with user_errors(), quiet_numpy():
        from colonverify.atomic import check_output_path, refuse_inputs
        from colonverify.errors import UsageError
        from colonverify.loaders.export import POINTS, ActivationError, check_activation, export_onnx

        if output.suffix.lower() != ".onnx":
            raise UsageError(f"--output {output} must end in .onnx (the model is written as ONNX)")
        try:  # the library's messages name its parameter, activation; here it is the flag
            check_activation(activation)
            refuse_inputs(output, "--output", [model])
            check_output_path(output, "--output", create=False)
            written = export_onnx(model, output, activation)
        except ActivationError as exc:
            raise UsageError(f"--{exc}") from None
    typer.echo(f"wrote {plain(written)}: what {plain(model)} computes")
    typer.echo(f"checked against it on {2 * POINTS} inputs; verify it with:")
    typer.echo(f"colonverify check {plain(written)}")
