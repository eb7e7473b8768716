"""``select --export-safe DIR``: copy the selected models for deployment, with verification certificates.

Per model: the file, its sidecar, ``NAME.certificate.json`` and per property the checked proof
``NAME.PROPERTY.cert.npz``, proved again from the verified bytes (the store keeps verdicts, not proofs);
``selection.json`` lists them best first. The bytes written are the ones read once and hashed: a file
changed since it was verified is refused before anything is written. The layout: docs/selection.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import Counter
from pathlib import Path
from typing import Any

from colonverify.atomic import write_atomic
from colonverify.errors import UsageError
from colonverify.loaders import load_model, read_model_bytes
from colonverify.paths import file_stem
from colonverify.properties.property import Property
from colonverify.select.ranking import ModelResult
from colonverify.verify import verify
from colonverify.verify.common import VerifyOptions
from colonverify.version import __version__

MARGIN_KEYS = ("margin_lower", "margin_upper", "rounding_bound")
"""Optional verdict fields copied into each certificate property (None when the verdict lacks them)."""


def certificate(
    m: ModelResult, props: list[tuple[Path, Property]], options: VerifyOptions,
    proofs: dict[str, str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The certificate document of one model (``m.sha256`` is the hash of the bytes that were verified)."""
    fingerprints = {p.name: p.fingerprint() for _, p in props}
    return {
        "model": m.model.path.name,
        "sha256": m.sha256,
        "colonverify_version": __version__,
        "options": dataclasses.asdict(options),
        "safe": m.safe,
        "properties": [
            {
                "name": r["property"],
                "fingerprint": fingerprints.get(r["property"]),
                "source": r["path"],  # as select reports it (colonverify.paths.display_path)
                "status": r["status"],
                "engine": r["method"],
                "margin": r["margin"],
                **{k: r.get(k) for k in MARGIN_KEYS},
                "time_s": r["time_s"],
                "proof_file": None if proofs is None else proofs.get(r["property"]),
            }
            for r in (pair.to_json() for pair in m.results)
        ],
    }


def verified_bytes(m: ModelResult) -> bytes:
    """The model file's bytes, read once, if they are the bytes that were verified (else UsageError;
    ModelLoadError for a missing or unreadable file)."""
    data = read_model_bytes(m.model.path)
    digest = hashlib.sha256(data).hexdigest()
    if m.sha256 is None or digest != m.sha256:
        raise UsageError(
            f"{m.model.path}: the file changed after it was verified (sha256 {digest[:12]}..., verified "
            f"{(m.sha256 or 'none')[:12]}...); not exported, run select again"
        )
    return data


def _files(stem: str, m: ModelResult) -> list[str]:
    proofs = [f"{stem}.{file_stem(r.property)}.cert.npz" for r in m.results]
    return [f"{stem}{m.model.path.suffix}", f"{stem}.json", f"{stem}.certificate.json", *proofs]


def _proofs(
    m: ModelResult, data: bytes, props: list[tuple[Path, Property]], options: VerifyOptions
) -> dict[str, bytes]:
    """Per property, the checked certificate of a selected model, proved again from its verified bytes."""
    model = load_model(m.model.path, data=data)
    out = {}
    for _, prop in props:
        v = verify(model, prop, options)
        if not v.status.holds or v.certificate is None:
            raise UsageError(
                f"{m.model.path}: {prop.name} could not be proved again for its certificate "
                f"({v.status.value}: {v.reason or 'no proof'}); not exported"
            )
        out[prop.name] = v.certificate.to_bytes()
    return out


def _stem(m: ModelResult) -> str:
    return m.model.rel.rsplit(".", 1)[0].replace("/", "__")


def target_stems(selected: list[ModelResult]) -> list[str]:
    """One file stem per model: its path relative to the pool with ``/`` as ``__``, plus a short hash where
    two names would clash (case-insensitively) among the files the export writes."""
    stems = [_stem(m) for m in selected]
    for length in (8, 16, 64):
        files = [[n.casefold() for n in _files(s, m)] for s, m in zip(stems, selected)]
        taken = Counter(["selection.json", *(n for names in files for n in names)])
        clash = [i for i, names in enumerate(files) if any(taken[n] > 1 for n in names)]
        if not clash:
            return stems
        for i in clash:
            digest = hashlib.sha256(selected[i].model.rel.encode()).hexdigest()
            stems[i] = f"{_stem(selected[i])}-{digest[:length]}"
    raise UsageError("cannot give the selected models distinct file names")  # pragma: no cover


def export_selected(
    out: Path, selected: list[ModelResult], props: list[tuple[Path, Property]], options: VerifyOptions
) -> Path:
    """Copy ``selected`` (best first) into ``out`` with sidecars and certificates; returns ``out``. Every
    model's bytes are read and checked (``verified_bytes``) before anything is written."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} is a file, expected a folder to export the selected models into")
    blobs = [verified_bytes(m) for m in selected]
    stems = target_stems(selected)
    proofs = [_proofs(m, data, props, options) for m, data in zip(selected, blobs, strict=True)]
    out.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    for m, data, stem, proof in zip(selected, blobs, stems, proofs, strict=True):
        target = out / f"{stem}{m.model.path.suffix}"
        write_atomic(target, data)  # the bytes that were hashed, not a re-read of the file
        side = m.model.path.with_suffix(".json")
        if side.is_file():
            write_atomic(out / f"{stem}.json", side.read_bytes())
        files = {}
        for name, cert in proof.items():
            files[name] = f"{stem}.{file_stem(name)}.cert.npz"
            write_atomic(out / files[name], cert)
        doc = certificate(m, props, options, files)
        write_atomic(out / f"{stem}.certificate.json", json.dumps(doc, indent=1))
        names.append(target.name)
    write_atomic(out / "selection.json", json.dumps({"selected": names}, indent=1))
    return out
