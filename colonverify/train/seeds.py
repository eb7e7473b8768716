"""Pools: one policy per seed, trained in groups (populations) on the shared executor, resumable.

For each seed the pool directory gets ``NAME.onnx`` (written whole or not at all, ``colonverify.atomic``)
and then, last, ``NAME.json`` (the sidecar, also written atomically). A seed (a *member*) is finished when
both exist and the sidecar reads as a JSON object; re-running the same command skips finished members, so
an interrupted pool resumes where it stopped. ``NAME = {algo}_{colon}_s{seed:03d}``.

The unfinished seeds are cut, in seed order, into groups of ``population`` members; each group is one job
of ``colonverify.executor`` (this process, ``--workers`` processes or Ray) and runs ``train_members``: one
member alone on the CPU is trained by ``colonverify.train.ppo.train``, a larger group (or any group on
CUDA) by the batched learner ``colonverify.train.population.train_population``. A group writes each member
as soon as that member is finished, so a group killed half-way keeps its finished members.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.train.config import TrainConfig

MAX_SEEDS = 100_000
"""Most seeds one ``train`` command accepts (the paper's largest pool had 5000 policies)."""


MAX_SEED = 2**32 - 1
"""Largest seed (numpy's and torch's generators both take it)."""


def parse_seeds(spec: str) -> list[int]:
    """``"0-31"``, ``"0,3,5"``, ``"7"`` or a mix (``"0-3,10"``) -> sorted unique seeds.

    Raises:
        UsageError: malformed spec, negative seed or an empty / reversed range (the message is about the
            spec; the command line names its option).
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
                    raise UsageError(f"{part!r} names more than {MAX_SEEDS} seeds")
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise UsageError(
                f"cannot read {part!r} in {spec!r} (use e.g. 0-31, 0,3,5 or 7)"
            ) from None
        if len(seeds) > MAX_SEEDS:
            raise UsageError(f"{spec!r} names more than {MAX_SEEDS} seeds")
    if any(s < 0 for s in seeds) or not seeds:
        raise UsageError(f"seeds must be non-negative integers, got {spec!r}")
    if max(seeds) > MAX_SEED:
        raise UsageError(f"seeds must be at most {MAX_SEED}, got {spec!r}")
    return sorted(seeds)


def pool_name(algo: str, colon: str, seed: int) -> str:
    """File stem of one policy: ``{algo}_{colon}_s{seed:03d}`` (``:`` of ``random:N`` becomes ``-``)."""
    return f"{algo}_{colon.replace(':', '-')}_s{seed:03d}"


def is_finished(out: Path, name: str) -> bool:
    """The policy's ONNX and its sidecar (written last) both exist."""
    return (out / f"{name}.json").is_file() and (out / f"{name}.onnx").is_file()


DEFAULT_POPULATION: int | str = "auto"
"""Members per group when ``--population`` is not given (an int or ``"auto"``); the CLI's default too."""

DEVICES = ("cpu", "cuda")
"""Values of ``--device``: where the learner's tensors live (the simulator always runs on the CPU)."""

UNSTORED_CURVE_KEYS = ("wall_s",)
"""``TrainResult.curve`` keys kept out of the sidecar: cumulative wall time (``wall_time_s`` has it)."""


def population_size(population: int | str, n_seeds: int, workers: int | None = None) -> int:
    """Members per group for ``n_seeds`` seeds to train: K, or what ``auto`` picks.

    ``auto`` asks ``colonverify.train.population.auto_population(n_seeds, workers)`` (``workers``: the
    processes that each run a population; default the core count); without the population learner it
    is 1. K is capped at ``n_seeds``.

    Raises:
        UsageError: ``population`` is neither a positive int nor ``"auto"``.
    """
    if population == "auto":
        try:
            from colonverify.train.population import auto_population
        except ImportError:
            k = 1
        else:
            k = int(auto_population(n_seeds, max(1, workers or os.cpu_count() or 1)))
    elif isinstance(population, int) and not isinstance(population, bool) and population >= 1:
        k = population
    else:
        raise UsageError(f"population must be a positive integer or auto, got {population!r}")
    return max(1, min(k, n_seeds))


def train_one(config: TrainConfig, out: str | Path, progress: Callable[..., None] | None = None) -> dict:
    """Train one policy alone (``ppo.train``, which calls ``progress(done, total, live_metrics)``), then
    ``finish_member``; return the sidecar dict."""
    from colonverify.train.ppo import train

    return finish_member(train(config, progress), config, out)


PHASES = ("certifying", "evaluating")
"""First words of the channels a member reports on after its training, while ``finish_member`` runs:
``certifying NAME: exact check``, ``certifying NAME: round 2/8``, ``certifying NAME: patching``,
``evaluating NAME``; ``done == total`` ends the member's line. ``run_pool``'s display shows one transient
line per member for them, outside the overall count (``phase_member``)."""


def phase_member(channel: str) -> str | None:
    """The member a ``PHASES`` channel is about (``lppo_colon3_s003``), None for a training channel."""
    verb, _, rest = channel.partition(" ")
    if verb not in PHASES or not rest:
        return None
    return rest.split(":", 1)[0]


def finish_member(
    result: Any, config: TrainConfig, out: str | Path, progress: Progress | None = None
) -> dict:
    """Export ``NAME.onnx``, certify it (``config.certify``), evaluate it greedily, write ``NAME.json``.

    ``result`` is a ``TrainResult`` (of ``ppo.train`` or one member of ``train_population``). The sidecar
    is written last and atomically: it marks the member finished. Returns the sidecar dict. ``progress``
    (a pool's ``Progress``) hears each step on the ``PHASES`` channels of this member.
    """
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy
    from colonverify.train.onnx_export import export_onnx, package_version, write_json_atomic

    out = Path(out)
    name = pool_name(config.algo, config.colon, config.seed)
    steps = 1  # the evaluation, after the certify steps

    def say(channel: str, done: int) -> None:
        if progress is not None:
            progress(channel, done, steps, None)

    net = export_onnx(result.agent.actor, out / f"{name}.onnx")
    certification = None
    if config.certify is not None:  # the exact check of the exported file, then bounded repair rounds
        from colonverify.train.certify import certify_exported, certify_steps

        steps += certify_steps(config.certify)
        certification = certify_exported(
            result,
            config,
            out / f"{name}.onnx",
            progress=lambda phase, done, total: say(f"certifying {name}: {phase}", done),
        )
        net = certification.pop("network")
    say(f"evaluating {name}", steps - 1)
    ev = evaluate_policy(
        NetworkPolicy(net),
        config.colon,
        episodes=config.eval_episodes,
        seed=config.eval_seed,
        properties=config.property_list(),
    )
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
        "curve": sidecar_curve(result.curve),
    }
    if certification is not None:
        doc.update(certification)
    write_curve_csv(out / f"{name}.csv", doc["curve"])
    write_json_atomic(out / f"{name}.json", doc)
    say(f"evaluating {name}", steps)  # done: the member's line goes
    return doc


