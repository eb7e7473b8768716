"""Pools: one policy per seed, trained in parallel processes, resumable, with Rich progress on stderr.

For each seed the pool directory gets ``NAME.onnx`` (written whole or not at all, ``colonverify.atomic``)
and then, last, ``NAME.json`` (the sidecar, also written atomically). A seed is finished when both
exist; re-running the same command skips finished seeds, so an interrupted pool resumes where it stopped.
``NAME = {algo}_{colon}_s{seed:03d}``.

Processes use the ``spawn`` context (torch + fork can deadlock) and one torch thread each.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from colonverify.cluster import die_with_parent, quiet_worker, stop_process_pool
from colonverify.errors import UsageError
from colonverify.train.config import TrainConfig

MAX_SEEDS = 100_000
"""Most seeds one ``train`` command accepts (the paper's largest pool had 5000 policies)."""


def parse_seeds(spec: str) -> list[int]:
    """``"0-31"``, ``"0,3,5"``, ``"7"`` or a mix (``"0-3,10"``) -> sorted unique seeds.

    Raises:
        UsageError: malformed spec, negative seed or an empty / reversed range.
    """
    seeds: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo_s, hi_s = part.split("-", 1)
                lo, hi = int(lo_s), int(hi_s)
                if hi < lo:
                    raise ValueError
                if hi - lo >= MAX_SEEDS:
                    raise UsageError(f"--seeds: {part!r} names more than {MAX_SEEDS} seeds")
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise UsageError(
                f"--seeds: cannot read {part!r} in {spec!r} (use e.g. 0-31, 0,3,5 or 7)"
            ) from None
        if len(seeds) > MAX_SEEDS:
            raise UsageError(f"--seeds: {spec!r} names more than {MAX_SEEDS} seeds")
    if any(s < 0 for s in seeds) or not seeds:
        raise UsageError(f"--seeds: seeds must be non-negative integers, got {spec!r}")
    return sorted(seeds)


def pool_name(algo: str, colon: str, seed: int) -> str:
    """File stem of one policy: ``{algo}_{colon}_s{seed:03d}`` (``:`` of ``random:N`` becomes ``-``)."""
    return f"{algo}_{colon.replace(':', '-')}_s{seed:03d}"


def is_finished(out: Path, name: str) -> bool:
    """The policy's ONNX and its sidecar (written last) both exist."""
    return (out / f"{name}.json").is_file() and (out / f"{name}.onnx").is_file()


def train_one(
    config: TrainConfig, out: str | Path, progress: Callable[[int, int], None] | None = None
) -> dict:
    """Train, export ``NAME.onnx``, evaluate it greedily, write ``NAME.json``; return the sidecar dict."""
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy
    from colonverify.train.export import export_onnx, package_version, write_json_atomic
    from colonverify.train.ppo import finite_or_none, train

    out = Path(out)
    name = pool_name(config.algo, config.colon, config.seed)
    result = train(config, progress)
    net = export_onnx(result.agent.actor, out / f"{name}.onnx")
    certification = None
    if config.certify is not None:  # the exact check of the exported file, then bounded repair rounds
        from colonverify.train.certify import certify_exported

        certification = certify_exported(result, config, out / f"{name}.onnx")
        net = certification.pop("network")
    ev = evaluate_policy(
        NetworkPolicy(net),
        config.colon,
        episodes=config.eval_episodes,
        seed=config.eval_seed,
        properties=config.property_list(),
    )
    curve = result.curve
    doc = {
        "name": name,
        "algo": config.algo,
        "seed": config.seed,
        "colon": config.colon,
        "config": config.to_dict(),
        "version": package_version(),
        "env_steps": result.env_steps,
        "wall_time_s": round(result.wall_time_s, 3),
        "env_time_s": round(result.env_time_s, 3),
        "eval_episodes": config.eval_episodes,
        "success_rate": ev["success_rate"],
        "mean_contacts": ev["mean_contacts"],
        "mean_cost": ev["mean_cost"],
        "normalized_distance": ev["normalized_distance"],
        "mean_path_ratio": ev["mean_path_ratio"],
        "mean_steps": ev["mean_steps"],
        "runtime": ev["runtime"],
        "curve": {
            "update": curve["update"],
            "env_steps": curve["env_steps"],
            "return": [finite_or_none(x) for x in curve["return"]],
            "cost": [finite_or_none(x) for x in curve["cost"]],
            "success": [finite_or_none(x) for x in curve["success"]],
            "lambda": curve["lambda"],
            "eval_success": curve["eval_success"],
            "property_violation": [finite_or_none(x) for x in curve.get("property_violation", [])],
        },
    }
    if certification is not None:
        doc.update(certification)
    write_json_atomic(out / f"{name}.json", doc)
    return doc


# ---------------------------------------------------------------- worker processes

_QUEUE: Any = None


def _init_worker(q: Any, parent: int) -> None:
    global _QUEUE
    die_with_parent(parent)  # first: a parent killed during our start-up must not leave us behind
    quiet_worker()  # the parent handles Ctrl-C and terminates us
    _QUEUE = q


def _worker(config: TrainConfig, out: str) -> dict:
    seed = config.seed
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.monotonic()
        if done == total or now - last[0] > 0.2:
            last[0] = now
            _QUEUE.put((seed, done, total))

    return train_one(config, out, progress)


@dataclass
class SeedOutcome:
    """One seed of a pool run."""

    seed: int
    """The seed."""
    name: str
    """File stem."""
    status: str
    """``trained``, ``skipped`` (already finished) or ``failed``."""
    sidecar: dict | None = None
    """The sidecar (for trained / skipped seeds)."""
    error: str | None = None
    """The failure message."""


def run_pool(
    base: TrainConfig,
    seeds: list[int],
    out: Path,
    workers: int | None = None,
    show_progress: bool = True,
    warn: Callable[[str], None] | None = None,
    executor: str = "local",
    address: str | None = None,
) -> list[SeedOutcome]:
    """Train one policy per seed into ``out`` (skipping finished ones) with ``workers`` processes.

    ``workers=1`` trains in this process (no spawn start-up). Ctrl-C terminates the workers; finished seeds
    stay, half-written files only ever exist as ``*.tmp``. ``executor="ray"`` trains each seed as a Ray task
    (on the cluster at ``address``, else a local Ray with ``workers`` CPUs); the task returns the model bytes
    and the sidecar, and this process writes them, so cluster nodes need no shared file system.
    """
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, expected a directory")
    out.mkdir(parents=True, exist_ok=True)
    outcomes: dict[int, SeedOutcome] = {}
    todo: list[TrainConfig] = []
    for seed in seeds:
        cfg = replace(base, seed=seed)
        name = pool_name(cfg.algo, cfg.colon, seed)
        side = None
        if is_finished(out, name):
            try:
                side = json.loads((out / f"{name}.json").read_text())
            except (OSError, ValueError):  # a damaged sidecar: the seed is not finished, train it again
                if warn is not None:
                    warn(f"{name}.json is unreadable; training {name} again")
            if not isinstance(side, dict):
                side = None
        if side is not None:
            if warn is not None and side.get("config") != json.loads(json.dumps(cfg.to_dict())):
                warn(f"{name} exists with a different config; kept as is (use another --out to retrain)")
            outcomes[seed] = SeedOutcome(seed, name, "skipped", side)
        else:
            todo.append(cfg)
    if todo:
        n_workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
        with _Bar(todo, base, show_progress) as bar:
            if executor == "ray":
                outcomes.update(_run_ray(todo, out, n_workers, address, bar))
            elif n_workers == 1:
                for cfg in todo:
                    outcomes[cfg.seed] = _run_inline(cfg, out, bar)
            else:
                outcomes.update(_run_processes(todo, out, n_workers, bar))
    return [outcomes[s] for s in seeds]


def _run_inline(cfg: TrainConfig, out: Path, bar: _Bar) -> SeedOutcome:
    name = pool_name(cfg.algo, cfg.colon, cfg.seed)
    try:
        doc = train_one(cfg, out, lambda d, t: bar.update(cfg.seed, d, t))
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # one bad seed must not lose the others
        return SeedOutcome(cfg.seed, name, "failed", error=f"{type(exc).__name__}: {exc}")
    bar.finish(cfg.seed)
    return SeedOutcome(cfg.seed, name, "trained", doc)


def _run_processes(todo: list[TrainConfig], out: Path, n_workers: int, bar: _Bar) -> dict[int, SeedOutcome]:
    ctx = mp.get_context("spawn")
    # One BLAS/OpenMP thread per worker, set before the children import numpy/torch: with the default
    # (one thread per core) two workers on two cores fight over the cores and run no faster than one.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    q = ctx.Queue()
    results: dict[int, SeedOutcome] = {}
    # the parent's pid is read here, not in the child: a child may start after a `kill -9` of this process
    initargs = (q, os.getpid())
    ex = cf.ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker, initargs=initargs)
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if main else None  # `kill` acts as Ctrl-C
    try:
        futures = {ex.submit(_worker, cfg, str(out)): cfg for cfg in todo}
        pending = set(futures)
        while pending:
            done, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
            _drain(q, bar)
            for fut in done:
                cfg = futures[fut]
                name = pool_name(cfg.algo, cfg.colon, cfg.seed)
                try:
                    results[cfg.seed] = SeedOutcome(cfg.seed, name, "trained", fut.result())
                except Exception as exc:
                    msg = f"{type(exc).__name__}: {exc}"
                    results[cfg.seed] = SeedOutcome(cfg.seed, name, "failed", error=msg)
                bar.finish(cfg.seed)
    except BaseException:
        # Ctrl-C (or any failure of the parent): stop at once; finished seeds are already on disk.
        stop_process_pool(ex)
        raise
    finally:
        if main:
            signal.signal(signal.SIGTERM, old_term)
    ex.shutdown(wait=True)
    return results


