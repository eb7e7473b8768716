"""``select --export-safe DIR``: copy the selected models for deployment, with verification certificates.

For every selected model ``NAME.onnx`` the folder gets the model file, its sidecar ``NAME.json`` (when it
has one) and ``NAME.certificate.json``: the model's SHA-256, the colonverify version, engine and options,
and per property its name, content fingerprint, status (``unsat`` for every one), engine, margin and time.
``selection.json`` lists the exported models best first. Re-exporting overwrites the same files.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.select.ranking import ModelResult
from colonverify.spec.property import Property
from colonverify.verify.common import VerifyOptions


def certificate(m: ModelResult, props: list[tuple[Path, Property]], options: VerifyOptions) -> dict[str, Any]:
    """The certificate document of one model."""
    from colonverify import __version__
    from colonverify.loaders import file_sha256

    fingerprints = {p.name: p.fingerprint() for _, p in props}
    return {
        "model": m.model.path.name,
        "sha256": file_sha256(m.model.path),
        "colonverify_version": __version__,
        "options": dataclasses.asdict(options),
        "verdict": "completely safe" if m.safe else "not safe",
        "properties": [
            {
                "name": r["property"],
                "fingerprint": fingerprints.get(r["property"]),
                "source": r["path"],
                "status": r["status"],
                "engine": r["method"],
                "margin": r["margin"],
                "time_s": r["time_s"],
            }
            for r in m.results
        ],
    }


def export_selected(
    out: Path, selected: list[ModelResult], props: list[tuple[Path, Property]], options: VerifyOptions
) -> Path:
    """Copy ``selected`` (best first) into ``out`` with sidecars and certificates; returns ``out``."""
    from colonverify.report import write_atomic

    if out.exists() and not out.is_dir():
        raise UsageError(f"--export-safe {out} is a file, expected a directory")
    out.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    for m in selected:
        stem = m.model.rel.rsplit(".", 1)[0].replace("/", "__")  # unique even if two folders share a name
        target = out / f"{stem}{m.model.path.suffix}"
        shutil.copyfile(m.model.path, target)
        side = m.model.path.with_suffix(".json")
        if side.is_file():
            shutil.copyfile(side, out / f"{stem}.json")
        write_atomic(out / f"{stem}.certificate.json", json.dumps(certificate(m, props, options), indent=1))
        names.append(target.name)
    write_atomic(out / "selection.json", json.dumps({"selected": names}, indent=1))
    return out
