"""Run (model, property) verification tasks: inline, in local worker processes, or on a Ray cluster.

Workers only compute: each task returns the verdict JSON (``Verdict.to_json()``) or an error object, and
the driver, which alone writes the results store, receives the answers one at a time as they finish.
A model that cannot be loaded gives an ``error`` answer for its tasks; the other tasks go on.

Local workers use the ``spawn`` start method (fork after torch/onnxruntime initialisation can deadlock)
and one BLAS/OpenMP/torch thread each, so ``--workers 2`` on two cores does not oversubscribe them.
Ray tasks carry the model's bytes (one ``ray.put`` per model), so cluster nodes need no shared file system.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from colonverify.cluster import THREAD_VARS, completed, ray_session, stop_process_pool
from colonverify.spec.property import Property
from colonverify.verify.common import VerifyOptions

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Task:
    """One (model, property) pair to verify; ``key`` identifies it for the driver."""

    key: Any
    model_path: str
    model_sha256: str
    prop: Property
    options: VerifyOptions


def error_json(method: str, message: str) -> dict[str, Any]:
    """The verdict-shaped object of a task that could not run (status ``error``)."""
    return {
        "status": "error",
        "counterexample": None,
        "method": method,
        "time_s": 0.0,
        "margin": None,
        "reason": message,
        "violation_rate": None,
        "stats": {},
    }


_MODELS: dict[str, Any] = {}  # per worker process: model sha256 -> LoadedModel (or the load error)


def _loaded(path: str, sha: str) -> Any:
    from colonverify.errors import ColonverifyError
    from colonverify.loaders import load_model

    if sha not in _MODELS:
        if len(_MODELS) > 64:
            _MODELS.clear()
        try:
            _MODELS[sha] = load_model(path)
        except ColonverifyError as exc:
            _MODELS[sha] = str(exc)
        except Exception as exc:  # a corrupt file must fail its own tasks, not the pool
            _MODELS[sha] = f"{path}: cannot load model ({type(exc).__name__}: {exc})"
    return _MODELS[sha]


def verify_task(model_path: str, model_sha256: str, prop: Property, options: VerifyOptions) -> dict[str, Any]:
    """Verify one pair in this process; never raises for a bad model or a failing engine."""
    from colonverify.errors import ColonverifyError
    from colonverify.verify import verify

    model = _loaded(model_path, model_sha256)
    if isinstance(model, str):
        return error_json(options.method, model)
    try:
        return verify(model, prop, options).to_json()
    except ColonverifyError as exc:
        return error_json(options.method, str(exc))
    except Exception as exc:
        return error_json(options.method, f"engine failed: {type(exc).__name__}: {exc}")


def _single_thread() -> None:
    for var in THREAD_VARS:
        os.environ[var] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _exit_with_parent(parent: int) -> None:
    import time

    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)  # the driver was killed (kill -9): do not linger as an orphan


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C and terminates workers
    _single_thread()
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


OnResult = Callable[[Task, dict[str, Any]], None]


def run_tasks(
    tasks: list[Task],
    on_result: OnResult,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
) -> None:
    """Verify every task, calling ``on_result(task, verdict_json)`` in this process as each one finishes.

    The local executor uses ``workers`` processes, even for one: HiGHS takes over SIGINT while it solves, so
    a MILP running in this process would swallow Ctrl-C. ``workers=0`` runs inline (library use and
    tests without a MILP). A KeyboardInterrupt (Ctrl-C, or SIGTERM, which is turned into one) stops the
    workers at once and propagates; answers already passed to ``on_result`` are kept by the caller.
    """
    if not tasks:
        return
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if main else None
    try:
        if executor == "ray":
            _run_ray(tasks, on_result, workers, address)
        elif workers <= 0:
            for task in tasks:
                on_result(task, verify_task(task.model_path, task.model_sha256, task.prop, task.options))
        else:
            _run_processes(tasks, on_result, workers)
    finally:
        if main:
            signal.signal(signal.SIGTERM, old_term)


def _run_processes(tasks: list[Task], on_result: OnResult, workers: int) -> None:
    ctx = mp.get_context("spawn")
    saved = {var: os.environ.get(var) for var in THREAD_VARS}
    for var in THREAD_VARS:  # inherited by the children before they import numpy / onnxruntime
        os.environ[var] = "1"
    ex = cf.ProcessPoolExecutor(max(1, min(workers, len(tasks))), mp_context=ctx, initializer=_init_worker)
    try:
        futures = {ex.submit(verify_task, t.model_path, t.model_sha256, t.prop, t.options): t for t in tasks}
        for fut in cf.as_completed(futures):
            task = futures[fut]
            try:
                answer = fut.result()
            except Exception as exc:  # a worker died (out of memory, segfault in a solver)
                answer = error_json(task.options.method, f"worker failed: {type(exc).__name__}: {exc}")
            on_result(task, answer)
    except BaseException:
        stop_process_pool(ex)
        raise
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    ex.shutdown(wait=True)


# ---------------------------------------------------------------- Ray


def _ray_verify(suffix: str, data: bytes, model_sha256: str, prop: Property, options: VerifyOptions) -> dict:
    _single_thread()
    if model_sha256 not in _MODELS:
        folder = Path(tempfile.gettempdir()) / "colonverify-ray"
        folder.mkdir(exist_ok=True)
        path = folder / f"{model_sha256}{suffix}"
        if not path.exists():
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            tmp.write_bytes(data)
            tmp.replace(path)
        _loaded(str(path), model_sha256)
    return verify_task("", model_sha256, prop, options)


def _run_ray(tasks: list[Task], on_result: OnResult, workers: int, address: str | None) -> None:
    with ray_session(workers, address) as ray:
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_verify)
        blobs: dict[str, Any] = {}
        pending: dict[Any, Task] = {}
        for t in tasks:
            if t.model_sha256 not in blobs:
                try:
                    blobs[t.model_sha256] = ray.put(Path(t.model_path).read_bytes())
                except OSError as exc:
                    blobs[t.model_sha256] = f"{t.model_path}: cannot read model file ({exc})"
            blob = blobs[t.model_sha256]
            if isinstance(blob, str):
                on_result(t, error_json(t.options.method, blob))
                continue
            ref = remote.remote(Path(t.model_path).suffix.lower(), blob, t.model_sha256, t.prop, t.options)
            pending[ref] = t
        for task, ref in completed(ray, pending):
            try:
                answer = ray.get(ref)
            except Exception as exc:
                answer = error_json(task.options.method, f"ray task failed: {type(exc).__name__}: {exc}")
            on_result(task, answer)
