"""One task executor for ``select`` and ``train``: this process, local worker processes, or a Ray cluster.

``run_jobs`` hands each job's result, or its ``Failure``, to the caller in this process as soon as the job
ends, so the caller can persist it at once and a re-run resumes. Local workers are ``spawn``ed with one
thread each (``THREAD_VARS``), ignore Ctrl-C and never outlive the driver (``colonverify.cluster``).
SIGTERM acts as Ctrl-C while jobs run. Jobs report progress with ``report``; ``Display`` draws it.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from colonverify.cluster import die_with_parent, quiet_worker, stop_process_pool
from colonverify.threads import THREAD_VARS

BACKENDS = ("local", "ray")
"""Values of ``--executor``: local (this process or worker processes) and ray."""

REPORT_EVERY_S = 0.2
"""Least seconds between two progress reports of one channel (the last, ``done == total``, always goes)."""

LOG_EVERY_S = 5.0
"""Least seconds between two plain progress lines of one channel when stderr is not a terminal."""

Metrics = Mapping[str, float | None]
"""Live numbers of a channel, label -> value (None: not measured yet), e.g. ``{"ret": -1.2, "cost": 41}``."""


@dataclass(frozen=True)
class Shared:
    """A large argument of many Ray jobs: ``load()`` runs once per ``key`` in the driver, its value is put
    into the object store once and the job gets the value. A ``load`` that raises fails each job using it."""

    key: Any
    load: Callable[[], Any]


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(*args)`` in a worker (module-level ``fn``, picklable ``args``)."""

    key: Any
    """The caller's handle on the job (not sent to the worker)."""
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    remote: tuple[Callable[..., Any], tuple[Any, ...]] | None = None
    """On Ray, ``(fn, args)`` to run instead; ``args`` may hold ``Shared`` values."""


@dataclass(frozen=True)
class Failure:
    """A job that raised, or whose worker died."""

    error: BaseException
    """The exception (``BrokenProcessPool`` for a dead worker, Ray's error for a failed Ray task)."""
    backend: str
    """Where the job ran: ``inline``, ``process`` or ``ray``."""

    @property
    def message(self) -> str:
        """``Type: message`` of the error."""
        return f"{type(self.error).__name__}: {self.error}"


OnResult = Callable[[Job, Any], None]
OnFailure = Callable[[Job, Failure], None]


def run_jobs(
    jobs: Sequence[Job], on_result: OnResult, on_failure: OnFailure, workers: int = 1, backend: str = "local",
    address: str | None = None, display: Display | None = None,
) -> None:  # fmt: skip
    """Run every job, calling ``on_result(job, value)`` or ``on_failure(job, failure)`` here as each ends.
    ``workers=0`` runs the jobs inline, ``workers=N`` in N local processes (at most one per job), and with
    ``backend="ray"`` it is the CPU count of a local Ray. Ctrl-C, SIGTERM or an exception raised by a
    callback stops the workers and propagates (KeyboardInterrupt for the first two)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (one of {', '.join(BACKENDS)})")
    if not jobs:
        return
    with sigterm_interrupts():
        if backend == "ray":
            _run_ray(jobs, on_result, on_failure, workers, address)
        elif workers <= 0:
            _run_inline(jobs, on_result, on_failure, display)
        else:
            _run_processes(jobs, on_result, on_failure, workers, display)


def raise_interrupt(signum: int, frame: Any) -> None:
    """A SIGTERM handler: ``kill`` stops the work as Ctrl-C does (finished results are kept)."""
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Inside, SIGTERM raises KeyboardInterrupt (``raise_interrupt``); a no-op outside the main thread."""
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, raise_interrupt) if main else None
    try:
        yield
    finally:
        if main:
            signal.signal(signal.SIGTERM, old_term)


_SINK: Callable[[str, int, int, Metrics | None], None] | None = None
"""Where ``report`` sends: the display (inline), the driver's queue (worker process) or nowhere."""
_LAST: dict[str, float] = {}


def report(channel: str, done: int, total: int, metrics: Metrics | None = None) -> None:
    """From inside a job (a no-op outside ``run_jobs``): ``channel`` (e.g. ``seed 3``) has done ``done`` of
    ``total`` units; ``metrics``: its live numbers. At most one report per ``REPORT_EVERY_S`` and channel."""
    sink = _SINK
    if sink is None:
        return
    now = time.monotonic()
    if done < total and now - _LAST.get(channel, -REPORT_EVERY_S) < REPORT_EVERY_S:
        return
    _LAST[channel] = now
    sink(channel, done, total, None if metrics is None else dict(metrics))


