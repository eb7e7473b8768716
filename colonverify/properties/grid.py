"""The four colon safety properties Θ for an n x n observation grid, and their files.

Θ_side (Corsi, Marzari, Pore et al., IROS 2023): when one side of the image is bright the wall is close
there, and the policy must never steer towards it. ``property_files(4)`` and ``(8)`` are the shipped
files' text (tested against them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonverify.atomic import write_atomic
from colonverify.observation import ACTION_NAMES, SIDES, column_cells, row_cells
from colonverify.properties.actions import picks_action
from colonverify.properties.property import Box, Property, Region
from colonverify.properties.vnnlib import format_vnnlib

BRIGHT = (0.8, 1.0)
"""Range of the cells of the bright side."""
OTHER = (0.0, 0.6)
"""Range of every other cell."""

_WHERE = {"up": "above", "down": "below", "left": "on the left", "right": "on the right"}
_EDGE = {"up": "Top row", "down": "Bottom row", "left": "Left column", "right": "Right column"}


def _bright_cells(side: str, n: int) -> list[int]:
    if side in ("up", "down"):
        return row_cells(0 if side == "up" else n - 1, n)
    return column_cells(0 if side == "left" else n - 1, n)


def colon_property(side: str, n: int) -> Property:
    """Θ_side for an n x n grid (``n * n`` inputs, five action scores)."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if n < 2:
        raise ValueError(f"the grid needs at least 2 x 2 cells, got {n}")
    lo, hi = np.full(n * n, OTHER[0]), np.full(n * n, OTHER[1])
    cells = _bright_cells(side, n)
    lo[cells], hi[cells] = BRIGHT
    unsafe = picks_action(ACTION_NAMES.index(side), len(ACTION_NAMES))
    return Property(f"theta_{side}", (Region(Box(lo, hi), (unsafe,)),), len(ACTION_NAMES))


def colon_properties(n: int) -> list[Property]:
    """The four Θ for an n x n grid, in the order up, down, left, right."""
    return [colon_property(side, n) for side in SIDES]


def _toml_text(side: str, n: int) -> str:
    table = "rows" if side in ("up", "down") else "columns"
    index = 0 if side in ("up", "left") else n - 1
    lines = [
        f"# Colon safety property theta_{side} (Corsi, Marzari, Pore et al., IROS 2023).",
        f"# The policy input is the {n}x{n} brightness grid, row-major: x0 top-left ... x{n * n - 1} "
        "bottom-right.",
        f'name = "theta_{side}"',
        f'description = "{_EDGE[side]} bright (the wall is close {_WHERE[side]}): never steer {side}"',
        *([f"grid = {n}"] if n != 4 else []),  # the 4x4 files predate the key (4x4 is its default)
        f"default = [{OTHER[0]}, {OTHER[1]}]      # every cell not listed below",
        f'forbidden = "{side}"',
        "",
        f"[{table}]",
        f"{index} = [{BRIGHT[0]}, {BRIGHT[1]}]",
    ]
    return "\n".join(lines) + "\n"


def _vnnlib_text(side: str, n: int) -> str:
    header = [
        f"; Colon safety property theta_{side} (Corsi, Marzari, Pore et al., IROS 2023), VNN-LIB form.",
        f"; Input X_i = brightness of grid cell i ({n}x{n}, row-major, X_0 top-left). Outputs Y_0..Y_4 = "
        "scores of",
        f"; {', '.join(ACTION_NAMES)}. Asserted = UNSAFE set: the policy picks the forbidden action.",
    ]
    body = format_vnnlib(colon_property(side, n)).split("\n", 1)[1]  # its own one-line header replaced
    return "\n".join(header) + "\n" + body


def property_files(n: int) -> dict[str, str]:
    """File name -> text of the four Θ for an n x n grid in both formats (``theta_up.toml``, ...)."""
    files = {}
    for side in SIDES:
        files[f"theta_{side}.toml"] = _toml_text(side, n)
        files[f"theta_{side}.vnnlib"] = _vnnlib_text(side, n)
    return files


def write_property_files(n: int, folder: str | Path) -> list[Path]:
    """Write ``property_files(n)`` into ``folder`` (created); returns the paths written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in property_files(n).items():
        write_atomic(folder / name, text)
        written.append(folder / name)
    return written
