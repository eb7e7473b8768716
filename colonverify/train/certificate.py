"""A policy's exact certificate: one entry per property from a whole verdict, and whether it proves them all.

The certificate is what ``train --certify`` writes into a sidecar and what every repair loop checks after
each change: the verification-guided training (``colonverify.train.certify``), the local-patch fallback
(``colonverify.train.patch``) and ``colonverify repair`` (``colonverify.train.repair``) all decide "safe"
with ``certified``. Nothing here imports torch.
"""

from __future__ import annotations

from typing import Any

from colonverify.properties.property import Property


def exact_certificate(
    model: Any, props: list[Property], timeout: float, quick: float | None = None
) -> list[dict[str, Any]]:
    """Verify ``model`` (a LoadedModel: replayed on its runtime) against every property; one entry each.

    With ``quick`` (seconds, below ``timeout``) every property is first verified within ``quick``; those
    left undecided (timeout, unknown) get the full ``timeout`` only when no property is violated: a
    violated policy is not certified whatever they are (``train --certify`` changes it next), so they are
    reported as that first verdict. Every ``unsat`` is a whole verdict (a checked proof) either way.
    """
    if quick is None or quick >= timeout:
        return [_certificate_entry(model, p, timeout) for p in props]
    first = [_certificate_entry(model, p, quick) for p in props]
    if any(c["status"] == "sat" for c in first):
        return first
    return [
        _certificate_entry(model, p, timeout) if c["status"] in ("timeout", "unknown") else c
        for p, c in zip(props, first)
    ]


def _certificate_entry(model: Any, prop: Property, timeout: float) -> dict[str, Any]:
    from colonverify.verify import VerifyOptions, verify

    doc = verify(model, prop, VerifyOptions(method="auto", timeout=timeout)).to_json()
    return {
        "property": prop.name,
        "fingerprint": prop.fingerprint(),
        "status": doc["status"],
        "engine": doc["method"],
        "margin": doc.get("margin"),
        "margin_upper": doc.get("margin_upper"),
        "time_s": doc["time_s"],
        "proof_check_s": doc["proof"]["check_s"] if doc["proof"] else None,
        "counterexample": doc["counterexample"]["input"] if doc["counterexample"] else None,
    }


def certified(certificate: list[dict[str, Any]]) -> bool:
    """Every property proved (``unsat``)."""
    return bool(certificate) and all(c["status"] == "unsat" for c in certificate)