def single_thread() -> None:
    """One BLAS / OpenMP / torch thread in this process (numpy and torch read the variables at import)."""
    os.environ.update(dict.fromkeys(THREAD_VARS, "1"))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _init_worker(parent: int, reports: Any) -> None:
    global _SINK
    die_with_parent(parent)  # first: a driver killed during our start-up must not leave us behind
    quiet_worker()
    single_thread()
    _SINK = lambda *item: reports.put(item)  # noqa: E731  # (channel, done, total, metrics)


def _settle(
    job: Job, value: Callable[[], Any], backend: str, on_result: OnResult, on_failure: OnFailure
) -> None:
    """``on_result(job, value())``, or ``on_failure`` with its exception: a bad job must not lose the rest."""
    try:
        result = value()
    except Exception as exc:
        on_failure(job, Failure(exc, backend))
        return
    on_result(job, result)


def _run_inline(
    jobs: Sequence[Job], on_result: OnResult, on_failure: OnFailure, display: Display | None
) -> None:
    global _SINK
    saved = _SINK
    _SINK = display.update if display is not None else None
    _LAST.clear()
    try:
        for job in jobs:
            _settle(job, functools.partial(job.fn, *job.args), "inline", on_result, on_failure)
    finally:
        _SINK = saved


def _run_processes(
    jobs: Sequence[Job], on_result: OnResult, on_failure: OnFailure, workers: int, display: Display | None
) -> None:
    ctx = mp.get_context("spawn")
    reports = ctx.Queue()
    saved = {var: os.environ.get(var) for var in THREAD_VARS}
    os.environ.update(dict.fromkeys(THREAD_VARS, "1"))  # the children inherit it before importing numpy
    ex = cf.ProcessPoolExecutor(
        max(1, min(workers, len(jobs))),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(os.getpid(), reports),  # the driver's pid, read here: the child may start after our death
    )
    try:
        futures = {ex.submit(job.fn, *job.args): job for job in jobs}
        pending = set(futures)
        while pending:
            done, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
            _drain(reports, display)
            for fut in done:  # a raised exception: the job's, or its worker died (out of memory, a segfault)
                _settle(futures[fut], fut.result, "process", on_result, on_failure)
    except BaseException:
        stop_process_pool(ex)  # Ctrl-C, SIGTERM or a failing callback: stop at once
        raise
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    ex.shutdown(wait=True)
    _drain(reports, display)  # the workers have exited, so their queue is flushed: the last reports


def _drain(reports: Any, display: Display | None) -> None:
    while True:
        try:
            channel, done, total, metrics = reports.get_nowait()
        except queue_mod.Empty:
            return
        if display is not None:
            display.update(channel, done, total, metrics)


def _ray_call(fn: Callable[..., Any], *args: Any) -> Any:
    """A job on a Ray node: one thread, then ``fn(*args)`` (Ray resolved the ``Shared`` references)."""
    single_thread()
    return fn(*args)


def _run_ray(
    jobs: Sequence[Job], on_result: OnResult, on_failure: OnFailure, workers: int, address: str | None
) -> None:
    from colonverify.cluster import completed, ray_session

    with ray_session(max(1, workers), address) as ray:
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_call)
        shared: dict[Any, Any] = {}
        pending: dict[Any, Job] = {}
        for job in jobs:
            fn, args = job.remote if job.remote is not None else (job.fn, job.args)
            try:
                refs = tuple(_put(ray, shared, a) for a in args)
            except Exception as exc:  # a Shared value that cannot be loaded: this job fails, the rest go on
                on_failure(job, Failure(exc, "ray"))
                continue
            pending[remote.remote(fn, *refs)] = job
        for job, ref in completed(ray, pending):
            _settle(job, functools.partial(ray.get, ref), "ray", on_result, on_failure)


def _put(ray: Any, shared: dict[Any, Any], arg: Any) -> Any:
    if not isinstance(arg, Shared):
        return arg
    if arg.key not in shared:
        try:
            shared[arg.key] = ray.put(arg.load())
        except Exception as exc:
            shared[arg.key] = exc  # loaded once: every job of this key fails with the same error
    value = shared[arg.key]
    if isinstance(value, Exception):
        raise value
    return value


