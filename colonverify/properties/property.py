"""The one property representation: where the network must never map inputs to.

A ``Property`` is a disjunction of ``Region``s, each an input ``Box`` with a disjunction of UNSAFE output
polytopes ``{y : A y <= b}`` (``HalfSpaces``): nnenum's normal form, which VNN-LIB and TOML parse into.
It is violated (SAT) iff some region maps an input of its box into one of its unsafe polytopes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from colonverify.network import FloatArray, frozen_array


def _frozen(a: npt.ArrayLike) -> FloatArray:
    return frozen_array(np.asarray(a, dtype=np.float64) + 0.0)  # + 0.0 turns -0.0 into 0.0 (stable hashes)


@dataclass(frozen=True, eq=False)
class Box:
    """Axis-aligned input box ``lo <= x <= hi`` (both shape (n,))."""

    lo: FloatArray
    hi: FloatArray

    def __post_init__(self) -> None:
        lo, hi = _frozen(self.lo), _frozen(self.hi)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"Box bounds must be two vectors of one length, got {lo.shape} and {hi.shape}")
        if np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)):
            raise ValueError("Box bounds must be finite")
        if np.any(lo > hi):
            raise ValueError("Box has lo > hi")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def dim(self) -> int:
        """Number of inputs."""
        return int(self.lo.shape[0])

    @property
    def center(self) -> FloatArray:
        """Midpoint of the box."""
        return (self.lo + self.hi) / 2

    def contains(self, x: npt.ArrayLike, tol: float = 0.0) -> bool:
        """Whether ``x`` lies in the box, up to ``tol``."""
        x = np.asarray(x, dtype=np.float64)
        return bool(np.all(x >= self.lo - tol) and np.all(x <= self.hi + tol))

    def clip(self, x: npt.ArrayLike) -> FloatArray:
        """The nearest point of the box."""
        return np.clip(np.asarray(x, dtype=np.float64), self.lo, self.hi)

    def same_as(self, other: Box) -> bool:
        """Exact equality of the bounds."""
        return bool(np.array_equal(self.lo, other.lo) and np.array_equal(self.hi, other.hi))


@dataclass(frozen=True, eq=False)
class HalfSpaces:
    """The polytope ``{y : A y <= b}``; ``A`` (k, m), ``b`` (k,). ``k = 0`` is the whole output space."""

    A: FloatArray
    b: FloatArray

    def __post_init__(self) -> None:
        A, b = _frozen(self.A), _frozen(np.asarray(self.b, dtype=np.float64).reshape(-1))
        if A.ndim != 2 or A.shape[0] != b.shape[0]:
            raise ValueError(f"HalfSpaces needs A (k,m) and b (k,), got {A.shape} and {b.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("HalfSpaces coefficients must be finite")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)

    @property
    def n_constraints(self) -> int:
        """Number of rows k."""
        return int(self.A.shape[0])

    def slack(self, y: npt.ArrayLike) -> FloatArray:
        """``b - A y`` per row (all >= 0 means y is inside); y (m,) or (N, m) -> (k,) or (N, k)."""
        y = np.asarray(y, dtype=np.float64)
        return self.b - y @ self.A.T

    def same_as(self, other: HalfSpaces) -> bool:
        """Exact equality of the coefficients."""
        return bool(np.array_equal(self.A, other.A) and np.array_equal(self.b, other.b))


@dataclass(frozen=True, eq=False)
class Region:
    """One input box and the output polytopes that are unsafe for inputs in it (a disjunction)."""

    box: Box
    unsafe: tuple[HalfSpaces, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "unsafe", tuple(self.unsafe))
        if not self.unsafe:
            raise ValueError("a Region needs at least one unsafe output polytope")


@dataclass(frozen=True, eq=False)
class Property:
    """A safety property: violated iff some region maps an input of its box into one of its unsafe sets."""

    name: str
    regions: tuple[Region, ...]
    n_outputs: int
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        regions = tuple(self.regions)
        if not regions:
            raise ValueError("a Property needs at least one region")
        n_in = regions[0].box.dim
        for r in regions:
            if r.box.dim != n_in:
                raise ValueError("all regions of a property must have the same input dimension")
            for hs in r.unsafe:
                if hs.A.shape[1] != self.n_outputs:
                    raise ValueError(
                        f"output constraints have {hs.A.shape[1]} columns, expected {self.n_outputs}"
                    )
        object.__setattr__(self, "regions", regions)

    @property
    def n_inputs(self) -> int:
        """Number of network inputs the property talks about."""
        return self.regions[0].box.dim

    def margin(self, x: npt.ArrayLike, y: npt.ArrayLike) -> float:
        """Signed violation of one input/output pair: >= 0 iff (x, y) violates the property.

        For a polytope the violation is ``min_k (b_k - A_k y)`` (how deep y is inside); a pair counts only
        in regions whose box contains x; the result is the largest over regions and polytopes, and
        ``-inf`` if x is in no box.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        best = -np.inf
        for region in self.regions:
            if not region.box.contains(x):
                continue
            for hs in region.unsafe:
                depth = float(np.min(hs.slack(y))) if hs.n_constraints else np.inf
                best = max(best, depth)
        return best

    def fingerprint(self) -> str:
        """A hash of the mathematical content (not the name or source), for caching verdicts."""
        h = hashlib.sha256()
        h.update(f"out={self.n_outputs};".encode())
        for region in self.regions:  # every array's shape first: no two contents hash as one byte stream
            h.update(f"R{region.box.lo.size},{len(region.unsafe)};".encode())
            h.update(np.ascontiguousarray(region.box.lo, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(region.box.hi, dtype=np.float64).tobytes())
            for hs in region.unsafe:
                h.update(f"H{hs.A.shape[0]}x{hs.A.shape[1]};".encode())
                h.update(np.ascontiguousarray(hs.A, dtype=np.float64).tobytes())
                h.update(np.ascontiguousarray(hs.b, dtype=np.float64).tobytes())
        return h.hexdigest()

    def same_as(self, other: Property) -> bool:
        """Structural equality of the mathematical content (order-sensitive)."""
        if self.n_outputs != other.n_outputs or len(self.regions) != len(other.regions):
            return False
        for r1, r2 in zip(self.regions, other.regions):
            if not r1.box.same_as(r2.box) or len(r1.unsafe) != len(r2.unsafe):
                return False
            if not all(h1.same_as(h2) for h1, h2 in zip(r1.unsafe, r2.unsafe)):
                return False
        return True


def uncountable(prop: Property) -> str | None:
    """Why ``prop``'s violating share of the precondition volume is not the regions' shares added up
    (``region_weights``): regions that overlap (a point would count twice, and be safe for one region's
    polytopes while another's violate) or that span different inputs (a line next to a square has no
    share of its volume); None when it is."""
    free = [tuple(np.flatnonzero(r.box.hi > r.box.lo)) for r in prop.regions]
    if len(set(free)) > 1:
        return "its input regions span different inputs"
    for i, a in enumerate(prop.regions):
        for b in prop.regions[i + 1 :]:
            if np.all(np.minimum(a.box.hi, b.box.hi) > np.maximum(a.box.lo, b.box.lo)):
                return "its input regions overlap"
    return None


def region_weights(prop: Property) -> list[float]:
    """Each region's share of the precondition volume (over its non-degenerate inputs), from log-volumes
    (a product of hundreds of widths would underflow)."""
    logs = []
    for r in prop.regions:
        w = r.box.hi - r.box.lo
        logs.append(float(np.sum(np.log(w[w > 0]))))
    top = max(logs)
    rel = [float(np.exp(v - top)) for v in logs]
    total = sum(rel)
    return [v / total for v in rel]
