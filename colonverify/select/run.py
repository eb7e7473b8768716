"""Run (model, property) verification tasks: inline, in local worker processes, or on a Ray cluster.

Workers only compute: each task returns the verdict JSON (``Verdict.to_json()``) or an error object,
with the SHA-256 of the bytes that were actually verified, and the driver, which alone writes the results
store, receives the answers one at a time as they finish. A worker reads the model file once and parses,
verifies and replays those bytes, so the hash it returns is the hash of what the verdict is about, even if
the file changed on disk after the driver hashed it (the driver then refuses the answer).
A model that cannot be loaded gives an ``error`` answer for its tasks; the other tasks go on.

Local workers use the ``spawn`` start method (fork after torch/onnxruntime initialisation can deadlock)
and one BLAS/OpenMP/torch thread each, so ``--workers 2`` on two cores does not oversubscribe them.
Ray tasks carry the model's bytes (one ``ray.put`` per model), so cluster nodes need no shared file system;
the node hashes the bytes it received.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from colonverify.cluster import (
    THREAD_VARS,
    completed,
    die_with_parent,
    quiet_worker,
    ray_session,
    stop_process_pool,
)
from colonverify.errors import ColonverifyError
from colonverify.loaders import read_model_bytes
from colonverify.spec.property import Property
from colonverify.verify.common import VerifyOptions
from colonverify.verify.verdict import Status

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
    """The verdict-shaped object of a task that could not run (status ``error``: ``Status.ERROR``)."""
    return {
        "status": Status.ERROR.value,
        "counterexample": None,
        "method": method,
        "time_s": 0.0,
        "margin": None,
        "reason": message,
        "violation_rate": None,
        "stats": {},
    }


@dataclass(frozen=True)
class Answer:
    """What a worker returns for one task."""

    verdict: dict[str, Any]
    """``Verdict.to_json()``, or ``error_json(...)``."""
    model_sha256: str | None
    """SHA-256 of the bytes that were loaded and verified; None when the file could not be read."""


_MODELS: dict[str, Any] = {}
"""Per worker process: SHA-256 of the bytes a model was loaded from -> LoadedModel (or the load error)."""


def _load_bytes(path: str, data: bytes) -> tuple[Any, str]:
    """The cached model of ``data`` (loading it on a miss) and the SHA-256 of ``data``."""
    from colonverify.loaders import load_model

    digest = hashlib.sha256(data).hexdigest()
    if digest not in _MODELS:
        if len(_MODELS) > 64:
            _MODELS.clear()
        try:
            model = load_model(path, data=data)
            assert model.sha256() == digest, "the loader verified other bytes than it was given"
            _MODELS[digest] = model
        except ColonverifyError as exc:
            _MODELS[digest] = str(exc)
        except Exception as exc:  # a corrupt file must fail its own tasks, not the pool
            _MODELS[digest] = f"{path}: cannot load model ({type(exc).__name__}: {exc})"
    return _MODELS[digest], digest


def _loaded(path: str, sha: str) -> tuple[Any, str | None]:
    """The model the driver hashed as ``sha``, from the cache, else from the file as it is now.

    The cache is keyed by the hash of the bytes each model was built from, so a hit on ``sha`` is a model
    of exactly those bytes. On a miss the file is read once and its own hash returned with the model: if
    the file changed since the driver hashed it, that hash differs from ``sha`` and the driver sees it.
    """
    if sha in _MODELS:
        return _MODELS[sha], sha
    try:
        data = read_model_bytes(path)
    except ColonverifyError as exc:
        return str(exc), None
    return _load_bytes(path, data)


def _verify_loaded(model: Any, sha: str | None, prop: Property, options: VerifyOptions) -> Answer:
    from colonverify.verify import verify

    if isinstance(model, str):
        return Answer(error_json(options.method, model), sha)
    try:
        return Answer(verify(model, prop, options).to_json(), sha)
    except ColonverifyError as exc:
        return Answer(error_json(options.method, str(exc)), sha)
    except Exception as exc:
        return Answer(error_json(options.method, f"engine failed: {type(exc).__name__}: {exc}"), sha)


def verify_task(model_path: str, model_sha256: str, prop: Property, options: VerifyOptions) -> Answer:
    """Verify one pair in this process; never raises for a bad model or a failing engine.

    ``model_sha256`` is the driver's hash of the file; the answer carries the hash of the bytes verified.
    """
    model, sha = _loaded(model_path, model_sha256)
    return _verify_loaded(model, sha, prop, options)


def _single_thread() -> None:
    for var in THREAD_VARS:
        os.environ[var] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _init_worker(parent: int) -> None:
    die_with_parent(parent)  # first: a driver killed during our start-up must not leave us behind
    quiet_worker()
    _single_thread()


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


OnResult = Callable[[Task, Answer], None]


def run_tasks(
    tasks: list[Task],
    on_result: OnResult,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
) -> None:
    """Verify every task, calling ``on_result(task, answer)`` in this process as each one finishes.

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
    ex = cf.ProcessPoolExecutor(
        max(1, min(workers, len(tasks))),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(os.getpid(),),  # the driver's pid, read here: the child may start after our death
    )
    try:
        futures = {ex.submit(verify_task, t.model_path, t.model_sha256, t.prop, t.options): t for t in tasks}
        for fut in cf.as_completed(futures):
            task = futures[fut]
            try:
                answer = fut.result()
            except Exception as exc:  # a worker died (out of memory, segfault in a solver)
                failed = f"worker failed: {type(exc).__name__}: {exc}"
                answer = Answer(error_json(task.options.method, failed), None)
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


def _ray_verify(name: str, data: bytes, prop: Property, options: VerifyOptions) -> Answer:
    """Verify one pair on a Ray node from the model's shipped bytes (``name``: format and messages only)."""
    _single_thread()
    model, sha = _load_bytes(name, data)
    return _verify_loaded(model, sha, prop, options)


def _run_ray(tasks: list[Task], on_result: OnResult, workers: int, address: str | None) -> None:
    with ray_session(workers, address) as ray:
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_verify)
        blobs: dict[str, Any] = {}
        pending: dict[Any, Task] = {}
        for t in tasks:
            if t.model_sha256 not in blobs:  # the file is read once; the worker hashes what it was sent
                try:
                    blobs[t.model_sha256] = ray.put(read_model_bytes(t.model_path))
                except ColonverifyError as exc:
                    blobs[t.model_sha256] = str(exc)
            blob = blobs[t.model_sha256]
            if isinstance(blob, str):
                on_result(t, Answer(error_json(t.options.method, blob), None))
                continue
            pending[remote.remote(t.model_path, blob, t.prop, t.options)] = t
        for task, ref in completed(ray, pending):
            try:
                answer = ray.get(ref)
            except Exception as exc:
                answer = Answer(
                    error_json(task.options.method, f"ray task failed: {type(exc).__name__}: {exc}"), None
                )
            on_result(task, answer)
