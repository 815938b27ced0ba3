"""The navigable grid as the planners read it: the eight moves and the checks on cells."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.errors import PlanError
from core.grid import Cell

# Direction k is (dr, dc); orthogonal first. Bit 0 of a cell's BFS state byte means
# "navigable and not reached yet"; bit k-3 (k = 4..7) means "and the diagonal step
# into this cell along direction k does not cut a corner". Reaching a cell zeroes it.
DIRS: tuple[tuple[int, int], ...] = (
    (-1, 0),
    (1, 0),
    (0, -1),
    (0, 1),
    (-1, -1),
    (-1, 1),
    (1, -1),
    (1, 1),
)


def check_connectivity(connectivity: int) -> int:
    if connectivity not in (4, 8):
        raise PlanError(f"connectivity must be 4 or 8, not {connectivity}")
    return connectivity


def as_grid(navigable: np.ndarray) -> np.ndarray:
    grid = np.asarray(navigable)
    if grid.ndim != 2:
        raise PlanError(f"the navigable grid must be 2-D, not of shape {grid.shape}")
    return grid.astype(bool, copy=False)


def fmt_cell(cell: Cell) -> str:
    return f"({cell[0]}, {cell[1]})"


def in_bounds(grid: np.ndarray, cell: Cell) -> bool:
    return 0 <= cell[0] < grid.shape[0] and 0 <= cell[1] < grid.shape[1]


def check_cell(grid: np.ndarray, cell: Cell, what: str) -> Cell:
    try:
        r, c = int(cell[0]), int(cell[1])
    except (TypeError, ValueError, IndexError):
        raise PlanError(f"{what} {cell!r} is not a (row, col) cell") from None
    if not in_bounds(grid, (r, c)):
        raise PlanError(
            f"{what} {fmt_cell((r, c))} is off the grid"
            f" ({grid.shape[0]} rows x {grid.shape[1]} cols)"
        )
    return (r, c)


def check_free(grid: np.ndarray, cell: Cell, what: str) -> Cell:
    cell = check_cell(grid, cell, what)
    if not grid[cell]:
        raise PlanError(f"{what} {fmt_cell(cell)} is not navigable (soil, or too close to it)")
    return cell


def as_cell(v: Sequence[int]) -> Cell:
    """A cell of Python ints from any (row, col) pair (numpy integers, lists)."""
    return (int(v[0]), int(v[1]))
