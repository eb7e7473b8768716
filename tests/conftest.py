"""Shared pytest fixtures (helpers live in tests/nets.py)."""

from __future__ import annotations

import signal
from pathlib import Path

from colonverify.threads import one_blas_thread_by_default

# What the command line does first thing (colonverify/threads.py): numpy's BLAS on one thread unless the
# environment says otherwise. The suite runs the library in this process, where numpy is imported (just
# below) before any colonverify command could pin it; with OpenBLAS's default threads the small products
# of the engines and the proof checker ran several times slower on a loaded 2-core machine.
one_blas_thread_by_default()

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from nets import export_torch_onnx, torch_mlp  # noqa: E402

# A suite started in the background of a non-interactive shell inherits SIGINT ignored, and so would every
# process the interrupt tests start (an ignored disposition survives exec). A handler does not: restore
# Python's own, so that Ctrl-C reaches the drivers those tests interrupt however the suite was launched.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def policy_onnx(tmp_path_factory) -> Path:
    """A small 16-32-32-5 colon policy exported by torch."""
    path = tmp_path_factory.mktemp("models") / "policy.onnx"
    return export_torch_onnx(torch_mlp([16, 32, 32, 5], seed=3), path, 16)
