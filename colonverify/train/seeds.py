"""Pools: one policy per seed, trained in groups (populations) on the shared executor, resumable.

A seed (a *member*) is finished when ``NAME.onnx`` and then, last, its sidecar ``NAME.json`` exist (both
written atomically); re-running a command skips finished members.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from colonverify.atomic import write_atomic
from colonverify.errors import UsageError
from colonverify.executor import Display, Failure, Job, report, run_jobs
from colonverify.train.config import TrainConfig, rollout_budget
from colonverify.version import __version__

MAX_SEEDS = 100_000
"""Most seeds one ``train`` command accepts (the paper's largest pool had 5000 policies)."""

MAX_SEED = 2**32 - 1
"""Largest seed (numpy's and torch's generators both take it)."""


def parse_seeds(spec: str) -> list[int]:
    """``"0-31"``, ``"0,3,5"``, ``"7"`` or a mix (``"0-3,10"``) -> sorted unique seeds.

    Raises UsageError on a malformed spec (a minus sign included) or a reversed or too large range.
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
            raise UsageError(f"cannot read {part!r} in {spec!r} (use e.g. 0-31, 0,3,5 or 7)") from None
        if len(seeds) > MAX_SEEDS:
            raise UsageError(f"{spec!r} names more than {MAX_SEEDS} seeds")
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
    """Members per group for ``n_seeds`` seeds (K, or ``population.auto_population`` on ``workers`` cores),
    at most ``n_seeds``. UsageError unless ``population`` is a positive int or ``"auto"``."""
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
    """Train one policy alone (``ppo.train``), then ``finish_member``; return the sidecar dict."""
    from colonverify.train.ppo import train

    return finish_member(train(config, progress), config, out)


PHASES = ("certifying", "evaluating")
"""First words of the channels ``finish_member`` reports on; ``done == total`` ends the member's line."""


def phase_member(channel: str) -> str | None:
    """The member a ``PHASES`` channel is about (``lppo_colon3_s003``), None for a training channel."""
    verb, _, rest = channel.partition(" ")
    if verb not in PHASES or not rest:
        return None
    return rest.split(":", 1)[0]


def finish_member(
    result: Any, config: TrainConfig, out: str | Path, progress: Progress | None = None
) -> dict:
    """Export ``NAME.onnx``, certify it (``config.certify``), evaluate it greedily and write ``NAME.json``
    last; return the sidecar. ``progress`` hears the ``PHASES`` steps."""
    from colonverify.env.baselines import NetworkPolicy, evaluate_policy
    from colonverify.train.onnx_export import export_onnx

    out = Path(out)
    name = pool_name(config.algo, config.colon, config.seed)
    steps = 1  # the evaluation, after the certify steps

    def say(channel: str, done: int) -> None:
        if progress is not None:
            progress(channel, done, steps, None)

    onnx_path = out / f"{name}.onnx"
    # a sidecar left by an earlier run (``--force``) goes first: killed between the new file and its new
    # sidecar, the member must read as unfinished, not as the old model's metrics beside the new bytes
    (out / f"{name}.json").unlink(missing_ok=True)
    net = export_onnx(result.agent.actor, onnx_path)
    certification = None
    if config.certify is not None:
        from colonverify.train.certify import certify_exported, certify_steps

        steps += certify_steps(config.certify)
        certification, net = certify_exported(
            result, config, onnx_path, lambda phase, done, _total: say(f"certifying {name}: {phase}", done)
        )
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
        "version": __version__,
        "env_steps": result.env_steps,
        "wall_time_s": round(result.wall_time_s, 3),
        "env_time_s": round(result.env_time_s, 3),
        "eval_episodes": config.eval_episodes,
        **{key: ev[key] for key in EVAL_KEYS},
        "curve": sidecar_curve(result.curve),
        **(certification or {}),
    }
    _write_sidecar(out, name, doc)
    say(f"evaluating {name}", steps)  # done: the member's line goes
    return doc


EVAL_KEYS: tuple[str, ...] = ("success_rate", "mean_contacts", "mean_cost", "normalized_distance")
EVAL_KEYS += ("mean_path_ratio", "mean_steps", "runtime")
"""The greedy evaluation's fields in a sidecar (``evaluate_policy``'s keys)."""


