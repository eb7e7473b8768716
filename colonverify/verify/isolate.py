"""Run an exact engine in a forked child process that is killed ``KILL_SLACK`` after the deadline.

HiGHS and z3 cannot be interrupted from Python mid-step. A plain ``os.fork``, since the caller may be a
daemonic pool worker, which ``multiprocessing`` forbids children; the child dies with its parent. A kill
is a TIMEOUT; a child that dies otherwise is an UNKNOWN with the reason.
"""

from __future__ import annotations

import os
import signal
import sys
from multiprocessing.connection import Pipe
from typing import Any

from colonverify.cluster import die_with_process
from colonverify.network import Network
from colonverify.properties.property import Property
from colonverify.verify.common import Deadline, VerifyOptions
from colonverify.verify.engine_result import EngineResult
from colonverify.verify.verdict import Stats, Status

KILL_SLACK = 1.0
"""Seconds a child may run past its deadline (its own time limit should stop it first) before the kill."""


def _ray_driver() -> bool:
    """A Ray driver must not fork: the child would share its sockets and threads with the cluster."""
    ray = sys.modules.get("ray")
    try:
        return bool(ray is not None and ray.is_initialized())
    except Exception:  # pragma: no cover - a half-imported ray
        return True


def _child(
    conn: Any, requester: int, name: str, net: Network, prop: Property, options: VerifyOptions, seconds: float
) -> None:
    from colonverify.verify.dispatch import engine  # looked up here, after the fork

    die_with_process(requester)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        result = engine(name)(net, prop, options, Deadline(seconds))
        conn.send(("ok", result))
    except BaseException as exc:  # report, never hang the parent
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _fork(target: Any, args: tuple) -> int:
    """Run ``target(*args)`` in a forked child and return its pid; the child never returns to the caller."""
    for stream in (sys.stdout, sys.stderr):  # the child must not flush the parent's pending output again
        try:
            stream.flush()
        except Exception:  # pragma: no cover - a closed or replaced stream
            pass
    pid = os.fork()
    if pid == 0:  # pragma: no cover - runs in the child (coverage does not follow os._exit)
        code = 1
        try:
            target(*args)
            code = 0
        finally:
            os._exit(code)  # no atexit handlers, no buffered output of the parent's: this process is a copy
    return pid


def _kill_and_reap(pid: int) -> int | None:
    """Kill child ``pid`` (a no-op once it has exited) and wait for it: its exit code, or ``None``."""
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        _, status = os.waitpid(pid, 0)
    except ChildProcessError:
        return None
    return os.waitstatus_to_exitcode(status)


def run_isolated(
    name: str, net: Network, prop: Property, options: VerifyOptions, deadline: Deadline
) -> EngineResult:
    """``engine(name)(net, prop, options, deadline)`` in a child process, killed after the deadline."""
    seconds = deadline.left()
    if seconds <= 0:
        return EngineResult(Status.TIMEOUT, reason="time limit reached")
    # fork: the child starts in milliseconds with the engines already imported, and (unlike spawn or a fork
    # server) never re-runs the user's __main__ module
    if not hasattr(os, "fork") or _ray_driver():  # in process, with the engine's own limits only
        from colonverify.verify.dispatch import engine

        return engine(name)(net, prop, options, deadline)
    parent, child = Pipe(duplex=False)
    pid = _fork(_child, (child, os.getpid(), name, net, prop, options, seconds))
    child.close()
    try:
        message = parent.recv() if parent.poll(seconds + KILL_SLACK) else None
    except EOFError:  # the child died without a word
        message = ("died", None)
    finally:  # a child that has answered is exiting anyway; one that has not is killed (Ctrl-C included)
        code = _kill_and_reap(pid)
        parent.close()
    if message is None:
        return EngineResult(
            Status.TIMEOUT,
            reason=f"time limit reached ({name} stopped {KILL_SLACK:g} s after the deadline)",
            stats=Stats(extra={"killed": True}),
        )
    kind, payload = message
    if kind == "ok":
        return payload
    if kind == "died":
        return EngineResult(Status.UNKNOWN, reason=f"{name} engine process died (exit code {code})")
    return EngineResult(Status.UNKNOWN, reason=f"{name} engine failed: {payload}")
