"""Property files read as they state their sets (a red-team pass found each of these turning a violation
into "holds"): exact rational arithmetic in VNN-LIB terms, nothing read after ``(exit)``, fingerprints that
no two contents share, names that stay file names."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from colonverify.errors import PropertyParseError
from colonverify.paths import file_stem
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.properties.toml import parse_toml
from colonverify.properties.vnnlib import parse_vnnlib

DECL = "".join(f"(declare-const {v} Real)\n" for v in ("X_0", "X_1", "Y_0", "Y_1"))
BOX = "(assert (>= X_0 0.0))\n(assert (<= X_0 1.0))\n(assert (>= X_1 0.0))\n(assert (<= X_1 1.0))\n"


def test_terms_that_cancel_are_zero_not_a_float_remainder():
    """1e15 * 49 * (Y_0 / 49) >= 1e15 * Y_0 is true everywhere (the unsafe set is everything); summed in
    float64 it left 0.125 Y_0 <= 0, a set a safe network may avoid."""
    prop = parse_vnnlib(DECL + BOX + "(assert (>= (* 1e15 (* 49 (/ Y_0 49))) (* 1e15 Y_0)))\n")
    (hs,) = prop.regions[0].unsafe
    assert hs.n_constraints == 0  # no constraint: every output is unsafe


def test_a_constant_comparison_is_decided_as_written():
    """0.1 + 0.2 <= 0.3 holds over the reals; in float64 it is false (5.5e-17 > 0), which dropped the case."""
    text = DECL + BOX + "(assert (or (and (<= (+ Y_0 0.1 0.2) (+ Y_0 0.3)) (>= Y_0 0.5)) (>= Y_1 9.0)))\n"
    polys = parse_vnnlib(text).regions[0].unsafe
    assert len(polys) == 2  # both cases kept
    assert any(np.allclose(hs.A, [[-1.0, 0.0]]) and np.allclose(hs.b, [-0.5]) for hs in polys)


def test_nothing_after_exit_is_read():
    with pytest.raises(PropertyParseError, match=r"after \(exit\)"):
        parse_vnnlib(DECL + BOX + "(assert (>= Y_0 0.5))\n(exit)\n(assert (>= Y_0 99.0))\n")
    assert parse_vnnlib(DECL + BOX + "(assert (>= Y_0 0.5))\n(check-sat)\n(exit)\n").regions


def test_a_zero_times_an_input_in_an_output_constraint_is_no_term():
    """It used to index the outputs by the input's index (an IndexError past the outputs)."""
    decl = "".join(f"(declare-const X_{i} Real)\n" for i in range(6)) + "(declare-const Y_0 Real)\n"
    box = "".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))\n" for i in range(6))
    (hs,) = parse_vnnlib(decl + box + "(assert (>= (+ Y_0 (* 0 X_5)) 0.5))\n").regions[0].unsafe
    assert np.allclose(hs.A, [[-1.0]]) and np.allclose(hs.b, [-0.5])


def test_contents_that_made_one_byte_stream_have_different_fingerprints():
    """A 1-row polytope whose A and b are the float of the bytes 'HHHHHHHH' used to hash as 17 empty
    polytopes (the hash joined the bytes without their shapes): a holds reused for a violated property."""
    h = struct.unpack("<d", b"HHHHHHHH")[0]
    box = Box(np.zeros(2), np.ones(2))
    one = Property("a", (Region(box, (HalfSpaces(np.array([[h]]), np.array([h])),)),), 1)
    empty = HalfSpaces(np.zeros((0, 1)), np.zeros(0))
    many = Property("b", (Region(box, (empty,) * 17),), 1)
    assert one.fingerprint() != many.fingerprint()


def test_toml_numbers_past_the_float_range_are_refused():
    with pytest.raises(PropertyParseError, match="too large"):
        parse_toml({"default": [0, 10**400], "forbidden": "up"})


@pytest.mark.parametrize(
    ("name", "stem"),
    [("../../escaped", "_._.._escaped"), ("sub/dir/x", "sub_dir_x"), (".hidden", "_hidden"), ("a\\b", "a_b"),
     ("theta_up", "theta_up"), ("[red]x", "[red]x")],
)  # fmt: skip
def test_a_property_name_is_one_file_name_where_it_names_a_file(name, stem):
    """A TOML ``name`` names certificate and export files: never a path out of the folder asked for."""
    assert file_stem(name) == stem and "/" not in file_stem(name) and not file_stem(name).startswith(".")


def test_two_toml_keys_naming_one_cell_are_refused():
    """``x1`` and ``x01`` are one cell (rows ``0`` and ``00`` one row): the later one used to win silently."""
    with pytest.raises(PropertyParseError, match="name the same entry"):
        parse_toml({"default": [0.0, 0.6], "forbidden": "up", "cells": {"x1": [0.8, 1.0], "x01": [0.0, 0.1]}})
    with pytest.raises(PropertyParseError, match="name the same entry"):
        parse_toml({"default": [0.0, 0.6], "forbidden": "up", "rows": {"0": [0.8, 1.0], "00": [0.0, 0.1]}})