def _write_sidecar(out: Path, name: str, doc: dict[str, Any]) -> None:
    """``NAME.csv`` (the curve), then ``NAME.json`` atomically: the sidecar marks the member finished."""
    write_curve_csv(out / f"{name}.csv", doc.get("curve", {}))
    try:
        text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN/inf in a metric: refuse before writing anything
        raise ValueError(f"{out / name}.json: {exc}") from None
    write_atomic(out / f"{name}.json", text)


def write_curve_csv(path: Path, curve: dict[str, Any]) -> None:
    """The learning curve as ``NAME.csv``, one row per update."""
    keys = [k for k, v in curve.items() if isinstance(v, list)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(keys)
    for row in zip(*(curve[k] for k in keys)):
        writer.writerow(["" if v is None else v for v in row])
    write_atomic(path, buf.getvalue())


def sidecar_curve(curve: dict[str, Any]) -> dict[str, Any]:
    """Every key of a ``TrainResult.curve`` but ``UNSTORED_CURVE_KEYS``, JSON-safe (NaN / inf become null)."""
    from colonverify.verify.verdict import finite_or_none

    return {key: finite_or_none(values) for key, values in curve.items() if key not in UNSTORED_CURVE_KEYS}


@dataclass
class SeedOutcome:
    """One seed of a pool run."""

    seed: int
    name: str  # the file stem
    status: str  # ``trained``, ``skipped`` (already finished) or ``failed``
    sidecar: dict | None = None  # of trained / skipped seeds
    error: str | None = None  # the failure message

    @property
    def certification(self) -> dict[str, Any]:
        """``CERTIFY_FIELDS`` of the sidecar; each None without ``--certify`` (``patches`` too in an older
        sidecar, unless ``patched`` is false: then 0)."""
        side = self.sidecar or {}
        if side.get("certified") is None:
            return dict.fromkeys(CERTIFY_FIELDS)
        patches = side.get("patches")
        if patches is None and side.get("patched") is False:
            patches = 0
        return dict(zip(CERTIFY_FIELDS, (bool(side["certified"]), side.get("repair_rounds"), patches)))


CERTIFY_FIELDS = ("certified", "repair_rounds", "patches")
"""What ``train --certify`` reports per seed: every property proved, repair rounds run, local patches."""


Progress = Callable[..., None]
"""``progress(channel, done, total, metrics)`` (``executor.report``): env steps, ``live_summary``."""

LIVE_LABELS = {"return": "ret", "cost": "cost", "success": "succ", "lambda": "λ"}
"""How the progress display labels each of the learner's ``ppo.LIVE_KEYS``."""


def group_channel(configs: Sequence[TrainConfig]) -> str:
    """A group's progress channel: ``lppo_colon3_s003`` alone, ``lppo_colon3_s000..s031 (32 seeds, mean)``."""
    first, last = configs[0], configs[-1]
    name = pool_name(first.algo, first.colon, first.seed)
    if len(configs) == 1:
        return name
    return f"{name}..s{last.seed:03d} ({len(configs)} seeds, mean)"


def live_summary(members: Sequence[dict[str, float | None]], lagrangian: bool) -> dict[str, float | None]:
    """Per ``LIVE_LABELS`` key the mean over the members with a value (else None); lambda only for L-PPO."""
    summary: dict[str, float | None] = {}
    for key, label in LIVE_LABELS.items():
        if key == "lambda" and not lagrangian:
            continue
        values = [float(v) for m in members if (v := m.get(key)) is not None]
        summary[label] = sum(values) / len(values) if values else None
    return summary


def train_members(
    configs: Sequence[TrainConfig], out: str | Path, progress: Progress | None = None, device: str = "cpu"
) -> list[SeedOutcome]:
    """Train one group together (one member on the CPU: ``ppo.train``), then ``finish_member`` each; a member
    whose finish fails is ``failed`` and the others go on; a failure of the training itself raises."""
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
    """A group on a Ray node: train into a temporary folder; return the outcomes and each ONNX's bytes."""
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
    """The seeds already finished in ``out`` (``skipped``, unless ``force``) and the configs of the others;
    a damaged sidecar is trained again, a finished seed of another config kept with a warning."""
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
        if isinstance(side, dict):
            if warn is not None and not _same_config(side.get("config"), cfg):
                warn(f"{name} exists with a different config; kept as is (--force retrains it)")
            outcomes[seed] = SeedOutcome(seed, name, "skipped", side)
        else:
            todo.append(cfg)
    return outcomes, todo


def _write_members(out: Path, members: list[SeedOutcome], files: dict[str, bytes]) -> None:
    """Write the members a Ray task trained (model, curve, sidecar last); one not written is ``failed``."""
    for i, o in enumerate(members):
        if o.status != "trained":
            continue
        try:
            assert o.sidecar is not None  # train_members gives every trained member its sidecar
            write_atomic(out / f"{o.name}.onnx", files[o.name])
            _write_sidecar(out, o.name, o.sidecar)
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
    """Train one policy per seed into ``out`` (skipping finished ones unless ``force``), in groups of
    ``population`` members, one ``colonverify.executor`` job each on ``workers`` processes (1: this
    process). Ctrl-C or SIGTERM stops the workers; finished members stay. A Ray task returns the files."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} is a file, expected a directory")
    if device not in DEVICES:
        raise UsageError(f"device must be one of {', '.join(DEVICES)}, got {device!r}")
    population_size(population, 1)  # a bad value fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    outcomes, todo = _finished_and_todo(base, seeds, out, force, warn)
    if not todo:
        return [outcomes[s] for s in seeds]
    jobs = [
        Job(g, train_members, (g, str(out), report, device), remote=(_ray_train_members, (g, device)))
        for g in _groups(base, todo, population, workers)
    ]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    _, batch_size, num_updates = rollout_budget(base)
    steps = batch_size * num_updates

    def close(group: Sequence[TrainConfig]) -> None:
        bar.finish(group_channel(group), len(group) * steps)
        phases.end(pool_name(c.algo, c.colon, c.seed) for c in group)

    def received(job: Job, value: Any) -> None:
        if isinstance(value, tuple):  # from Ray: this process writes the files
            members, files = value
            _write_members(out, members, files)
        else:
            members = value
        for o in members:
            outcomes[o.seed] = o
        close(job.key)

    def failed(job: Job, failure: Failure) -> None:
        group = job.key
        where = "" if len(group) == 1 else f" (population of seeds {', '.join(str(c.seed) for c in group)})"
        for cfg in group:
            name = pool_name(cfg.algo, cfg.colon, cfg.seed)
            outcomes[cfg.seed] = SeedOutcome(cfg.seed, name, "failed", error=failure.message + where)
        close(group)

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


def _groups(
    base: TrainConfig, todo: list[TrainConfig], population: int | str, workers: int | None
) -> list[tuple[TrainConfig, ...]]:
    """The configs to train, in groups of ``population_size`` members (1 for ``auto`` with ``--certify``:
    the property loss's gradient sums are not order-stable across K, so each member stays exact)."""
    auto_certify = population == "auto" and base.certify is not None
    k = 1 if auto_certify else population_size(population, len(todo), workers)
    return [tuple(todo[i : i + k]) for i in range(0, len(todo), k)]


class _PhaseLines:
    """``run_pool``'s display: training channels go to ``bar`` (an ``executor.Display``); a member's
    ``PHASES`` are one transient line outside the overall count."""

    def __init__(self, bar: Any) -> None:
        self.bar = bar
        self.tasks: dict[str, Any] = {}
        self.ended: set[str] = set()

    def update(self, channel: str, done: int, total: int, metrics: Any = None) -> None:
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
    """Whether a sidecar's ``config`` is ``cfg``; a key it lacks counts as that field's default."""
    if not isinstance(recorded, dict):
        return False
    try:
        completed = TrainConfig.from_dict(recorded).to_dict()
        return json.loads(json.dumps(completed)) == json.loads(json.dumps(cfg.to_dict()))
    except (TypeError, ValueError):  # a sidecar from another version: not this config
        return False
