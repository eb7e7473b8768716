"""Run (model, property) verification tasks: inline, in local worker processes, or on a Ray cluster.

Workers only compute: each task returns its detached ``Verdict`` (and, with ``count``, the violation
rate) with the SHA-256 of the bytes it verified; the driver alone writes the store. On Ray the model's
bytes travel with the task, so nodes need no shared file system.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from colonverify.errors import ColonverifyError
from colonverify.executor import Failure, Job, Shared, run_jobs
from colonverify.loaders import read_model_bytes
from colonverify.proof.certificate import Certificate
from colonverify.properties.property import Property
from colonverify.verify.common import VerifyOptions
from colonverify.verify.count import CountOptions
from colonverify.verify.verdict import Status, Verdict


@dataclass(frozen=True)
class Task:
    """One (model, property) pair to verify and/or count; ``key`` identifies it for the driver."""

    key: Any
    model_path: str
    model_sha256: str
    prop: Property
    options: VerifyOptions
    count: CountOptions | None = None
    """Also measure the violation rate (after the verdict, ``colonverify.verify.count``)."""
    known: Status | None = None
    """The stored verdict's status when only the rate is missing (the pair is counted, not verified), or
    UNSAT for a stored holds whose ``recheck`` certificate must pass the checker again on the model."""
    recheck: Certificate | None = None
    """A stored holds's certificate: accepted on the model's bytes, the holds is reused; rejected, the
    pair is verified again."""


def failed(method: str, message: str) -> Verdict:
    """The verdict of a task that could not run (status ``error``: not an answer, never stored)."""
    return Verdict(Status.ERROR, method, 0.0, reason=message)


@dataclass(frozen=True)
class Answer:
    """What a worker returns for one task."""

    verdict: Verdict | None
    """The verdict (``Verdict.detached``) or ``failed(...)``; None for a counting-only task that counted."""
    model_sha256: str | None
    """SHA-256 of the bytes that were loaded and verified; None when the file could not be read."""
    rate: dict[str, Any] | None = None
    """The measured violation rate (``ViolationRate.to_json()``) when the task asked for one."""
    certificate: Certificate | None = None
    """A holds's checked certificate (the store keeps it, to re-check the holds when it is reused)."""


_MODELS: dict[str, Any] = {}
"""Per worker process: ``format:SHA-256`` of the bytes a model was loaded from -> LoadedModel (or the load
error)."""


def _load_bytes(path: str, data: bytes) -> tuple[Any, str]:
    """The cached model of ``data`` read in ``path``'s format (loading it on a miss) and the SHA-256 of
    ``data``."""
    from colonverify.loaders import load_model

    digest = hashlib.sha256(data).hexdigest()
    key = _cache_key(path, digest)
    if key not in _MODELS:
        if len(_MODELS) > 64:
            _MODELS.clear()
        try:
            model = load_model(path, data=data)
            assert model.sha256() == digest, "the loader verified other bytes than it was given"
            _MODELS[key] = model
        except ColonverifyError as exc:
            _MODELS[key] = str(exc)
        except Exception as exc:  # a corrupt file must fail its own tasks, not the pool
            _MODELS[key] = f"{path}: cannot load model ({type(exc).__name__}: {exc})"
    return _MODELS[key], digest


def _cache_key(path: str, digest: str) -> str:
    """The worker cache's key: the bytes' hash in the format the file's name says (``loaders.model_format``:
    ONNX bytes named ``.pt`` are not the ``.onnx`` file's model)."""
    from colonverify.loaders import model_format

    return f"{model_format(path)}:{digest}"


def _loaded(path: str, sha: str) -> tuple[Any, str | None]:
    """The model the driver hashed as ``sha``, from the cache (keyed by the bytes' hash), else from the file
    as it is now, with that file's own hash (which differs from ``sha`` if the file changed)."""
    if _cache_key(path, sha) in _MODELS:
        return _MODELS[_cache_key(path, sha)], sha
    try:
        data = read_model_bytes(path)
    except ColonverifyError as exc:
        return str(exc), None
    return _load_bytes(path, data)


