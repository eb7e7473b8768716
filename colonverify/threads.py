"""How many threads the numerical libraries under colonverify may start.

The engines multiply small matrices, where BLAS threads only add synchronisation (measurements:
benchmarks/README.md), so every process runs numpy's BLAS on one thread unless the user set the variable,
and worker processes pin OpenMP, numba and torch to one thread too. Set before numpy is imported.
"""

from __future__ import annotations

import os

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""numpy's BLAS (OpenBLAS wheels, or MKL): one thread per colonverify process unless the user says."""

THREAD_VARS = ("OMP_NUM_THREADS", *BLAS_VARS, "NUMBA_NUM_THREADS")
"""Thread-count variables set to 1 in worker processes (one worker per core)."""


def one_blas_thread_by_default() -> dict[str, str]:
    """Set each of ``BLAS_VARS`` to 1 where the environment leaves it unset (effective before numpy is
    imported); returns what was set."""
    applied = {}
    for var in BLAS_VARS:
        if not os.environ.get(var):
            os.environ[var] = applied[var] = "1"
    return applied
