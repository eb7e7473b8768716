"""Checked proofs: "holds" certificates and the independent checker that accepts or rejects them.

``checker.py`` and ``certificate.py`` are the trusted base and import nothing else from colonverify;
this module only adapts the package's ``Network``, ``RoundingModel`` and ``Property`` to their plain
arrays.
"""

from __future__ import annotations

from colonverify.network import Network
from colonverify.proof.certificate import Certificate, CertificateError, RegionProof
from colonverify.proof.checker import CheckReport, check_certificate, network_digest, property_digest
from colonverify.properties.property import Property
from colonverify.rounding import RoundingModel

__all__ = [
    "CheckReport", "Certificate", "CertificateError", "RegionProof", "check", "make_certificate",
]  # fmt: skip


def _layers(net: Network) -> list[tuple]:
    return [(layer.W, layer.b) for layer in net.layers]


def _regions(prop: Property) -> list[tuple]:
    return [(r.box.lo, r.box.hi, [(hs.A, hs.b) for hs in r.unsafe]) for r in prop.regions]


def make_certificate(
    net: Network, deployed: RoundingModel, prop: Property, regions: list[RegionProof], engine: str,
    model_sha256: str = "",
) -> Certificate:  # fmt: skip
    """A certificate binding the engine's per-region leaves to ``net`` (as deployed) and ``prop``."""
    return Certificate(
        network_digest(_layers(net), deployed), property_digest(prop.n_outputs, _regions(prop)), engine,
        tuple(regions), model_sha256,
    )  # fmt: skip


def check(net: Network, deployed: RoundingModel, prop: Property, cert: Certificate) -> CheckReport:
    """Run the independent checker on ``cert`` for ``net`` deployed as ``deployed`` and ``prop``."""
    return check_certificate(_layers(net), deployed, prop.n_outputs, _regions(prop), cert)
