"""A "holds" certificate: what an engine hands the independent checker, and its file format.

Bound to a network and a property by digests the checker computes itself. Per region: leaf boxes that
must tile its box and, per leaf and unsafe polytope, row weights ``lam >= 0`` and lower ReLU slopes
(NaN: CROWN's adaptive one). Any weights and slopes in [0, 1] are sound, so the checker trusts none of
these numbers. A NumPy ``.npz`` (no pickles) with a JSON header; imports nothing from colonverify.
"""

from __future__ import annotations

import builtins
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.npyio import NpzFile

FORMAT = "colonverify-certificate/1"
"""The header's ``format``: files of another format are refused."""


class CertificateError(ValueError):
    """A certificate file cannot be read (not a certificate, truncated, wrong shapes)."""


@dataclass(frozen=True, eq=False)
class RegionProof:
    """Leaves covering one property region, for all its unsafe polytopes or for those in ``polys``.

    A leaf is a box ``lo``/``hi`` (L, n) and, with ``sign``, a phase per hidden neuron (per hidden layer
    (L, n_k): +1 ``z >= 0``, -1 ``z <= 0``, 0 free). Per polytope: ``lam`` (L, k_p), per hidden layer the
    lower slopes ``alpha`` (L, n_k; NaN: adaptive) and, with phases, the multipliers ``beta`` (L, n_k).
    """

    lo: np.ndarray
    hi: np.ndarray
    lam: tuple[np.ndarray, ...]
    alpha: tuple[tuple[np.ndarray, ...], ...]
    region: int = -1
    """The property region covered (-1: the one at this proof's position in the certificate)."""
    polys: tuple[int, ...] | None = None
    """The region's unsafe polytopes proved empty here, in the order of ``lam`` (None: all of them)."""
    sign: tuple[np.ndarray, ...] | None = None
    beta: tuple[tuple[np.ndarray, ...], ...] | None = None
    rows: tuple[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]], ...] | None = None
    """Optimised hidden bounds shared by every leaf: per hidden layer ``k`` the neurons (R,), the sides
    (R,: +1 upper, -1 lower) and per layer before ``k`` the lower slopes (R, n_i) to re-derive them."""

    @property
    def n_leaves(self) -> int:
        """Number of leaf boxes."""
        return int(self.lo.shape[0])


