"""Model selection over a pool: verify every model against every property, keep the safe ones.

``select_pool`` reuses the results store, verifies the rest in parallel (``select.run``) and stores each
answer as it arrives. Each file is hashed once, at discovery; an answer carries the hash of the bytes the
worker verified, so a file changed during the run never lends its verdict to the old hash.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from colonverify.loaders import file_sha256, model_format
from colonverify.paths import display_path
from colonverify.pool import PoolModel, discover
from colonverify.properties.property import Property
from colonverify.select.ranking import ModelResult, ranked_safe, selection_json, table_two
from colonverify.select.run import Answer, Task, failed, run_tasks
from colonverify.select.store import Store, StoreKey, default_store_path, engine_version, options_key
from colonverify.verify.common import VerifyOptions
from colonverify.verify.count import CountOptions, proved_holds
from colonverify.verify.pair import PairResult
from colonverify.verify.verdict import Status, Verdict


def _rate_key(key: StoreKey, count_opts: str) -> StoreKey:
    """Where a pair's violation rate is stored: the verdict's model and property, the counting options."""
    return dataclasses.replace(
        key, engine="count", engine_version=engine_version("count"), options_json=count_opts
    )


__all__ = ["ModelResult", "PoolModel", "RunStats", "Store", "default_store_path", "discover", "ranked_safe",
           "select_pool", "selection_json", "table_two"]  # fmt: skip


@dataclass
class RunStats:
    """What one selection run did (updated live, so an interrupted run can still report it)."""

    pairs: int = 0
    """(model, property) pairs in the pool."""
    reused: int = 0
    """Pairs answered from the store."""
    verified: int = 0
    """Pairs verified in this run (duplicates of a verified pair included)."""
    stored: int = 0
    """Answers written to the store in this run."""
    errors: int = 0
    """Pairs whose model could not be loaded or whose engine failed."""
    counted: int = 0
    """Pairs whose violation rate was measured in this run (``--count``)."""
    wall_s: float = 0.0
    """Seconds of the whole run."""

    def to_json(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "wall_s": round(self.wall_s, 6)}  # never 0 for a run that ran


def select_pool(
    models: list[PoolModel], properties: list[tuple[Path, Property]], options: VerifyOptions,
    store: Store | None = None, rebuild: bool = False, workers: int = 1, executor: str = "local",
    address: str | None = None, stats: RunStats | None = None, on_start: Callable[[int], None] | None = None,
    on_done: Callable[[PoolModel, Verdict], None] | None = None, count: CountOptions | None = None,
    jobs: int = 1,
) -> list[ModelResult]:  # fmt: skip
    """Verify ``models`` x ``properties`` (reusing ``store`` unless ``rebuild``); one ModelResult per model.
    ``on_start(n)`` gets the number of pairs to verify or count, ``on_done(model, verdict)`` each answer.
    A KeyboardInterrupt propagates after stopping the workers; every answer received before it is stored."""
    stats = stats if stats is not None else RunStats()
    start = time.perf_counter()
    run = _Selection(models, properties, options, None if rebuild else store, store, stats, count, on_done)
    tasks = run.plan()
    if on_start is not None:
        on_start(sum(len(run.by_content[t.key[1]]) for t in tasks))
    try:
        run_tasks(tasks, run.received, workers=workers, executor=executor, address=address, jobs=jobs)
    finally:
        stats.wall_s = time.perf_counter() - start
    return run.results()


Answered = tuple[Verdict, dict[str, Any] | None]
"""A pair's verdict and its measured violation rate (None: not measured)."""