def _verify_loaded(
    model: Any, sha: str | None, prop: Property, options: VerifyOptions, count: CountOptions | None = None,
    known: Status | None = None, jobs: int = 1, recheck: Certificate | None = None,
) -> Answer:  # fmt: skip
    """Verify (unless the status is ``known``; a hard query on ``jobs`` processes: ``verify.parallel``),
    then measure the rate when ``count`` asks for it. A stored holds's ``recheck`` certificate is checked
    on the model first: rejected, the pair is verified as if nothing were stored."""
    from colonverify.proof import check
    from colonverify.verify.count import measure_rate
    from colonverify.verify.parallel import verify_parallel

    if isinstance(model, str):
        return Answer(failed(options.method, model), sha)
    if recheck is not None:
        if check(model.network, model.rounding, prop, recheck).accepted:
            return Answer(None, sha)  # the stored holds stands (and so does its rate: proved)
        known = None
    verdict = certificate = None
    if known is None:
        try:
            full = verify_parallel(model, prop, options, jobs)
        except ColonverifyError as exc:
            return Answer(failed(options.method, str(exc)), sha)
        except Exception as exc:
            return Answer(failed(options.method, f"engine failed: {type(exc).__name__}: {exc}"), sha)
        verdict, certificate = full.detached(), full.certificate if full.status is Status.UNSAT else None
    rate = None
    if count is not None:
        status = known if known is not None else verdict.status if verdict is not None else Status.UNKNOWN
        try:
            rate = measure_rate(model, prop, status, count).to_json()
        except Exception:  # a rate that could not be measured is absent; the verdict stands
            rate = None
    return Answer(verdict, sha, rate, certificate)


def verify_task(
    model_path: str, model_sha256: str, prop: Property, options: VerifyOptions,
    count: CountOptions | None = None, known: Status | None = None, jobs: int = 1,
    recheck: Certificate | None = None,
) -> Answer:  # fmt: skip
    """Verify (and count) one pair in this process (a hard one on ``jobs`` processes); never raises for a
    bad model or a failing engine. The answer carries the hash of the bytes verified."""
    model, sha = _loaded(model_path, model_sha256)
    return _verify_loaded(model, sha, prop, options, count, known, jobs, recheck)


def query_jobs(jobs: int, workers: int, tasks: int) -> int:
    """Processes per query, decided once per run: only the ``workers // tasks`` cores no task can use, at
    most ``jobs`` (model-level parallelism first)."""
    return max(1, min(jobs, workers // max(tasks, 1)))


def run_tasks(
    tasks: list[Task], on_result: Callable[[Task, Answer], None], workers: int = 1, executor: str = "local",
    address: str | None = None, jobs: int = 1,
) -> None:  # fmt: skip
    """Verify every task on ``colonverify.executor``, calling ``on_result(task, answer)`` here as each ends.
    ``workers`` processes even for one (HiGHS takes over SIGINT while it solves, so a MILP here would
    swallow Ctrl-C); ``workers=0`` inline. A hard query may use ``query_jobs`` processes. A worker that dies
    gives an ``error`` answer; a KeyboardInterrupt stops the workers and propagates."""
    per_task = query_jobs(jobs, workers, len(tasks)) if executor == "local" else 1

    def job(t: Task) -> Job:
        # on Ray the model's bytes travel with the task (read once per hash), so nodes need no shared disk
        data = Shared(t.model_sha256, functools.partial(read_model_bytes, t.model_path))
        args = (t.model_path, t.model_sha256, t.prop, t.options, t.count, t.known, per_task, t.recheck)
        remote = (_ray_verify, (t.model_path, data, t.prop, t.options, t.count, t.known, t.recheck))
        return Job(t, verify_task, args, remote=remote)

    def lost(j: Job, failure: Failure) -> None:
        task = j.key
        if isinstance(failure.error, ColonverifyError):  # the driver could not read the model to ship it
            message = str(failure.error)
        else:  # verify_task never raises: the worker or the Ray task itself failed
            message = f"{'ray task' if failure.backend == 'ray' else 'worker'} failed: {failure.message}"
        on_result(task, Answer(failed(task.options.method, message), None))

    def done(j: Job, answer: Answer) -> None:
        on_result(j.key, answer)

    run_jobs([job(t) for t in tasks], done, lost, workers=workers, backend=executor, address=address)


def _ray_verify(
    name: str, data: bytes, prop: Property, options: VerifyOptions, count: CountOptions | None = None,
    known: Status | None = None, recheck: Certificate | None = None,
) -> Answer:  # fmt: skip
    """Verify one pair on a Ray node from the model's shipped bytes (``name``: format and messages only)."""
    model, sha = _load_bytes(name, data)
    return _verify_loaded(model, sha, prop, options, count, known, recheck=recheck)
