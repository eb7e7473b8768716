"""numba checks a cached kernel against its own file only: drop them all when any simulator source changes.

A kernel compiled with ``cache=True`` inlines helpers from other modules (``dynamics.confine`` inlines
``render.locate``), yet numba re-validates it by its own file's time stamp alone: after an edit of
``render.py`` it would go on running the old ``locate`` (numba's documented cache limitation). One stamp over
every source file of the simulator closes that.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

STAMP = "colonverify-kernels.stamp"
"""File in ``__pycache__`` that names the sources the cached kernels there were compiled from."""


def drop_stale_kernels(folder: Path = Path(__file__).parent) -> bool:
    """Remove the cached kernels in ``folder/__pycache__`` unless these sources compiled them (True: removed).

    Best effort: a read-only install keeps its caches (they were compiled from the sources installed with
    them), and a ``NUMBA_CACHE_DIR`` tree is left to whoever set it.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(folder.glob("*.py")))).hexdigest()
    cache = folder / "__pycache__"
    stamp = cache / STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for kernel in cache.glob("*.nb[ic]"):
            kernel.unlink(missing_ok=True)
        partial = cache / f"{STAMP}.{os.getpid()}.tmp"
        partial.write_text(digest)
        os.replace(partial, stamp)
    except OSError:
        return False
    return True
