"""``colonverify check-proof CERT MODEL PROPERTY``: re-check a certificate without running any engine."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from colonverify.cli._common import plain, quiet_numpy, user_errors
from colonverify.cli.app import app
from colonverify.errors import InputFileError


@app.command("check-proof")
def check_proof(
    certificate: Annotated[Path, typer.Argument(help="A certificate file (written by check --certificate).")],
    model: Annotated[Path, typer.Argument(help="The model file the certificate is about.")],
    prop: Annotated[Path, typer.Argument(metavar="PROPERTY", help="The property file it proves.")],
) -> None:
    """Re-check a "holds" certificate with the independent checker alone (no search, no solver).

    Exit code: 0 the checker accepts it (the property holds for the model as deployed), 1 it rejects
    it (the reason is printed), 2 bad input.
    """
    with user_errors(), quiet_numpy():
        from colonverify.loaders import load_model
        from colonverify.proof import Certificate, CertificateError, check
        from colonverify.properties import check_fits, load_property

        if not certificate.is_file():
            raise InputFileError(certificate, "no such certificate file")
        try:
            cert = Certificate.load(certificate)
        except CertificateError as e:
            raise InputFileError(certificate, str(e)) from None
        loaded = load_model(model)
        p = load_property(prop)
        check_fits(p, loaded.network.input_dim, loaded.network.output_dim, model)
        assert loaded.rounding is not None  # LoadedModel sets it when loaded
        report = check(loaded.network, loaded.rounding, p, cert)
    if report.accepted:
        typer.echo(f"accepted: {plain(p.name)} holds for {plain(str(model))}")
        typer.echo(f"{report.leaves} leaves checked, deployed margin <= {report.worst:.3g}")
        raise typer.Exit(code=0)
    typer.echo(f"rejected: {plain(report.reason)}")
    raise typer.Exit(code=1)
