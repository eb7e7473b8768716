"""Process plumbing under ``colonverify.executor`` (and the engine children of ``verify/isolate.py``).

Workers that die with their driver and ignore Ctrl-C, stopping a process pool at once, and the Ray
session. Ray is an optional extra (``pip install 'colonverify[cluster]'``) and is imported only here.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from colonverify.atomic import remove_in_flight
from colonverify.errors import SolverUnavailable, UsageError
from colonverify.threads import THREAD_VARS

T = TypeVar("T")

PR_SET_PDEATHSIG = 1
"""``prctl`` option (linux/prctl.h): the signal this process gets when its parent dies."""


def die_with_parent(parent: int, poll_s: float = 0.5) -> None:
    """In a worker process: exit now if ``parent`` (the driver's pid) is gone, and never outlive it.

    ``parent`` must come from the driver: ``os.getppid()`` in a child whose driver died during its start-up
    is already the reaper's pid. On Linux the kernel kills the worker with its driver (``PR_SET_PDEATHSIG``);
    a daemon thread polling the parent pid is the fallback.
    """
    _kill_me_with_parent()
    if os.getppid() != parent:  # after prctl: a parent that died before it is caught here
        os._exit(1)
    threading.Thread(target=_watch, args=(lambda: os.getppid() == parent, poll_s), daemon=True).start()


def die_with_process(pid: int, poll_s: float = 0.5) -> None:
    """In a child whose parent is not ``pid`` (a fork server's child): never outlive process ``pid``."""
    _kill_me_with_parent()

    def alive() -> bool:
        try:
            os.kill(pid, 0)
        except OSError:
            return False
        return True

    threading.Thread(target=_watch, args=(alive, poll_s), daemon=True).start()


def _kill_me_with_parent() -> None:
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def _watch(alive: Callable[[], bool], poll_s: float) -> None:
    while alive():
        time.sleep(poll_s)
    os._exit(1)  # the driver was killed (kill -9): do not linger as an orphan


def quiet_worker() -> None:
    """In a worker process: ignore Ctrl-C (the driver stops the workers) and numpy's RuntimeWarnings (they
    would land between the driver's ``error:`` lines), and on SIGTERM delete the temporary file of a write
    in progress, then exit."""
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    warnings.filterwarnings("ignore", category=RuntimeWarning)


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    # no import here: the signal may arrive while the worker holds the import lock
    remove_in_flight()
    os._exit(128 + signum)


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
            "Ray is not installed: pip install 'colonverify[cluster]' (or pip install ray)"
        ) from None
    return ray


REACH_TIMEOUT_S = 5.0
"""How long a Ray address ``host:port`` may take to accept a TCP connection before the run is refused."""


def check_reachable(address: str, timeout: float = REACH_TIMEOUT_S) -> None:
    """UsageError unless ``host:port`` (or ``ray://host:port``) accepts a connection: Ray itself retries an
    unreachable cluster for a minute or more, logging on stderr. ``auto`` and other forms are left to Ray."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isascii() or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except (OSError, ValueError, OverflowError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc) or type(exc).__name__
        raise UsageError(f"{address}: no Ray cluster reachable there ({why})") from None


@contextlib.contextmanager
def ray_session(workers: int, address: str | None) -> Iterator[Any]:
    """Connect to ``address`` (or start a local Ray with ``workers`` CPUs); shut down what we started."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        if address is not None:
            check_reachable(address)
        env = {"env_vars": {var: "1" for var in THREAD_VARS}}
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "runtime_env": env}
        if address is None:
            kwargs["num_cpus"] = workers
        ray.init(address=address, **kwargs)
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
