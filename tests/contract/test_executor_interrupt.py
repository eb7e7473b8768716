"""The shared executor under real signals: a driver process interrupted while its workers run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from contract_helpers import children_of, wait_until

ROOT = Path(__file__).resolve().parents[2]


DRIVER = textwrap.dedent(
    """
    import sys, time
    from colonverify.executor import Job, run_jobs
    out, workers = sys.argv[1], int(sys.argv[2])

    def kept(job, value):
        with open(out, "a") as f:
            f.write(f"{job.key}\\n")

    jobs = [Job(0, time.sleep, (0.0,))] + [Job(i, time.sleep, (60.0,)) for i in range(1, 4)]
    try:
        run_jobs(jobs, kept, lambda job, failure: None, workers=workers)
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\\n")
        sys.exit(130)
    """
)


def _live(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "workers, sig",
    [(0, signal.SIGTERM), (2, signal.SIGTERM), (2, signal.SIGINT)],
    ids=["inline-term", "processes-term", "processes-int"],
)
def test_interrupt_stops_the_workers_at_once_and_keeps_what_finished(
    tmp_path: Path, workers: int, sig: int
) -> None:
    out = tmp_path / "kept.txt"
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(out), str(workers)],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        wait_until(lambda: out.exists() or proc.poll() is not None, 60, "the first result")
        assert proc.poll() is None, proc.stderr.read()
        workers_seen = children_of(proc.pid)
        start = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.monotonic() - start < 15  # not after the 60 s jobs
    err = proc.stderr.read()
    assert proc.returncode == 130 and "interrupted" in err, (proc.returncode, err[-2000:])
    assert out.read_text() == "0\n"  # the finished job was delivered before the interrupt
    wait_until(lambda: not any(_live(p) for p in workers_seen), 5, "the workers to exit")
