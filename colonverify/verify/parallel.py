"""One query on several cores (``check --jobs N``): partition the precondition, decide each piece, combine.

A query that the engine does not decide within a short first try in this process (``first_try_s``: one
bound call settles most queries in milliseconds, and then no worker is started) is split into pieces:
every region box of the property is bisected at the midpoint of its widest splittable input, the widest
piece first, until there are ``PIECES_PER_JOB * jobs`` pieces (``partition``). Each piece is a Property
with one region: a sub-box and the region's unsafe polytopes. The pieces run as jobs of
``colonverify.executor`` in ``jobs`` worker processes (one BLAS thread each, Ctrl-C and SIGTERM stop them
at once), each through the ordinary ``verify`` with the same engine and options, the time left of the one
query deadline, and a seed derived from the query's seed and the piece's index. A worker loads the very
bytes the caller's model was built from (checked by SHA-256), so it verifies, and replays on, the same model.

Why the combination (``combine``) is sound:

- The boxes of the pieces cover each region box exactly (a bisection at ``m`` gives ``[lo, m]`` and
  ``[m, hi]``: no gap, nothing outside), and a piece keeps its region's unsafe polytopes, so the property
  is violated iff some piece is violated.
- SAT: a piece's counterexample lies in its sub-box, hence in the original box; it is replayed again here
  on the caller's model (the original file's runtime) against the WHOLE property, and only a margin
  ``>= 0`` there makes the query SAT. The remaining pieces are then stopped.
- UNSAT only when every piece is UNSAT, each by ``verify``'s own rule (a proved margin below
  ``-(tolerance + rounding bound of that piece's box)``). The reported ``margin_upper`` is the largest of
  the pieces', and ``margin_upper + rounding_bound`` the largest of their ``margin_upper +
  rounding_bound``: proved bounds over the union on the exact and on the deployed model's margin, the
  latter below ``-tolerance``, as for one job.
- Otherwise TIMEOUT if some piece timed out (pieces still running ``DEADLINE_SLACK_S`` after the deadline
  are stopped), else UNKNOWN, with the pieces' reasons. A piece whose worker failed counts as UNKNOWN: it
  never becomes an answer.

The verdict's status depends on the seed and the time budget only, as with one job; which counterexample
a SAT query reports may depend on which piece finished first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import heapq
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np

from colonverify.errors import ColonverifyError
from colonverify.executor import Failure, Job, run_jobs
from colonverify.loaders import LoadedModel, read_model_bytes
from colonverify.network import Network
from colonverify.proof.certificate import Certificate, RegionProof
from colonverify.proof.checker import CheckReport
from colonverify.properties.property import Box, Property, Region
from colonverify.rounding import RoundingModel
from colonverify.verify.common import Deadline, VerifyOptions, replay_point
from colonverify.verify.verdict import Counterexample, Stats, Status, Verdict

PIECES_PER_JOB = 2
"""Pieces per worker: more than one, so that a worker whose pieces are easy takes over another one, but
few, since every piece repeats the engine's fixed work and its batches of boxes get smaller
(measurements: benchmarks/README.md)."""

FIRST_TRY_S = 0.5
"""Seconds of the first try in this process (at most a tenth of the timeout) before any worker starts;
0 partitions every query at once."""


DEADLINE_SLACK_S = 1.0
"""Seconds the pieces may run past the query's deadline before they are stopped (a TIMEOUT)."""


def first_try_s(timeout: float) -> float:
    """The budget of the in-process first try: ``min(FIRST_TRY_S, timeout / 10)``."""
    return min(FIRST_TRY_S, timeout / 10)


def _bisect(box: Box) -> tuple[Box, Box] | None:
    """The two halves of ``box`` across its widest input whose midpoint is strictly inside, else None."""
    mid = box.lo + (box.hi - box.lo) / 2
    width = np.where((box.lo < mid) & (mid < box.hi), box.hi - box.lo, 0.0)
    axis = int(np.argmax(width))
    if width[axis] <= 0:
        return None
    lower_hi, upper_lo = box.hi.copy(), box.lo.copy()
    lower_hi[axis] = upper_lo[axis] = mid[axis]
    return Box(box.lo, lower_hi), Box(upper_lo, box.hi)


