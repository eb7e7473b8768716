"""How many threads the numerical libraries under colonverify may start.

The engines multiply small matrices (a 16-64-64-5 policy, a few hundred boxes at a time), where BLAS
threads only add synchronisation (``benchmarks/blas_threads.py`` measures it; measurements:
benchmarks/README.md). So every colonverify process runs numpy's BLAS
on one thread unless the user set the variable; worker processes also pin OpenMP, numba and torch to
one thread each, since they already run one per core. The variables are read when numpy loads its BLAS,
so the command line applies them before anything imports numpy.
"""

from __future__ import annotations

import os

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""numpy's BLAS (OpenBLAS wheels, or MKL): one thread per colonverify process unless the user says."""

THREAD_VARS = ("OMP_NUM_THREADS", *BLAS_VARS, "NUMBA_NUM_THREADS")
"""Thread-count variables set to 1 in worker processes (one worker per core)."""


def one_blas_thread_by_default() -> dict[str, str]:
    """Set each of ``BLAS_VARS`` to 1 where the environment leaves it unset; returns what was set.

    Effective only before numpy is imported (the command line calls it first thing).
    """
    applied = {}
    for var in BLAS_VARS:
        if not os.environ.get(var):
            os.environ[var] = applied[var] = "1"
    return applied