def write_curve_csv(path: Path, curve: dict[str, Any]) -> None:
    """The learning curve as ``NAME.csv``, one row per update (what SB3's and CleanRL's users plot)."""
    import csv
    import io

    from colonverify.atomic import write_atomic

    keys = [k for k, v in curve.items() if isinstance(v, list)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(keys)
    for row in zip(*(curve[k] for k in keys)):
        writer.writerow(["" if v is None else v for v in row])
    write_atomic(path, buf.getvalue())


def sidecar_curve(curve: dict[str, Any]) -> dict[str, Any]:
    """Every key of a ``TrainResult.curve`` but ``UNSTORED_CURVE_KEYS``, JSON-safe.

    Floats go through ``finite_or_none`` (NaN / inf become null), numpy scalars become Python numbers and
    ints stay ints, so diagnostics a learner adds to its curve reach the sidecar without a change here.
    """
    return {
        key: [_json_number(x) for x in values] if isinstance(values, (list, tuple)) else _json_number(values)
        for key, values in curve.items()
        if key not in UNSTORED_CURVE_KEYS
    }


def _json_number(x: Any) -> Any:
    import numpy as np

    from colonverify.train.ppo import finite_or_none

    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return finite_or_none(float(x))
    return x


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

    @property
    def certification(self) -> dict[str, Any]:
        """``CERTIFY_FIELDS`` of the sidecar, as the certify step (``certify_exported``) wrote them; each
        None for a policy trained without ``--certify`` (or a failed seed; ``patches`` also for a sidecar
        written before it was recorded, unless ``patched`` is false: then 0)."""
        side = self.sidecar or {}
        if side.get("certified") is None:
            return dict.fromkeys(CERTIFY_FIELDS)
        patches = side.get("patches")
        if patches is None and side.get("patched") is False:
            patches = 0
        rounds = side.get("repair_rounds")
        return {"certified": bool(side["certified"]), "repair_rounds": rounds, "patches": patches}


CERTIFY_FIELDS = ("certified", "repair_rounds", "patches")
"""What ``train --certify`` reports per seed (``SeedOutcome.certification``): every property proved, the
repair rounds run and the local patches in the kept file."""


Progress = Callable[..., None]
"""``progress(channel, done, total, metrics)`` (``colonverify.executor.report`` is one): ``channel`` names the
group (``group_channel``), ``done`` / ``total`` count the env steps of all its members and ``metrics`` are
the ``live_summary`` of its members."""

LIVE_LABELS = {"return": "ret", "cost": "cost", "success": "succ", "lambda": "λ"}
"""How the progress display labels each of the learner's ``ppo.LIVE_KEYS``."""


def group_channel(configs: Sequence[TrainConfig]) -> str:
    """The progress channel of a group: ``lppo_colon3_s003`` alone, ``lppo_colon3_s000..s031 (32 seeds,
    mean)`` for a population (its live metrics are the mean over the members)."""
    first, last = configs[0], configs[-1]
    name = pool_name(first.algo, first.colon, first.seed)
    if len(configs) == 1:
        return name
    return f"{name}..s{last.seed:03d} ({len(configs)} seeds, mean)"


def live_summary(members: Sequence[dict[str, float | None]], lagrangian: bool) -> dict[str, float | None]:
    """The display's metrics of a group: per ``LIVE_LABELS`` key the mean over the members that have a
    value (None if none has yet); lambda only for L-PPO (PPO's is always 0)."""
    summary: dict[str, float | None] = {}
    for key, label in LIVE_LABELS.items():
        if key == "lambda" and not lagrangian:
            continue
        values = [float(m[key]) for m in members if m.get(key) is not None]
        summary[label] = sum(values) / len(values) if values else None
    return summary


def train_members(
    configs: Sequence[TrainConfig], out: str | Path, progress: Progress | None = None, device: str = "cpu"
) -> list[SeedOutcome]:
    """Train one group of members together, then ``finish_member`` each one; one outcome per config.

    A single member on the CPU is trained by ``ppo.train``; otherwise the group is one population
    (``train_population(configs, progress, device)``). Either way ``progress`` hears, after each update, on
    the group's one channel (``group_channel``), the env steps of all members and their ``live_summary``.
    A member whose export, certification or evaluation fails is ``failed`` and the others go on; a failure
    of the training itself raises (the whole group).
    """
    out = Path(out)
    configs = list(configs)
    channel, k = group_channel(configs), len(configs)
    lagrangian = configs[0].algo == "lppo"

    def reported(done: int, total: int, metrics: Sequence[dict[str, float | None]] | None = None) -> None:
        if progress is not None:
            progress(channel, done * k, total * k, live_summary(metrics or [], lagrangian))

    if len(configs) == 1 and device == "cpu":
        from colonverify.train.ppo import train

        results = [train(configs[0], lambda done, total, live: reported(done, total, [live]))]
    else:
        from colonverify.train.population import train_population

        results = train_population(configs, progress=reported, device=device)
        if len(results) != len(configs):
            raise RuntimeError(f"train_population returned {len(results)} results for {len(configs)} members")
    outcomes = []
    for cfg, result in zip(configs, results):
        name = pool_name(cfg.algo, cfg.colon, cfg.seed)
        try:
            outcomes.append(SeedOutcome(cfg.seed, name, "trained", finish_member(result, cfg, out, progress)))
        except Exception as exc:  # one member's export or evaluation must not lose the others
            outcomes.append(SeedOutcome(cfg.seed, name, "failed", error=f"{type(exc).__name__}: {exc}"))
    return outcomes


def _ray_train_members(configs: Sequence[TrainConfig], device: str) -> tuple[list[SeedOutcome], dict]:
    """A group on a Ray node: train into a temporary folder; return the outcomes and each ONNX's bytes.

    The driver writes the files, so cluster nodes need no shared file system.
    """
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="colonverify-train-"))
    try:
        outcomes = train_members(configs, tmp, None, device)
        files = {o.name: (tmp / f"{o.name}.onnx").read_bytes() for o in outcomes if o.status == "trained"}
        return outcomes, files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _finished_and_todo(
    base: TrainConfig, seeds: list[int], out: Path, force: bool, warn: Callable[[str], None] | None
) -> tuple[dict[int, SeedOutcome], list[TrainConfig]]:
    """The seeds already finished in ``out`` (``skipped``, unless ``force``) and the configs of the others,
    in seed order. A damaged sidecar is trained again; a finished seed of another config is kept, with a
    warning."""
    outcomes: dict[int, SeedOutcome] = {}
    todo: list[TrainConfig] = []
    for seed in seeds:
        cfg = replace(base, seed=seed)
        name = pool_name(cfg.algo, cfg.colon, seed)
        side = None
        if is_finished(out, name) and not force:
            try:
                side = json.loads((out / f"{name}.json").read_text())
            except (OSError, ValueError):  # a damaged sidecar: the seed is not finished, train it again
                if warn is not None:
                    warn(f"{name}.json is unreadable; training {name} again")
            if not isinstance(side, dict):
                side = None
        if side is not None:
            if warn is not None and not _same_config(side.get("config"), cfg):
                warn(f"{name} exists with a different config; kept as is (--force retrains it)")
            outcomes[seed] = SeedOutcome(seed, name, "skipped", side)
        else:
            todo.append(cfg)
    return outcomes, todo