def _ray_train(config: TrainConfig) -> tuple[bytes, dict]:
    import shutil
    import tempfile

    import torch

    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="colonverify-train-"))
    try:
        doc = train_one(config, tmp)
        return (tmp / f"{doc['name']}.onnx").read_bytes(), doc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run_ray(todo: list[TrainConfig], out: Path, n_workers: int, address: str | None, bar: _Bar) -> dict:
    from colonverify.atomic import write_atomic
    from colonverify.cluster import completed, ray_session
    from colonverify.train.export import write_json_atomic

    results: dict[int, SeedOutcome] = {}
    with ray_session(n_workers, address) as ray:
        remote = ray.remote(num_cpus=1)(_ray_train)
        pending = {remote.remote(cfg): cfg for cfg in todo}
        for cfg, ref in completed(ray, pending):
            name = pool_name(cfg.algo, cfg.colon, cfg.seed)
            try:
                data, doc = ray.get(ref)
                write_atomic(out / f"{name}.onnx", data)
                write_json_atomic(out / f"{name}.json", doc)  # last: marks the seed finished
                results[cfg.seed] = SeedOutcome(cfg.seed, name, "trained", doc)
            except Exception as exc:
                msg = f"{type(exc).__name__}: {exc}"
                results[cfg.seed] = SeedOutcome(cfg.seed, name, "failed", error=msg)
            bar.finish(cfg.seed)
    return results


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _drain(q: Any, bar: _Bar) -> None:
    while True:
        try:
            seed, done, total = q.get_nowait()
        except queue_mod.Empty:
            return
        bar.update(seed, done, total)


