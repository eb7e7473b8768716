"""The vocabulary of the policy's observation cells and actions (no simulator import needed).

The observation is the endoscope image as an n x n grid of mean brightness in [0, 1], row-major from
the top-left cell ``x0`` ("up" is the camera's up).

| action | index | name   | steers towards         |
|--------|-------|--------|------------------------|
| a0     | 0     | center | (keeps heading)        |
| a1     | 1     | up     | top row (row 0)        |
| a2     | 2     | down   | bottom row (row n-1)   |
| a3     | 3     | right  | right column (col n-1) |
| a4     | 4     | left   | left column (col 0)    |
"""

from __future__ import annotations

import math

GRID = 4
"""Side of the default observation grid (the paper's 4x4)."""
N_CELLS = GRID * GRID
ACTION_NAMES: tuple[str, ...] = ("center", "up", "down", "right", "left")
N_ACTIONS = len(ACTION_NAMES)
SIDES: tuple[str, ...] = ("up", "down", "left", "right")
"""The four image sides in the order the paper and every table present their properties (theta_up first)."""


def row_cells(row: int, grid: int = GRID) -> list[int]:
    """Indices of the cells of one image row (0 = top)."""
    return [row * grid + c for c in range(grid)]


def column_cells(col: int, grid: int = GRID) -> list[int]:
    """Indices of the cells of one image column (0 = left)."""
    return [r * grid + col for r in range(grid)]


def grid_side(n_inputs: int) -> int | None:
    """The side n of the n x n grid (n >= 2) that has ``n_inputs`` cells, or None if there is none."""
    n = math.isqrt(n_inputs) if n_inputs > 0 else 0
    return n if n >= 2 and n * n == n_inputs else None
