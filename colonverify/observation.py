"""The vocabulary of the policy's observation cells and actions, shared by the simulator, the property
formats and the reports (a module of its own so that reading a property never imports the simulator).

The observation is the endoscope image reduced to a 4x4 grid of mean brightness in [0, 1], flattened
row-major: ``x0`` is the top-left cell, ``x3`` the top-right, ``x12`` the bottom-left, ``x15`` the
bottom-right ("up" is the camera's up).

| action | index | name   | steers towards       |
|--------|-------|--------|----------------------|
| a0     | 0     | center | (keeps heading)      |
| a1     | 1     | up     | top row (row 0)      |
| a2     | 2     | down   | bottom row (row 3)   |
| a3     | 3     | right  | right column (col 3) |
| a4     | 4     | left   | left column (col 0)  |
"""

from __future__ import annotations

GRID_ROWS = 4
GRID_COLS = 4
N_CELLS = GRID_ROWS * GRID_COLS
ACTION_NAMES: tuple[str, ...] = ("center", "up", "down", "right", "left")
N_ACTIONS = len(ACTION_NAMES)


def cell_index(row: int, col: int) -> int:
    """Row-major index of a grid cell."""
    return row * GRID_COLS + col


def row_cells(row: int) -> list[int]:
    """Indices of the cells of one image row (0 = top)."""
    return [cell_index(row, c) for c in range(GRID_COLS)]


def column_cells(col: int) -> list[int]:
    """Indices of the cells of one image column (0 = left)."""
    return [cell_index(r, col) for r in range(GRID_ROWS)]