class _Bar:
    """Overall and per-seed Rich progress bars on stderr (a no-op when disabled)."""

    def __init__(self, todo: list[TrainConfig], base: TrainConfig, enabled: bool) -> None:
        self.enabled = enabled
        self.total_per_seed = _steps_per_run(base)
        self.done: dict[int, int] = {}
        self.tasks: dict[int, Any] = {}
        self.n = len(todo)
        self.progress: Any = None
        self.overall: Any = None
        self.label = f"{base.algo} on {base.colon}"

    def __enter__(self) -> _Bar:
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.percentage:>5.1f}%"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self.progress.start()
            self.overall = self.progress.add_task(
                f"{self.label}: {self.n} policies", total=self.n * self.total_per_seed
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self.progress is not None:
            self.progress.stop()

    def update(self, seed: int, done: int, total: int) -> None:
        """Seed ``seed`` has ``done`` of ``total`` env steps."""
        if self.progress is None:
            return
        if seed not in self.tasks:
            self.tasks[seed] = self.progress.add_task(f"  seed {seed}", total=total)
        self.progress.update(self.tasks[seed], completed=done)
        delta = done - self.done.get(seed, 0)
        self.done[seed] = done
        self.progress.advance(self.overall, delta)

    def finish(self, seed: int) -> None:
        """Seed ``seed`` is done: drop its bar, count it as complete overall."""
        if self.progress is None:
            return
        self.update(seed, self.total_per_seed, self.total_per_seed)
        self.progress.remove_task(self.tasks.pop(seed))


def _steps_per_run(cfg: TrainConfig) -> int:
    num_steps = min(cfg.ppo.num_steps, max(1, cfg.total_timesteps // cfg.ppo.num_envs))
    batch = cfg.ppo.num_envs * num_steps
    return max(1, cfg.total_timesteps // batch) * batch