@dataclass(frozen=True, eq=False)
class Certificate:
    """A proof that a network (``network`` digest) satisfies a property (``property`` digest)."""

    network: str
    property: str
    engine: str
    regions: tuple[RegionProof, ...]
    model_sha256: str = ""
    """SHA-256 of the model file (informational: the checker binds the proof to the network's digest)."""

    @builtins.property  # the field ``property`` shadows the builtin here
    def n_leaves(self) -> int:
        """Leaves over all regions."""
        return sum(r.n_leaves for r in self.regions)

    def to_bytes(self) -> bytes:
        """The certificate as the bytes of one compressed ``.npz`` file."""
        arrays: dict[str, Any] = {}
        shape = []
        for i, r in enumerate(self.regions):
            arrays[f"r{i}_lo"], arrays[f"r{i}_hi"] = r.lo, r.hi
            for p, (lam, alphas) in enumerate(zip(r.lam, r.alpha, strict=True)):
                arrays[f"r{i}_p{p}_lam"] = lam
                for k, a in enumerate(alphas):
                    arrays[f"r{i}_p{p}_a{k}"] = a.astype(np.float64)
                for k, b in enumerate(r.beta[p] if r.beta is not None else ()):
                    arrays[f"r{i}_p{p}_b{k}"] = b.astype(np.float64)
            for k, sg in enumerate(r.sign or ()):
                arrays[f"r{i}_s{k}"] = sg.astype(np.int8)
            for k, (neurons, sides, slopes) in enumerate(r.rows or ()):
                arrays[f"r{i}_rn{k}"] = neurons.astype(np.int64)
                arrays[f"r{i}_rs{k}"] = sides.astype(np.float64)
                for j, a in enumerate(slopes):
                    arrays[f"r{i}_ra{k}_{j}"] = a.astype(np.float64)
            shape.append({
                "polys": len(r.lam), "hidden": len(r.alpha[0]) if r.alpha else 0, "region": r.region,
                "of": None if r.polys is None else list(r.polys), "phases": r.sign is not None,
                "rows": r.rows is not None,
            })  # fmt: skip
        header = {
            "format": FORMAT, "network": self.network, "property": self.property, "engine": self.engine,
            "model_sha256": self.model_sha256, "regions": shape, "leaves": self.n_leaves,
        }  # fmt: skip
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        return buffer.getvalue()

    def save(self, path: str | Path) -> None:
        """Write the certificate file (``to_bytes``)."""
        Path(path).write_bytes(self.to_bytes())

    @staticmethod
    def from_bytes(data: bytes) -> Certificate:
        """The certificate ``to_bytes`` wrote; raises ``CertificateError`` naming what is wrong."""
        return Certificate.load(io.BytesIO(data))

    @staticmethod
    def load(path: str | Path | io.BytesIO) -> Certificate:
        """Read a certificate file; raises ``CertificateError`` naming what is wrong."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return _read(z)
        except CertificateError:
            raise
        except (zipfile.BadZipFile, EOFError):
            raise CertificateError("not a certificate file (not a NumPy .npz archive)") from None
        except ValueError as e:
            if "pickle" in str(e):  # np.load's answer to any file that is no .npy/.npz
                raise CertificateError("not a certificate file (not a NumPy .npz archive)") from None
            raise CertificateError(f"not a readable certificate (ValueError: {str(e)[:120]})") from None
        except (OSError, KeyError, TypeError) as e:
            why = str(e).split(".")[0][:120]
            raise CertificateError(f"not a readable certificate ({type(e).__name__}: {why})") from None


def _read(z: NpzFile) -> Certificate:
    """The certificate in an open ``.npz`` archive."""
    header = json.loads(bytes(z["header"]).decode())
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CertificateError(f"not a {FORMAT} file")
    regions = []
    for i, info in enumerate(header["regions"]):
        n_polys, n_hidden = int(info["polys"]), int(info["hidden"])
        lam = tuple(_floats(z, f"r{i}_p{p}_lam") for p in range(n_polys))
        phases = bool(info["phases"])
        sign = tuple(np.asarray(z[f"r{i}_s{k}"], dtype=np.int8) for k in range(n_hidden * phases))
        proof = RegionProof(
            _floats(z, f"r{i}_lo"), _floats(z, f"r{i}_hi"), lam, _per_poly(z, i, "a", n_polys, n_hidden),
            int(info["region"]), None if info["of"] is None else tuple(int(p) for p in info["of"]),
            sign if phases else None, _per_poly(z, i, "b", n_polys, n_hidden) if phases else None,
            _rows(z, i, n_hidden) if info.get("rows") else None,
        )  # fmt: skip
        regions.append(proof)
    return Certificate(
        str(header["network"]), str(header["property"]), str(header["engine"]),
        tuple(regions), str(header.get("model_sha256", "")),
    )  # fmt: skip


def _floats(z: NpzFile, key: str) -> np.ndarray:
    return np.asarray(z[key], dtype=np.float64)


def _per_poly(
    z: NpzFile, i: int, tag: str, n_polys: int, n_hidden: int
) -> tuple[tuple[np.ndarray, ...], ...]:
    """Region ``i``'s arrays ``tag`` (``a``: slopes, ``b``: multipliers) per polytope and hidden layer."""
    return tuple(tuple(_floats(z, f"r{i}_p{p}_{tag}{k}") for k in range(n_hidden)) for p in range(n_polys))


def _rows(z: NpzFile, i: int, n_hidden: int) -> tuple:
    """Region ``i``'s optimised hidden rows per hidden layer: neurons, sides, slopes of the layers before."""
    return tuple(
        (
            np.asarray(z[f"r{i}_rn{k}"], dtype=np.int64),
            _floats(z, f"r{i}_rs{k}"),
            tuple(_floats(z, f"r{i}_ra{k}_{j}") for j in range(k)),
        )  # fmt: skip
        for k in range(n_hidden)
    )
