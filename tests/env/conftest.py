"""Shared fixtures of the simulator tests: a straight constant-radius tube with an analytic answer."""

from __future__ import annotations

import pytest

from colonverify.env.config import ColonConfig
from colonverify.env.geometry import Colon, build_colon

TUBE_RADIUS = 25.0


@pytest.fixture(scope="session")
def straight_tube() -> Colon:
    """A 600 mm straight tube of radius 25 mm along +x (no ripple), entry cap at x = 0."""
    cfg = ColonConfig(radius_slow_amp_mm=0.0, haustra_amp_mm=0.0, radius_mean_mm=TUBE_RADIUS)
    return build_colon("tube", [("line", 1000.0)], 600.0, cfg)