class _Selection:
    """One ``select_pool`` run: which pairs the store answers, the tasks for the rest, and the answers as
    they arrive (each stored at once, under the hash of the bytes the worker verified)."""

    def __init__(
        self, models: list[PoolModel], properties: list[tuple[Path, Property]], options: VerifyOptions,
        reuse: Store | None, store: Store | None, stats: RunStats, count: CountOptions | None,
        on_done: Callable[[PoolModel, Verdict], None] | None,
    ) -> None:  # fmt: skip
        self.models, self.properties, self.options = models, properties, options
        self.reuse, self.store, self.stats, self.count, self.on_done = reuse, store, stats, count, on_done
        self.engine, self.version = options.method, engine_version(options.method)
        self.count_opts = None
        if count is not None:
            fields = {k: v for k, v in dataclasses.asdict(count).items() if k != "timeout"}
            self.count_opts = json.dumps(fields, sort_keys=True)
        self.stored: dict[tuple[str, str], Verdict] = {}  # stored verdicts whose rate is measured now
        self.answers: dict[tuple[int, int], Answered] = {}
        self.by_content: dict[tuple[str, str], list[tuple[int, int]]] = {}
        self.shas: list[str | None] = []

    def plan(self) -> list[Task]:
        """Hash every model once, answer what the store knows, and return the tasks for the rest."""
        tasks: list[Task] = []
        for mi, model in enumerate(self.models):
            try:
                sha = file_sha256(model.path)
            except OSError as exc:
                self.shas.append(None)
                reason = f"{model.path}: cannot read model file ({exc})"
                for pi in range(len(self.properties)):
                    self.answers[mi, pi] = failed(self.engine, reason), None
                continue
            self.shas.append(sha)
            fmt = model_format(model.path)  # the same bytes read as another format are another model
            opts = options_key({**dataclasses.asdict(self.options), "model_format": fmt})
            for pi, (_, prop) in enumerate(self.properties):
                content = (f"{fmt}:{sha}", prop.fingerprint())
                if content in self.by_content:  # the same bytes, format and property: verified once
                    self.by_content[content].append((mi, pi))
                    continue
                self.by_content[content] = [(mi, pi)]
                task = self._task(mi, pi, StoreKey(sha, content[1], self.engine, self.version, opts), content)
                if task is not None:
                    tasks.append(task)
        for first, *rest in self.by_content.values():  # duplicates of cached pairs are cached too
            if first in self.answers:
                for pair in rest:
                    self.answers[pair] = self.answers[first]
        self.stats.pairs = len(self.models) * len(self.properties)
        reused = sum(1 for v, _ in self.answers.values() if v.status is not Status.ERROR)
        self.stats.errors = len(self.answers) - reused
        self.stats.reused = reused + sum(len(self.by_content[c]) for c in self.stored)
        return tasks

    def _task(self, mi: int, pi: int, key: StoreKey, content: tuple[str, str]) -> Task | None:
        """The task of one pair, or None when the store answers it (verdict, and rate if one is asked for);
        ``content``: the pair's key in ``by_content``."""
        model, prop, count = self.models[mi], self.properties[pi][1], self.count
        cached = None if self.reuse is None else self.reuse.lookup(key, self.options.timeout)
        if cached is not None and cached.status is Status.UNSAT:  # reused once its proof passes again
            self.stored[content] = cached
            return Task((key, content), str(model.path), key.model_sha256, prop, self.options, count,
                        Status.UNSAT, recheck=cached.certificate)  # fmt: skip
        rate = None
        if (
            count is not None
            and self.count_opts is not None
            and cached is not None
            and self.reuse is not None
        ):
            rate = self.reuse.lookup_rate(_rate_key(key, self.count_opts), count.timeout)
        if cached is not None and (count is None or rate is not None):
            self.answers[mi, pi] = cached, rate
            return None
        if cached is not None:  # the verdict is known; only its rate is measured
            self.stored[content] = cached
        known = None if cached is None else cached.status
        return Task((key, content), str(model.path), key.model_sha256, prop, self.options, count, known)

    def received(self, task: Task, answer: Answer) -> None:
        """Store one worker's answer and give it to every pair with the same bytes and property."""
        key, content = task.key
        pairs = self.by_content[content]
        rate = answer.rate
        # verified in this run: no stored verdict, or a stored holds whose certificate the checker rejected
        # on the model (the worker then verified it again); else the stored verdict stands
        fresh = task.known is None or (task.recheck is not None and answer.verdict is not None)
        verdict = answer.verdict if fresh else self.stored[content]
        if task.recheck is not None and fresh:
            self.stats.reused -= len(pairs)  # counted as reused by the plan; verified instead
        rechecked = task.recheck is not None and not fresh
        if rechecked and self.count is not None and answer.model_sha256 == key.model_sha256:
            rate = proved_holds(self.count.timeout).to_json()  # a proved holds's rate, not a measured one
        if not fresh and answer.model_sha256 != key.model_sha256:
            rate = None
        if verdict is None:  # pragma: no cover - a verifying task always answers with a verdict
            verdict = failed(self.engine, "worker gave no verdict")
        sha = answer.model_sha256
        verified = None if sha is None else dataclasses.replace(key, model_sha256=sha)
        # stored under the hash of the bytes the worker verified, the driver's unless the file changed
        if self.store is not None and verified is not None:
            if rate is not None and self.count_opts is not None and not rechecked:  # a measured rate
                budget = task.count.timeout if task.count else 0.0
                self.store.put_rate(_rate_key(verified, self.count_opts), budget, rate)
            if fresh and not _error(verdict):
                mi, pi = pairs[0]
                name = self.properties[pi][1].name
                proved = dataclasses.replace(verdict, certificate=answer.certificate)
                self.stats.stored += self.store.put(
                    verified, self.options.timeout, proved, self.models[mi].rel, name
                )
        if fresh and verified is not None and verified != key:
            # the verdict is about other bytes than the ones hashed at discovery: not this run's answer
            changed = f"{task.model_path}: model file changed during the run; run select again"
            verdict, rate = failed(self.engine, changed), None
        if _error(verdict):
            rate = None
        for mi, pi in pairs:
            self.answers[mi, pi] = verdict, rate
            self.stats.verified += fresh
            self.stats.counted += rate is not None and not rechecked
            self.stats.errors += _error(verdict)
            if self.on_done is not None:
                self.on_done(self.models[mi], verdict)

    def results(self) -> list[ModelResult]:
        """One ModelResult per model, its pairs in property order."""
        named = [(prop.name, display_path(path)) for path, prop in self.properties]
        return [
            ModelResult(model, [PairResult(*n, *self.answers[mi, pi]) for pi, n in enumerate(named)], sha)
            for mi, (model, sha) in enumerate(zip(self.models, self.shas, strict=True))
        ]


def _error(verdict: Verdict) -> bool:
    return verdict.status is Status.ERROR
