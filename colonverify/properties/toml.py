"""The friendly TOML property format: a box precondition over named image cells plus forbidden actions.

Keys: ``name``, ``description``, ``default = [lo, hi]``, ``forbidden``, ``grid`` (n or [rows, cols],
default 4x4), ``outputs`` (default 5), and tables ``[rows]`` < ``[columns]`` < ``[cells]``, later ones
overriding earlier ones (docs/formats.md). The forbidden-action rule lives in ``properties.actions``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from colonverify.errors import PropertyParseError
from colonverify.observation import ACTION_NAMES, GRID
from colonverify.properties.actions import action_index, picks_action
from colonverify.properties.property import Box, Property, Region
from colonverify.properties.vnnlib import MAX_ABS_CONSTANT

MAX_INPUTS = 100_000
MAX_OUTPUTS = 10_000
_KNOWN_KEYS = {"name", "description", "default", "forbidden", "grid", "outputs", "rows", "columns", "cells"}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _range(path: str, where: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2 or not all(map(_is_number, value)):
        raise PropertyParseError(path, f"{where} must be a range [lo, hi] of two numbers, got {value!r}")
    try:
        lo, hi = float(value[0]), float(value[1])
    except OverflowError:  # TOML integers have no size limit
        raise PropertyParseError(path, f"{where} has a number too large for a float: {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise PropertyParseError(path, f"{where} must be finite, got {value!r}")
    if max(abs(lo), abs(hi)) > MAX_ABS_CONSTANT:  # as in VNN-LIB files
        raise PropertyParseError(path, f"{where} is too large (|bound| > {MAX_ABS_CONSTANT:g}): {value!r}")
    if lo > hi:
        raise PropertyParseError(path, f"{where} has lower bound {lo} > upper bound {hi}")
    return lo, hi


def _index(path: str, table: str, key: str, limit: int, prefix: str = "") -> int:
    text = key[len(prefix) :] if prefix and key.startswith(prefix) else key
    if not (text.isascii() and text.isdigit()) or not 0 <= int(text) < limit:  # no "²" or "①"
        raise PropertyParseError(path, f"[{table}] key {key!r} must be an index 0..{limit - 1}")
    return int(text)


def _once(source: str, table: str, key: str, k: int, seen: dict[int, str]) -> None:
    """Refuse two keys of one table that name the same index (``x1`` and ``x01``): one would silently win."""
    if k in seen:
        raise PropertyParseError(source, f"{table}.{seen[k]} and {table}.{key} name the same entry")
    seen[k] = key


def parse_toml(data: dict[str, Any], source: str = "<toml>", default_name: str = "property") -> Property:
    """Turn a parsed TOML document into a Property; errors name ``source`` and the offending key."""
    unknown = sorted(set(data) - _KNOWN_KEYS)
    if unknown:
        raise PropertyParseError(
            source, f"unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_KNOWN_KEYS))})"
        )
    grid = data.get("grid", [GRID, GRID])
    if _is_int(grid) and grid > 0:
        grid = [grid, grid]  # grid = n: a square n x n image
    if not (isinstance(grid, list) and len(grid) == 2 and all(_is_int(g) and g > 0 for g in grid)):
        raise PropertyParseError(
            source, f"grid must be a positive integer n (n x n) or [rows, cols] of them, got {grid!r}"
        )
    n_rows, n_cols = grid
    n_in = n_rows * n_cols
    if n_in > MAX_INPUTS:
        raise PropertyParseError(
            source, f"grid {grid!r} has {n_in} cells; at most {MAX_INPUTS} are supported"
        )
    n_out = data.get("outputs", len(ACTION_NAMES))
    if not _is_int(n_out) or not 2 <= n_out <= MAX_OUTPUTS:
        raise PropertyParseError(source, f"outputs must be an integer in 2..{MAX_OUTPUTS}, got {n_out!r}")
    if "default" not in data:
        raise PropertyParseError(source, "missing 'default = [lo, hi]' (the range of every cell not listed)")
    lo_d, hi_d = _range(source, "default", data["default"])
    lo = np.full(n_in, lo_d)
    hi = np.full(n_in, hi_d)
    for table, cells_of in (
        ("rows", lambda k: [k * n_cols + c for c in range(n_cols)]),
        ("columns", lambda k: [r * n_cols + k for r in range(n_rows)]),
    ):
        entries = data.get(table, {})
        if not isinstance(entries, dict):
            raise PropertyParseError(source, f"[{table}] must be a table of index = [lo, hi]")
        limit = n_rows if table == "rows" else n_cols
        seen: dict[int, str] = {}
        for key, value in entries.items():
            k = _index(source, table, key, limit)
            _once(source, table, key, k, seen)
            r_lo, r_hi = _range(source, f"{table}.{key}", value)
            lo[cells_of(k)], hi[cells_of(k)] = r_lo, r_hi
    cells = data.get("cells", {})
    if not isinstance(cells, dict):
        raise PropertyParseError(source, "[cells] must be a table of xN = [lo, hi]")
    seen_cells: dict[int, str] = {}
    for key, value in cells.items():
        k = _index(source, "cells", key, n_in, prefix="x")
        _once(source, "cells", key, k, seen_cells)
        lo[k], hi[k] = _range(source, f"cells.{key}", value)
    forbidden = data.get("forbidden")
    if forbidden is None:
        raise PropertyParseError(source, f"missing 'forbidden' (an action: {', '.join(ACTION_NAMES)})")
    if isinstance(forbidden, dict):
        raise PropertyParseError(source, "forbidden must be an action or a list of actions, got a table")
    names = forbidden if isinstance(forbidden, list) else [forbidden]
    if not names:
        raise PropertyParseError(source, "'forbidden' lists no action")
    try:
        actions = [action_index(a, n_out) for a in names]
    except ValueError as exc:
        raise PropertyParseError(source, f"forbidden: {exc}") from None
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise PropertyParseError(source, f"name must be a non-empty string, got {name!r}")
    if not isinstance(data.get("description", ""), str):
        raise PropertyParseError(source, f"description must be a string, got {data['description']!r}")
    unsafe = tuple(picks_action(a, n_out) for a in dict.fromkeys(actions))
    return Property(name, (Region(Box(lo, hi), unsafe),), n_out, source=source)


def read_toml(path: str | Path) -> Property:
    """Read a friendly TOML property file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except (OSError, UnicodeDecodeError) as exc:
        raise PropertyParseError(path, f"cannot read file ({exc.__class__.__name__})") from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise PropertyParseError(
            path, f"invalid TOML: {str(exc).splitlines()[0] if str(exc) else 'too deep'}"
        ) from None
    return parse_toml(data, source=str(path), default_name=path.stem)
