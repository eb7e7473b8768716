"""Worker plumbing shared by ``select`` and ``train``: local process pools and Ray.

Only the driver writes results (the store, the pool folder); tasks return values. Ray is an optional
extra (``pip install 'colonverify[cluster]'``) and is imported only here.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, TypeVar

from colonverify.errors import SolverUnavailable

T = TypeVar("T")

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
"""Thread-count variables set to 1 in worker processes (one worker per core)."""


def stop_process_pool(ex: Any) -> None:
    """Terminate a ``ProcessPoolExecutor``'s workers at once (Ctrl-C, a failure); queued tasks are dropped."""
    for proc in list(getattr(ex, "_processes", {}).values()):
        proc.terminate()
    ex.shutdown(wait=False, cancel_futures=True)


def import_ray() -> Any:
    """``import ray`` or a SolverUnavailable naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise SolverUnavailable(
            "--executor ray needs Ray: pip install 'colonverify[cluster]' (or pip install ray)"
        ) from None
    return ray


@contextlib.contextmanager
def ray_session(workers: int, address: str | None) -> Iterator[Any]:
    """Connect to ``address`` (or start a local Ray with ``workers`` CPUs); shut down what we started."""
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        env = {"env_vars": {var: "1" for var in THREAD_VARS}}
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "runtime_env": env}
        if address is None:
            kwargs["num_cpus"] = workers
        ray.init(address=address, **kwargs)
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def completed(ray: Any, pending: dict[Any, T]) -> Iterator[tuple[T, Any]]:
    """Yield ``(item, ref)`` as tasks finish; on any exception (Ctrl-C included) cancel what is left."""
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                yield pending.pop(ref), ref
    except BaseException:
        for ref in list(pending):
            ray.cancel(ref, force=True)
        raise
