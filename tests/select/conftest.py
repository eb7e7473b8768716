"""Fixtures of the ``select`` tests (their helpers live in tests/select/pools.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pools import make_tiny_pool


@pytest.fixture
def tiny_pool(tmp_path: Path) -> Path:
    """pool/ppo: two unsafe models with sidecars; pool/lppo: two safe ones with sidecars; pool/extra: one
    safe model without a sidecar."""
    return make_tiny_pool(tmp_path)
