"""Malformed property files: always a PropertyParseError naming the file, never another exception."""

from __future__ import annotations

import gzip

import pytest

from colonverify.errors import PropertyParseError
from colonverify.properties import load_property
from colonverify.properties.toml import parse_toml
from colonverify.properties.vnnlib import parse_vnnlib

HEADER = "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
GOOD_BOX = "(assert (>= X_0 0.0))\n(assert (<= X_0 1.0))\n"


@pytest.mark.parametrize(
    "body",
    [
        GOOD_BOX + "(assert (<= Y_0 nan))",
        "(assert (>= X_0 0.0))\n(assert (<= X_0 nan))\n(assert (<= Y_0 Y_1))",
        GOOD_BOX + "(assert (<= Y_0 inf))",
        GOOD_BOX + "(assert (<= Y_0 -Infinity))",
        GOOD_BOX + "(assert (<= Y_0 1e308))",
        GOOD_BOX + "(assert (<= (* 1e300 Y_0) 1.0))",
        "(assert (>= X_0 0_6))\n(assert (<= X_0 1.0))\n(assert (<= Y_0 Y_1))",
        GOOD_BOX + "(assert " + "(and " * 1000 + "(<= Y_0 Y_1)" + ")" * 1001,
        GOOD_BOX + "(assert (<= Y_0 0x10))",
        GOOD_BOX + "(assert (<= Y_0 1.0.0))",
    ],
)
def test_bad_numbers_and_nesting_are_parse_errors(body):
    with pytest.raises(PropertyParseError) as err:
        parse_vnnlib(HEADER + body, source="bad.vnnlib")
    assert str(err.value).startswith("bad.vnnlib")
    assert "\n" not in str(err.value)


def test_bom_uppercase_suffix_and_gzip_are_read(tmp_path):
    text = HEADER + GOOD_BOX + "(assert (<= Y_0 Y_1))\n"
    (tmp_path / "a.VNNLIB").write_bytes(b"\xef\xbb\xbf" + text.encode())
    (tmp_path / "b.vnnlib.gz").write_bytes(gzip.compress(text.encode()))
    a = load_property(tmp_path / "a.VNNLIB")
    b = load_property(tmp_path / "b.vnnlib.gz")
    assert a.same_as(b) and a.name == "a" and b.name == "b"


@pytest.mark.slow
def test_many_distinct_input_boxes_are_grouped_in_linear_time():
    cases = " ".join(f"(and (>= X_0 {i}.0) (<= X_0 {i}.5) (<= Y_0 Y_1))" for i in range(10_000))
    prop = parse_vnnlib(HEADER + f"(assert (or {cases}))")
    assert len(prop.regions) == 10_000


@pytest.mark.parametrize(
    "doc",
    [
        {"default": [0, 1], "forbidden": 1.5},
        {"default": [0, 1], "forbidden": [[1]]},
        {"default": [0, 1], "forbidden": {"a": 1}},
        {"default": [0, 1], "forbidden": True},
        {"default": [0, 1], "forbidden": "up", "grid": [100_000, 100_000]},
        {"default": [0, 1], "forbidden": "up", "grid": [True, 4]},
        {"default": [0, 1], "forbidden": "up", "outputs": 10**9},
        {"default": [0, float("nan")], "forbidden": "up"},
        {"default": [0, 1], "forbidden": "up", "rows": {"9": [0, 1]}},
    ],
)
def test_bad_toml_documents_are_parse_errors(doc):
    with pytest.raises(PropertyParseError):
        parse_toml(doc, source="bad.toml")


def test_deeply_nested_toml_is_a_parse_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(PropertyParseError, match="deep.toml"):
        load_property(path)


@pytest.mark.parametrize(
    "doc",
    [
        {"default": [0, 0.6], "forbidden": "up", "cells": {"x\u00b2": [0.8, 1.0]}},  # a superscript 2
        {"default": [0, 0.6], "forbidden": "up", "rows": {"\u00b9": [0.8, 1.0]}},
        {"default": [0, 0.6], "forbidden": "up", "columns": {"\u0663": [0.8, 1.0]}},  # Arabic-Indic 3
        {"default": [-1e308, 1e308], "forbidden": "up"},
        {"default": [0, 1], "forbidden": "up", "description": 5},
    ],
)
def test_non_ascii_indices_huge_bounds_and_typed_keys_are_parse_errors(doc):
    with pytest.raises(PropertyParseError, match="bad.toml"):
        parse_toml(doc, source="bad.toml")


def test_damaged_and_oversized_gzip_are_parse_errors(tmp_path):
    from colonverify.properties.vnnlib import MAX_TEXT_BYTES

    (tmp_path / "damaged.vnnlib.gz").write_bytes(b"\x1f\x8b\x08\x00garbagegarbage")
    with pytest.raises(PropertyParseError, match="damaged.vnnlib.gz: damaged gzip"):
        load_property(tmp_path / "damaged.vnnlib.gz")
    good = gzip.compress((HEADER + GOOD_BOX + "(assert (<= Y_0 Y_1))\n").encode())
    (tmp_path / "cut.vnnlib.gz").write_bytes(good[:-12])
    with pytest.raises(PropertyParseError, match="cut.vnnlib.gz"):
        load_property(tmp_path / "cut.vnnlib.gz")
    (tmp_path / "bomb.vnnlib.gz").write_bytes(gzip.compress(b" " * (MAX_TEXT_BYTES + 1)))
    with pytest.raises(PropertyParseError, match="bomb.vnnlib.gz: decompresses to more than"):
        load_property(tmp_path / "bomb.vnnlib.gz")
    (tmp_path / "two.vnnlib.gz").write_bytes(
        gzip.compress((HEADER + GOOD_BOX).encode()) + gzip.compress(b"(assert (<= Y_0 Y_1))\n")
    )  # two gzip members, as `cat a.gz b.gz` makes: one text
    assert load_property(tmp_path / "two.vnnlib.gz").n_inputs == 1


def test_a_small_formula_that_expands_to_millions_of_constraints_is_refused():
    ors = " ".join(f"(or (<= Y_0 {k}) (<= Y_1 {k}))" for k in range(16))  # 2^16 cases of 16 atoms
    with pytest.raises(PropertyParseError, match="more than .* constraints"):
        parse_vnnlib(HEADER + GOOD_BOX + f"(assert (and {ors}))", source="bad.vnnlib")


def test_many_top_level_asserts_parse_in_linear_time():
    """Each assert conjoins one more atom to the one case: extended in place, not copied (was O(n^2))."""
    body = GOOD_BOX * 20_000 + "(assert (<= Y_0 Y_1))"
    prop = parse_vnnlib(HEADER + body)
    assert len(prop.regions) == 1 and prop.regions[0].box.hi[0] == 1.0