def partition(prop: Property, pieces: int) -> list[Property]:
    """``prop`` as at least ``pieces`` one-region properties whose boxes tile its regions' boxes exactly.

    The widest piece (by its widest input) is bisected first; degenerate inputs are never split, so a box
    with none left to split stays whole (fewer pieces then). Deterministic: the same order every time.
    """
    heap: list[tuple[float, int, int, Box]] = []
    counter = 0
    for index, region in enumerate(prop.regions):
        heap.append((-float(np.max(region.box.hi - region.box.lo, initial=0.0)), counter, index, region.box))
        counter += 1
    heapq.heapify(heap)
    done: list[tuple[int, int, Box]] = []
    while heap and len(heap) + len(done) < pieces:
        _, order, index, box = heapq.heappop(heap)
        halves = _bisect(box)
        if halves is None:
            done.append((order, index, box))
            continue
        for half in halves:
            heapq.heappush(heap, (-float(np.max(half.hi - half.lo)), counter, index, half))
            counter += 1
    tiles = sorted([(order, index, box) for _, order, index, box in heap] + done, key=lambda t: t[0])
    return [
        Property(prop.name, (Region(box, prop.regions[index].unsafe),), prop.n_outputs, prop.source)
        for _, index, box in tiles
    ]


def piece_seed(seed: int, index: int) -> int:
    """The seed of piece ``index`` of a query seeded ``seed`` (distinct per piece, the same every run)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


# ---------------------------------------------------------------- in the worker

_MODELS: dict[str, LoadedModel] = {}
"""Per worker process: SHA-256 -> the model loaded from those bytes (one query's pieces share it)."""


def _solve_piece(
    source: Network | tuple[str, bytes, str], piece: Property, options: VerifyOptions, end: float
) -> Verdict:
    """``verify`` one piece until the wall-clock time ``end`` (``time.time()``), in a worker process."""
    from colonverify.verify import verify

    if isinstance(source, Network):
        model: Network | LoadedModel = source
    else:
        path, data, digest = source
        if digest not in _MODELS:
            from colonverify.loaders import load_model

            _MODELS.clear()
            _MODELS[digest] = load_model(path, data=data)
        model = _MODELS[digest]
    left = end - time.time()  # after loading: the load is part of the query's time
    if left <= 0:
        return Verdict(Status.TIMEOUT, options.method, 0.0, reason="time limit reached")
    return verify(model, piece, replace(options, timeout=left))


# ---------------------------------------------------------------- in the driver


class _Stop(Exception):
    """A piece's counterexample was confirmed here, or the deadline passed: stop the other pieces."""


@contextlib.contextmanager
def _alarm(seconds: float) -> Iterator[None]:
    """Raise ``_Stop`` in this (main) thread after ``seconds``; nothing off the main thread."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def stop(signum: int, frame: object) -> None:
        raise _Stop

    old = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _source(model: LoadedModel | Network) -> Network | tuple[str, bytes, str] | None:
    """What a worker needs to rebuild ``model``: the Network itself, or the model file's bytes; None when
    the file is gone or no longer holds the bytes ``model`` was built from."""
    if isinstance(model, Network):
        return model
    try:
        data = read_model_bytes(model.path)
    except ColonverifyError:
        return None
    same = hashlib.sha256(data).hexdigest() == model.sha256()
    return (str(model.path), data, model.sha256()) if same else None


def _summed(verdicts: list[Verdict], extra: dict) -> Stats:
    return Stats(
        boxes=sum(v.stats.boxes for v in verdicts),
        bound_evals=sum(v.stats.bound_evals for v in verdicts),
        solver_calls=sum(v.stats.solver_calls for v in verdicts),
        nodes=sum(v.stats.nodes for v in verdicts),
        extra=extra,
    )


def _confirmed(prop: Property, model: LoadedModel | Network, verdict: Verdict) -> Counterexample | None:
    """The piece's counterexample replayed here, on the caller's model, against the whole property."""
    if verdict.status is not Status.SAT or verdict.counterexample is None:
        return None
    net = model.network if isinstance(model, LoadedModel) else model
    replay = model.runtime if isinstance(model, LoadedModel) else None
    point = replay_point(prop, net, verdict.counterexample.x, replay)
    return None if point is None or point[2] < 0 else Counterexample(*point)


def _joined_certificate(
    prop: Property, model: LoadedModel | Network, done: list[Verdict], tiles: list[Property] | None
) -> tuple[Certificate | None, CheckReport | None]:
    """One certificate for ``prop`` from its pieces' (each piece a sub-box of one region), checked anew:
    the checker itself sees that the pieces' leaves tile every region."""
    from colonverify.proof import check, make_certificate

    if tiles is None or len(tiles) != len(done) or any(v.certificate is None for v in done):
        return None, None
    joined: list[RegionProof] = []
    for tile, v in zip(tiles, done, strict=True):
        # a piece is one sub-box of one region, with that region's unsafe sets: its proofs become proofs of
        # that region (the checker sees that all the leaves of one unsafe set cover the region's box)
        index = next(i for i, r in enumerate(prop.regions) if r.unsafe is tile.regions[0].unsafe)
        joined.extend(dataclasses.replace(p, region=index) for p in v.certificate.regions)  # type: ignore[union-attr]
    net = model.network if isinstance(model, LoadedModel) else model
    deployed = model.rounding if isinstance(model, LoadedModel) else None
    deployed = deployed or RoundingModel.plain(net, "float64")
    sha = model.sha256() if isinstance(model, LoadedModel) else ""
    engine = done[0].certificate.engine  # type: ignore[union-attr]
    cert = make_certificate(net, deployed, prop, joined, engine, sha)
    return cert, check(net, deployed, prop, cert)


def combine(
    prop: Property, model: LoadedModel | Network, first: Verdict, pieces: list[Verdict | None],
    failures: dict[int, str], jobs: int, deadline: Deadline, tiles: list[Property] | None = None,
) -> Verdict:  # fmt: skip
    """The query's verdict from its first try and its pieces' verdicts (None: no verdict).

    ``failures`` explains, by piece index, the pieces whose worker failed; a piece with neither a verdict
    nor a failure was stopped (by a counterexample elsewhere, or at the deadline). See the module docstring.
    """
    done = [v for v in pieces if v is not None]
    extra = {
        "jobs": jobs,
        "pieces": len(pieces),
        "pieces_proved": sum(v.status.holds for v in done),
        "pieces_s": round(sum(v.time_s for v in done), 6),  # the workers' time, against the wall time
    }
    stats = _summed([first, *done], extra)
    lowers = [v.margin_lower for v in [first, *done] if v.margin_lower is not None]
    margin_lower = max(lowers) if lowers else None
    methods = {v.method for v in done}
    method = methods.pop() if len(methods) == 1 else first.method
    for v in done:
        cex = _confirmed(prop, model, v)
        if cex is not None:
            return Verdict(
                Status.SAT, v.method, deadline.elapsed(), counterexample=cex, margin=cex.margin,
                reason=v.reason, stats=stats, margin_lower=max(cex.margin, margin_lower or cex.margin),
                margin_upper=first.margin_upper, rounding_bound=v.rounding_bound,
            )  # fmt: skip
    if done and len(done) == len(pieces) and all(v.status is Status.UNSAT for v in done):
        upper = max(v.margin_upper for v in done if v.margin_upper is not None)
        deployed = max(v.margin_upper + v.rounding_bound for v in done if v.margin_upper is not None)
        cert, report = _joined_certificate(prop, model, done, tiles)
        if report is not None and report.accepted:
            return Verdict(
                Status.UNSAT, method, deadline.elapsed(), margin=upper, stats=stats,
                margin_lower=margin_lower, margin_upper=upper, rounding_bound=deployed - upper,
                certificate=cert, checked=report,
            )  # fmt: skip
        why = "the checker rejected the pieces' joined certificate" if report else "no joined certificate"
        return Verdict(
            Status.UNKNOWN, method, deadline.elapsed(), reason=f"not proved: every piece holds, but {why}"
            + (f" ({report.reason})" if report else ""), stats=stats, margin_lower=margin_lower,
            margin_upper=upper, rounding_bound=deployed - upper,
        )  # fmt: skip
    open_ = [v for v in done if v.status is not Status.UNSAT]
    stopped = sum(v is None and i not in failures for i, v in enumerate(pieces))
    timed_out = stopped > 0 or any(v.status is Status.TIMEOUT for v in open_)
    why = {"a counterexample that does not violate on replay here" for v in open_ if v.status is Status.SAT}
    why |= {
        f"{v.status.value}: {v.reason}" if v.reason else v.status.value
        for v in open_
        if v.status is not Status.SAT
    }
    why |= {"stopped at the deadline"} if stopped else set()
    why = sorted(why | set(failures.values()))
    undecided = len(pieces) - sum(v.status is Status.UNSAT for v in done)
    reason = f"{undecided} of {len(pieces)} pieces undecided ({'; '.join(why) or 'not finished'})"
    uppers = [v.margin_upper for v in done]
    upper = max(uppers) if len(done) == len(pieces) and None not in uppers else None  # type: ignore[type-var]
    if first.margin_upper is not None:
        upper = first.margin_upper if upper is None else min(upper, first.margin_upper)
    return Verdict(
        Status.TIMEOUT if timed_out else Status.UNKNOWN, method, deadline.elapsed(), reason=reason,
        stats=stats, margin_lower=margin_lower, margin_upper=upper, rounding_bound=first.rounding_bound,
    )  # fmt: skip


def verify_parallel(
    model: LoadedModel | Network, prop: Property, options: VerifyOptions | None = None, jobs: int = 1
) -> Verdict:
    """``verify(model, prop, options)`` on ``jobs`` worker processes when the query is hard.

    ``jobs <= 1`` is exactly ``verify``. Otherwise the first try runs here for ``first_try_s(timeout)``;
    a query it does not decide is partitioned and its pieces decided in workers until the one deadline.

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM, after the workers were stopped.
    """
    from colonverify.verify import verify

    options = options or VerifyOptions()
    if jobs <= 1:
        return verify(model, prop, options)
    deadline = Deadline(options.timeout)
    budget = first_try_s(options.timeout)
    if budget > 0:
        first = verify(model, prop, replace(options, timeout=budget))
        if first.status in (Status.SAT, Status.UNSAT) or deadline.left() <= 0:
            return first
    else:  # no first try: partition at once
        first = Verdict(Status.UNKNOWN, options.method, 0.0, reason="not tried")
    pieces, source = partition(prop, PIECES_PER_JOB * jobs), _source(model)
    if len(pieces) < 2 or source is None:  # nothing to split, or no bytes to ship: go on in this process
        return verify(model, prop, replace(options, timeout=deadline.left()))
    end = time.time() + deadline.left()
    work = [
        Job(i, _solve_piece, (source, piece, replace(options, seed=piece_seed(options.seed, i)), end))
        for i, piece in enumerate(pieces)
    ]
    results: list[Verdict | None] = [None] * len(pieces)
    failures: dict[int, str] = {}

    def finished(job: Job, verdict: Verdict) -> None:
        results[job.key] = verdict
        if _confirmed(prop, model, verdict) is not None:
            raise _Stop
        _disarm_when_all_in()

    def failed(job: Job, failure: Failure) -> None:
        failures[job.key] = f"piece {job.key} failed: {failure.message}"
        _disarm_when_all_in()

    def _disarm_when_all_in() -> None:  # the pool is shutting down: no alarm inside its shutdown
        if sum(v is not None for v in results) + len(failures) == len(pieces) and hasattr(
            signal, "setitimer"
        ):
            signal.setitimer(signal.ITIMER_REAL, 0)

    try:
        # the workers honour the deadline themselves; the alarm stops them if they overrun it
        with _alarm(deadline.left() + DEADLINE_SLACK_S):
            run_jobs(work, finished, failed, workers=jobs)
    except _Stop:
        pass  # the workers were stopped: a confirmed counterexample, or past the deadline
    return combine(prop, model, first, results, failures, jobs, deadline, pieces)