def _write_members(out: Path, members: list[SeedOutcome], files: dict[str, bytes]) -> None:
    """Write the trained members a Ray task returned (model bytes, curve, sidecar last) into ``out``; a
    member that cannot be written becomes ``failed`` in ``members``, the others are kept."""
    from colonverify.atomic import write_atomic
    from colonverify.train.onnx_export import write_json_atomic

    for i, o in enumerate(members):
        if o.status != "trained":
            continue
        try:
            write_atomic(out / f"{o.name}.onnx", files[o.name])
            write_curve_csv(out / f"{o.name}.csv", o.sidecar.get("curve", {}))
            write_json_atomic(out / f"{o.name}.json", o.sidecar)  # last: marks the member finished
        except Exception as exc:  # e.g. a full disk: this member failed, the others are kept
            members[i] = SeedOutcome(o.seed, o.name, "failed", error=f"{type(exc).__name__}: {exc}")


def run_pool(
    base: TrainConfig,
    seeds: list[int],
    out: Path,
    workers: int | None = None,
    show_progress: bool = True,
    warn: Callable[[str], None] | None = None,
    executor: str = "local",
    address: str | None = None,
    population: int | str = DEFAULT_POPULATION,
    device: str = "cpu",
    force: bool = False,
) -> list[SeedOutcome]:
    """Train one policy per seed into ``out`` (skipping finished ones unless ``force``) with ``workers``
    processes.

    The unfinished seeds are trained in groups of ``population`` (an int K or ``"auto"``:
    ``population_size``) members, one group per job of ``colonverify.executor``; the learner's tensors
    live on ``device``. ``workers=1`` trains in this process (no spawn start-up). Ctrl-C or SIGTERM stops
    the workers (KeyboardInterrupt propagates); finished members stay, half-written files only ever exist
    as ``*.tmp``. ``executor="ray"`` trains each group as a Ray task (on the cluster at ``address``, else
    a local Ray with ``workers`` CPUs); the task returns the model bytes and the sidecars, and this
    process writes them, so cluster nodes need no shared file system.
    """
    from colonverify.executor import Display, Failure, Job, report, run_jobs

    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} is a file, expected a directory")
    if device not in DEVICES:
        raise UsageError(f"device must be one of {', '.join(DEVICES)}, got {device!r}")
    population_size(population, 1)  # a bad value fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    outcomes, todo = _finished_and_todo(base, seeds, out, force, warn)
    if not todo:
        return [outcomes[s] for s in seeds]
    if population == "auto" and base.certify is not None:
        k = 1  # the property loss's gradient sums are not order-stable across K: keep --certify exact
    else:
        k = population_size(population, len(todo), workers)
    groups = [tuple(todo[i : i + k]) for i in range(0, len(todo), k)]
    jobs = [
        Job(
            group,
            train_members,
            (group, str(out), report, device),
            remote=(_ray_train_members, (group, device)),
        )
        for group in groups
    ]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    steps = _steps_per_run(base)

    def received(job: Job, value: Any) -> None:
        if isinstance(value, tuple):  # from Ray: this process writes the files
            members, files = value
            _write_members(out, members, files)
        else:
            members = value
        for o in members:
            outcomes[o.seed] = o
        bar.finish(group_channel(job.key), len(job.key) * steps)
        phases.end(pool_name(c.algo, c.colon, c.seed) for c in job.key)

    def failed(job: Job, failure: Failure) -> None:
        group = job.key
        where = "" if len(group) == 1 else f" (population of seeds {', '.join(str(c.seed) for c in group)})"
        for cfg in group:
            name = pool_name(cfg.algo, cfg.colon, cfg.seed)
            outcomes[cfg.seed] = SeedOutcome(cfg.seed, name, "failed", error=failure.message + where)
        bar.finish(group_channel(group), len(group) * steps)
        phases.end(pool_name(c.algo, c.colon, c.seed) for c in group)

    label = f"{base.algo} on {base.colon}: {len(todo)} policies"
    with Display(label, total=len(todo) * steps, enabled=show_progress) as bar:
        phases = _PhaseLines(bar)
        run_jobs(
            jobs,
            received,
            failed,
            workers=0 if executor == "local" and n_workers == 1 else n_workers,
            backend=executor,
            address=address,
            display=phases,  # type: ignore[arg-type]  # a Display's update, plus the members' phases
        )
    return [outcomes[s] for s in seeds]


