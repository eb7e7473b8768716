"""One query on several cores: partition the precondition, decide each piece in a worker, combine.

Sound because the pieces tile each region box exactly and keep its polytopes: SAT only for a piece's
counterexample replayed here against the WHOLE property; UNSAT only when every piece is UNSAT and the
checker accepts their joined certificate; otherwise TIMEOUT or UNKNOWN (a failed piece is never an answer).
"""

from __future__ import annotations

import contextlib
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
from colonverify.loaders import LoadedModel, load_model, read_model_bytes
from colonverify.network import Network
from colonverify.proof import Certificate, CheckReport, RegionProof, check, make_certificate
from colonverify.properties.property import Box, Property, Region
from colonverify.rounding import RoundingModel
from colonverify.verify.common import Deadline, VerifyOptions, replay_point
from colonverify.verify.verdict import Counterexample, Stats, Status, Verdict

PIECES_PER_JOB = 2
"""Pieces per worker: a worker with easy pieces takes over another's, but every piece repeats the engine's
fixed work (measurements: benchmarks/README.md)."""

FIRST_TRY_S = 0.5
"""Seconds of the first try in this process (at most a tenth of the timeout) before any worker starts;
0 partitions every query at once."""

DEADLINE_SLACK_S = 1.0
"""Seconds the pieces may run past the query's deadline before they are stopped (a TIMEOUT)."""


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
    heap = [
        (-float(np.max(r.box.hi - r.box.lo, initial=0.0)), i, i, r.box) for i, r in enumerate(prop.regions)
    ]
    counter = len(heap)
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


def _confirmed(prop: Property, model: LoadedModel | Network, verdict: Verdict) -> Counterexample | None:
    """The piece's counterexample replayed here, on the caller's model, against the whole property."""
    if verdict.status is not Status.SAT or verdict.counterexample is None:
        return None
    net, replay = (model.network, model.runtime) if isinstance(model, LoadedModel) else (model, None)
    point = replay_point(prop, net, verdict.counterexample.x, replay)
    return None if point is None or point[2] < 0 else Counterexample(*point)


def _joined_certificate(
    prop: Property, model: LoadedModel | Network, done: list[Verdict], tiles: list[Property] | None
) -> tuple[Certificate | None, CheckReport | None]:
    """One certificate for ``prop`` from its pieces' (each piece a sub-box of one region), checked anew:
    the checker itself sees that the pieces' leaves tile every region."""
    certs = [v.certificate for v in done if v.certificate is not None]
    if tiles is None or len(tiles) != len(done) or len(certs) != len(done):
        return None, None
    joined: list[RegionProof] = []
    for tile, piece in zip(tiles, certs, strict=True):
        # a piece is one sub-box of one region, with that region's unsafe sets: its proofs become proofs of
        # that region (the checker sees that all the leaves of one unsafe set cover the region's box)
        index = next(i for i, r in enumerate(prop.regions) if r.unsafe is tile.regions[0].unsafe)
        joined.extend(replace(p, region=index) for p in piece.regions)
    net = model.network if isinstance(model, LoadedModel) else model
    deployed = model.rounding if isinstance(model, LoadedModel) else None
    deployed = deployed or RoundingModel.plain(net, "float64")
    sha = model.sha256() if isinstance(model, LoadedModel) else ""
    cert = make_certificate(net, deployed, prop, joined, certs[0].engine, sha)
    return cert, check(net, deployed, prop, cert)


def combine(
    prop: Property, model: LoadedModel | Network, first: Verdict, pieces: list[Verdict | None],
    failures: dict[int, str], jobs: int, deadline: Deadline, tiles: list[Property] | None = None,
) -> Verdict:  # fmt: skip
    """The query's verdict from its first try and its pieces' verdicts (None: no verdict).

    ``failures`` explains, by piece index, the pieces whose worker failed; a piece with neither a verdict
    nor a failure was stopped (by a counterexample elsewhere, or at the deadline).
    """
    done = [v for v in pieces if v is not None]
    extra = {
        "jobs": jobs,
        "pieces": len(pieces),
        "pieces_proved": sum(v.status.holds for v in done),
        "pieces_s": round(sum(v.time_s for v in done), 6),  # the workers' time, against the wall time
    }
    stats = Stats.summed([v.stats for v in [first, *done]], extra)
    margin_lower = max((v.margin_lower for v in [first, *done] if v.margin_lower is not None), default=None)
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
    whys = set(failures.values()) | ({"stopped at the deadline"} if stopped else set())
    for v in open_:
        if v.status is Status.SAT:
            whys.add("a counterexample that does not violate on replay here")
        else:
            whys.add(f"{v.status.value}: {v.reason}" if v.reason else v.status.value)
    why = "; ".join(sorted(whys))
    undecided = len(pieces) - sum(v.status is Status.UNSAT for v in done)
    reason = f"{undecided} of {len(pieces)} pieces undecided ({why or 'not finished'})"
    uppers = [v.margin_upper for v in done if v.margin_upper is not None]
    bound = max(uppers) if len(uppers) == len(pieces) else None
    if first.margin_upper is not None:
        bound = first.margin_upper if bound is None else min(bound, first.margin_upper)
    return Verdict(
        Status.TIMEOUT if timed_out else Status.UNKNOWN, method, deadline.elapsed(), reason=reason,
        stats=stats, margin_lower=margin_lower, margin_upper=bound, rounding_bound=first.rounding_bound,
    )  # fmt: skip


def verify_parallel(
    model: LoadedModel | Network, prop: Property, options: VerifyOptions | None = None, jobs: int = 1
) -> Verdict:
    """``verify(model, prop, options)`` on ``jobs`` worker processes when the query is hard.

    ``jobs <= 1`` is exactly ``verify``. Otherwise a first try runs here (``FIRST_TRY_S``); a query it does
    not decide is partitioned and its pieces decided in workers until the one deadline.

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM, after the workers were stopped.
    """
    from colonverify.verify import verify

    options = options or VerifyOptions()
    if jobs <= 1:
        return verify(model, prop, options)
    deadline = Deadline(options.timeout)
    budget = min(FIRST_TRY_S, options.timeout / 10)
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
        all_in = sum(v is not None for v in results) + len(failures) == len(pieces)
        if all_in and hasattr(signal, "setitimer"):
            signal.setitimer(signal.ITIMER_REAL, 0)

    try:
        # the workers honour the deadline themselves; the alarm stops them if they overrun it
        with _alarm(deadline.left() + DEADLINE_SLACK_S):
            run_jobs(work, finished, failed, workers=jobs)
    except _Stop:
        pass  # the workers were stopped: a confirmed counterexample, or past the deadline
    return combine(prop, model, first, results, failures, jobs, deadline, pieces)