def format_metrics(metrics: Metrics | None) -> str:
    """``ret -1.23  cost 41.0  succ 0.92  λ 12.3``: each label and its value (``-`` for None) at a width
    that keeps three significant digits for the usual magnitudes."""
    return "  ".join(f"{label} {_short(value)}" for label, value in (metrics or {}).items())


def _short(value: float | None) -> str:
    if value is None or value != value:  # None or NaN
        return "-"
    size = abs(value)
    return f"{value:.0f}" if size >= 100 else f"{value:.1f}" if size >= 10 else f"{value:.2f}"


class Display:
    """The Rich progress display on stderr: one overall bar and a sub-bar per live channel (a context
    manager; disabled, a no-op). ``count=True`` shows ``M/N``, not a percentage. Off a terminal, a channel is
    a plain line (``NAME  40%  ret -1.23 ...``) at its first report, at most every ``log_every_s`` after,
    and at its end."""

    def __init__(
        self, description: str, total: int | None = None, enabled: bool = True, count: bool = False,
        log_every_s: float = LOG_EVERY_S,
    ) -> None:  # fmt: skip
        self.description, self.total, self.enabled = description, total, enabled
        self.count, self.log_every_s = count, log_every_s
        self.progress: Any = None
        self.overall: Any = None
        self.bars: dict[str, Any] = {}
        self.done: dict[str, int] = {}
        self.finished: set[str] = set()
        self.lines = False
        """Plain progress lines (stderr is no terminal)."""
        self.logged: dict[str, float] = {}

    def __enter__(self) -> Display:
        if self.total is not None:
            self.start(self.total)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.progress is not None:
            self.progress.stop()

    def start(self, total: int) -> None:
        """Show the overall bar with ``total`` units (nothing is shown for 0)."""
        if not self.enabled or total <= 0 or self.progress is not None:
            return
        from rich import progress as rp
        from rich.console import Console

        amount = rp.MofNCompleteColumn() if self.count else rp.TextColumn("{task.percentage:>5.1f}%")
        columns: list[rp.ProgressColumn] = [rp.TextColumn("{task.description}"), rp.BarColumn(), amount]
        columns += [rp.TimeElapsedColumn(), rp.TextColumn("ETA"), rp.TimeRemainingColumn()]
        console = Console(stderr=True)
        self.lines = not console.is_interactive
        # off a terminal (a log file) the plain lines of ``_log`` are the progress; no bar is drawn at all
        self.progress = rp.Progress(
            *columns, rp.TextColumn("{task.fields[note]}"), console=console, disable=self.lines
        )
        self.progress.start()
        self.overall = self.progress.add_task(self.description, total=total, note="")

    def advance(self, units: int = 1, note: str | None = None) -> None:
        """``units`` more are done overall; ``note`` (e.g. the model just finished) is shown after the bar."""
        if self.progress is None:
            return
        fields = {} if note is None else {"note": note}
        self.progress.update(self.overall, advance=units, **fields)

    def update(self, channel: str, done: int, total: int, metrics: Metrics | None = None) -> None:
        """Channel ``channel`` has done ``done`` of ``total`` units; ``metrics`` are shown after its bar
        (reports after ``finish`` are ignored)."""
        if self.progress is None or channel in self.finished:
            return
        note = format_metrics(metrics)
        if channel not in self.bars:
            self.bars[channel] = self.progress.add_task(f"  {channel}", total=total, note="")
        fields = {"note": note} if note else {}
        self.progress.update(self.bars[channel], completed=done, total=total, **fields)
        self.progress.advance(self.overall, done - self.done.get(channel, 0))
        self.done[channel] = done
        if self.lines:
            self._log(channel, done, total, note)

    def _log(self, channel: str, done: int, total: int, note: str) -> None:
        now = time.monotonic()
        last = self.logged.get(channel)
        if done < total and last is not None and now - last < self.log_every_s:
            return
        self.logged[channel] = now
        amount = f"{done}/{total}" if self.count else f"{100.0 * done / max(total, 1):3.0f}%"
        line = f"{channel}  {amount}  {note}".rstrip()
        self.progress.console.print(line, markup=False, highlight=False, soft_wrap=True)

    def finish(self, channel: str, credit: int) -> None:
        """Channel ``channel`` is done: drop its sub-bar; it counts ``credit`` units overall."""
        self.finished.add(channel)
        if self.progress is None:
            return
        self.progress.advance(self.overall, credit - self.done.get(channel, 0))
        self.done[channel] = credit
        bar = self.bars.pop(channel, None)
        if bar is not None:
            self.progress.remove_task(bar)