class _PhaseLines:
    """``run_pool``'s display: the training channels go to ``bar`` (an ``executor.Display``); the ``PHASES``
    channels of a member (``certifying lppo_colon3_s003: round 2/8``) are one transient line of their own,
    outside the overall count, removed when the member ends (``done == total``) or its job does. When
    stderr is not a terminal each phase is also one plain line."""

    def __init__(self, bar: Any) -> None:
        self.bar = bar
        self.tasks: dict[str, Any] = {}
        self.ended: set[str] = set()

    def update(self, channel: str, done: int, total: int, metrics: Any = None) -> None:
        """What ``run_jobs`` calls for every report of a job."""
        member = phase_member(channel)
        if member is None:
            self.bar.update(channel, done, total, metrics)
            return
        progress = self.bar.progress
        if progress is None or member in self.ended:
            return
        if done >= total:
            self.end([member])
            return
        task = self.tasks.get(member)
        if task is None:
            self.tasks[member] = progress.add_task(f"  {channel}", total=total, completed=done, note="")
        else:
            progress.update(task, description=f"  {channel}", completed=done, total=total)
        if self.bar.lines:
            progress.console.print(channel, markup=False, highlight=False, soft_wrap=True)

    def end(self, members: Any) -> None:
        """These members are finished (or failed): their lines go, later reports are ignored."""
        for member in members:
            self.ended.add(member)
            task = self.tasks.pop(member, None)
            if task is not None and self.bar.progress is not None:
                self.bar.progress.remove_task(task)


def _same_config(recorded: Any, cfg: TrainConfig) -> bool:
    """Whether a sidecar's ``config`` is ``cfg``; a key it lacks (a field added since, e.g. ``grid``)
    counts as that field's default."""
    if not isinstance(recorded, dict):
        return False
    try:
        completed = TrainConfig.from_dict(recorded).to_dict()
        return json.loads(json.dumps(completed)) == json.loads(json.dumps(cfg.to_dict()))
    except (TypeError, ValueError):  # a sidecar from another version: not this config
        return False


def _steps_per_run(cfg: TrainConfig) -> int:
    num_steps = min(cfg.ppo.num_steps, max(1, cfg.total_timesteps // cfg.ppo.num_envs))
    batch = cfg.ppo.num_envs * num_steps
    return max(1, cfg.total_timesteps // batch) * batch
