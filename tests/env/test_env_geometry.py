"""Colon geometry: built-in models, the random generator, and point location."""

from __future__ import annotations

import numpy as np
import pytest

from colonverify.env.config import ColonConfig
from colonverify.env.geometry import BUILTIN_COLONS, make_colon, self_overlap
from colonverify.errors import UsageError


@pytest.fixture(scope="module")
def colons():
    return {name: make_colon(name) for name in BUILTIN_COLONS}


def test_builtin_acute_bend_counts_increase(colons):
    counts = [colons[name].acute_bends() for name in BUILTIN_COLONS]
    assert counts[0] == 0
    assert all(a < b for a, b in zip(counts, counts[1:], strict=False)), counts
    assert counts[-1] >= 3  # "several acute flexures"


def test_builtin_lengths_and_radii_are_colon_like(colons):
    lengths = [colons[name].length_mm for name in BUILTIN_COLONS]
    assert all(a < b for a, b in zip(lengths, lengths[1:], strict=False))
    assert 500 <= lengths[0] and lengths[-1] <= 1500
    for colon in colons.values():
        assert 20.0 <= colon.radii.min() and colon.radii.max() <= 30.0
        assert not self_overlap(colon)


def test_random_colon_is_deterministic_and_seed_dependent():
    a, b, c = make_colon("random:7"), make_colon("random:7"), make_colon("random:8")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)
    assert 700 <= a.length_mm <= 1300


@pytest.mark.parametrize("name", ["colon5", "random:", "random:x", "random:-1", ""])
def test_bad_names_raise_usage_error(name):
    with pytest.raises(UsageError, match="colon0"):
        make_colon(name)


def test_locate_centreline_points(colons):
    colon = colons["colon3"]
    s = np.linspace(10.0, colon.goal_s - 10.0, 57)
    _, s_found, rho, radius = colon.locate(colon.point_at(s))
    np.testing.assert_allclose(s_found, s, atol=0.5)
    assert np.all(rho < 0.5)
    np.testing.assert_allclose(radius, colon.radius_at(s), atol=0.3)
    np.testing.assert_allclose(colon.distance_to_end(colon.point_at(s)), colon.goal_s - s, atol=0.5)


def test_locate_off_axis_point_measures_radial_distance(colons):
    colon = colons["colon0"]
    s = 30.0  # inside the straight lead-in along +x
    p = colon.point_at(s) + np.array([0.0, 0.0, 12.0])
    _, s_found, rho, _ = colon.locate(p[None])
    assert s_found[0] == pytest.approx(s, abs=1e-6)
    assert rho[0] == pytest.approx(12.0, abs=1e-6)


def test_straight_program_has_no_bends():
    cfg = ColonConfig(radius_slow_amp_mm=0.0, haustra_amp_mm=0.0)
    from colonverify.env.geometry import build_colon

    colon = build_colon("tube", [("line", 1000.0)], 600.0, cfg)
    assert colon.acute_bends(cfg) == 0
    np.testing.assert_allclose(colon.radii, cfg.radius_mean_mm)
    assert colon.length_mm == pytest.approx(600.0)
