"""A policy's exact certificate: one entry per property from a whole verdict, and whether it proves them all.

What ``train --certify`` writes into a sidecar and every repair loop checks; nothing here imports torch.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from colonverify.properties.property import Property


@dataclass(frozen=True)
class CertificateEntry:
    """One property's exact verdict on a policy (a checked proof for every ``unsat``)."""

    property: str
    fingerprint: str
    status: str
    """``unsat`` (proved), ``sat``, ``timeout``, ``unknown`` or ``error``."""
    engine: str
    margin: float | None
    margin_upper: float | None
    time_s: float
    proof_check_s: float | None
    counterexample: list[float] | None
    """The violating input of a ``sat`` verdict (not written to sidecars)."""

    def to_json(self) -> dict[str, Any]:
        """The sidecar's entry: every field but the counterexample, in field order."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "counterexample"}


@dataclass(frozen=True)
class PolicyCertificate:
    """The entries of every property, in the properties' order."""

    entries: tuple[CertificateEntry, ...]

    @property
    def certified(self) -> bool:
        """Every property proved (``unsat``); an empty certificate proves nothing."""
        return bool(self.entries) and all(e.status == "unsat" for e in self.entries)

    def to_json(self) -> list[dict[str, Any]]:
        """The sidecar's ``certificate`` list."""
        return [e.to_json() for e in self.entries]


def exact_certificate(
    model: Any, props: list[Property], timeout: float, quick: float | None = None
) -> PolicyCertificate:
    """Verify ``model`` (a LoadedModel: replayed on its runtime) against every property; one entry each.
    With ``quick`` (below ``timeout``) every property first gets ``quick`` seconds, and the undecided ones
    the full ``timeout`` only if none is violated (a violated policy is not certified anyway)."""
    if quick is None or quick >= timeout:
        return PolicyCertificate(tuple(_certificate_entry(model, p, timeout) for p in props))
    first = [_certificate_entry(model, p, quick) for p in props]
    if any(c.status == "sat" for c in first):
        return PolicyCertificate(tuple(first))
    undecided = ("timeout", "unknown")
    full = [
        _certificate_entry(model, p, timeout) if c.status in undecided else c for p, c in zip(props, first)
    ]
    return PolicyCertificate(tuple(full))


def _certificate_entry(model: Any, prop: Property, timeout: float) -> CertificateEntry:
    from colonverify.verify import VerifyOptions, verify

    doc = verify(model, prop, VerifyOptions(method="auto", timeout=timeout)).to_json()
    return CertificateEntry(
        property=prop.name,
        fingerprint=prop.fingerprint(),
        status=doc["status"],
        engine=doc["method"],
        margin=doc.get("margin"),
        margin_upper=doc.get("margin_upper"),
        time_s=doc["time_s"],
        proof_check_s=doc["proof"]["check_s"] if doc["proof"] else None,
        counterexample=doc["counterexample"]["input"] if doc["counterexample"] else None,
    )


def certified(certificate: PolicyCertificate) -> bool:
    """Every property proved (``PolicyCertificate.certified``)."""
    return certificate.certified
