"""VNN-LIB reader/writer: known structures, exact round trips, and errors that name file and line."""

from __future__ import annotations

import numpy as np
import pytest
from nets import SHARED

from colonverify.errors import PropertyParseError
from colonverify.properties import check_fits, load_property
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.properties.vnnlib import format_vnnlib, parse_vnnlib, read_vnnlib

HEADER = (
    "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
)
BOX = "(assert (>= X_0 -1))\n(assert (<= X_0 1))\n(assert (>= X_1 0))\n(assert (<= X_1 2.5))\n"
ACAS = SHARED / "acasxu" / "vnnlib"


def test_simple_property_normal_form():
    p = parse_vnnlib(HEADER + BOX + "(assert (<= Y_0 Y_1))\n(assert (>= Y_0 3))\n")
    assert p.n_inputs == 2 and p.n_outputs == 2 and len(p.regions) == 1
    box = p.regions[0].box
    np.testing.assert_array_equal(box.lo, [-1, 0])
    np.testing.assert_array_equal(box.hi, [1, 2.5])
    (hs,) = p.regions[0].unsafe
    np.testing.assert_array_equal(hs.A, [[1, -1], [-1, 0]])
    np.testing.assert_array_equal(hs.b, [0, -3])


def test_linear_terms_strict_and_equality():
    text = HEADER + BOX + "(assert (< (+ (* 2 Y_0) (- Y_1) 1.5) (* 0.5 Y_1)))\n(assert (= Y_0 (- 0.25)))\n"
    (hs,) = parse_vnnlib(text).regions[0].unsafe
    # 2 y0 - y1 + 1.5 - 0.5 y1 <= 0 ; y0 + 0.25 <= 0 ; -(y0 + 0.25) <= 0
    np.testing.assert_allclose(hs.A, [[2, -1.5], [1, 0], [-1, 0]])
    np.testing.assert_allclose(hs.b, [-1.5, -0.25, 0.25])


def test_disjunctions_over_inputs_and_outputs():
    text = HEADER + (
        "(assert (or (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1))"
        "            (and (>= X_0 2) (<= X_0 3) (>= X_1 0) (<= X_1 1))))\n"
        "(assert (or (and (<= Y_0 Y_1)) (and (>= Y_0 5) (<= Y_1 0))))\n"
    )
    p = parse_vnnlib(text)
    assert len(p.regions) == 2
    assert [len(r.unsafe) for r in p.regions] == [2, 2]
    np.testing.assert_array_equal(p.regions[1].box.lo, [2, 0])


@pytest.mark.skipif(not ACAS.is_dir(), reason="shared benchmarks not available")
@pytest.mark.parametrize("k", range(1, 11))
def test_acasxu_properties_parse_and_round_trip(k):
    p = read_vnnlib(ACAS / f"prop_{k}.vnnlib")
    assert p.n_inputs == 5 and p.n_outputs == 5
    expected_regions = 2 if k == 6 else 1
    assert len(p.regions) == expected_regions
    again = parse_vnnlib(format_vnnlib(p), p.name)
    assert again.same_as(p) and again.fingerprint() == p.fingerprint()


@pytest.mark.skipif(not ACAS.is_dir(), reason="shared benchmarks not available")
def test_acasxu_prop7_multi_atom_conjunctions_and_prop4_degenerate_box():
    p7 = read_vnnlib(ACAS / "prop_7.vnnlib")
    assert sorted(hs.n_constraints for hs in p7.regions[0].unsafe) == [3, 3]
    p4 = read_vnnlib(ACAS / "prop_4.vnnlib")
    assert p4.regions[0].box.lo[2] == p4.regions[0].box.hi[2] == 0.0


def test_round_trip_random_properties():
    rng = np.random.default_rng(7)
    for _ in range(30):
        n_in, n_out = rng.integers(1, 6), rng.integers(1, 5)
        regions = []
        for _ in range(rng.integers(1, 3)):
            lo = rng.normal(size=n_in)
            box = Box(lo, lo + rng.uniform(0, 2, n_in))
            polys = tuple(
                HalfSpaces(rng.normal(size=(k, n_out)), rng.normal(size=k))
                for k in rng.integers(1, 4, rng.integers(1, 3))
            )
            regions.append(Region(box, polys))
        p = Property("r", tuple(regions), int(n_out))
        assert parse_vnnlib(format_vnnlib(p)).same_as(p)


def _error(text: str) -> PropertyParseError:
    with pytest.raises(PropertyParseError) as err:
        parse_vnnlib(text, source="bad.vnnlib")
    return err.value


def test_error_undeclared_variable_names_line():
    e = _error(HEADER + BOX + "(assert (<= Y_0 X_7))\n")
    assert str(e).startswith("bad.vnnlib:9:") and "X_7 is not declared" in str(e) and "X_0..X_1" in str(e)


def test_error_lower_above_upper():
    e = _error(
        HEADER
        + "(assert (>= X_0 2))\n(assert (<= X_0 1))\n(assert (>= X_1 0))\n"
        + "(assert (<= X_1 1))\n(assert (<= Y_0 0))\n"
    )
    assert "lower bound 2.0 > upper bound 1.0" in str(e) and e.line in (5, 6)


def test_error_unbounded_input():
    e = _error(
        HEADER + "(assert (>= X_0 0))\n(assert (<= X_0 1))\n(assert (>= X_1 0))\n(assert (<= Y_0 0))\n"
    )
    assert "X_1 has no upper bound" in str(e) and e.line == 2


@pytest.mark.parametrize(
    "body, message",
    [
        ("(assert (<= Y_0 0)", "unbalanced '('"),
        ("(assert (<= Y_0 0)))", "unbalanced ')'"),
        ("(assert (<= (* Y_0 Y_1) 0))", "not linear"),
        ("(assert (<= (+ X_0 Y_0) 0))", "mixing inputs and outputs"),
        ("(assert (<= (+ X_0 X_1) 0))", "only box constraints"),
        ("(assert (not (<= Y_0 0)))", "'not' is not supported"),
        ("(assert (<= Y_0 foo))", "unknown symbol 'foo'"),
        ("(assert (<= Y_01 0))", "unknown symbol 'Y_01'"),  # another symbol, not Y_1
        ("(frobnicate)", "unsupported command"),
    ],
)
def test_error_messages(body, message):
    assert message in str(_error(HEADER + BOX + body + "\n"))


def test_error_declarations():
    assert "declared twice" in str(_error(HEADER + "(declare-const X_0 Real)\n"))
    assert "X_1 is missing" in str(
        _error("(declare-const X_0 Real)\n(declare-const X_2 Real)\n(declare-const Y_0 Real)\n")
    )
    assert "no assert" in str(_error(HEADER))
    assert "only Real" in str(_error("(declare-const X_0 Int)\n"))
    assert "must be named X_i" in str(_error("(declare-const X_00 Real)\n"))


def test_dimension_mismatch_with_network(tmp_path):
    f = tmp_path / "p.vnnlib"
    f.write_text(HEADER + BOX + "(assert (<= Y_0 Y_1))\n")
    p = load_property(f)
    with pytest.raises(
        PropertyParseError,
        match=r"p\.vnnlib: property declares 2 inputs and 2 outputs, but the network has 16 inputs",
    ):
        check_fits(p, 16, 2)


def test_comments_blank_lines_and_ignored_commands():
    text = (
        "; header\n\n(set-logic QF_LRA)\n"
        + HEADER
        + "\n; box\n"
        + BOX
        + "(assert (<= Y_0 Y_1)) ; trailing\n(check-sat)\n(get-model)\n"
    )
    assert len(parse_vnnlib(text).regions) == 1
