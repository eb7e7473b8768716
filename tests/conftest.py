"""Shared pytest fixtures (helpers live in tests/nets.py)."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
from nets import export_torch_onnx, torch_mlp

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
