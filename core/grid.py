"""The field map: a grid of navigable cells, its subfields and the cell <-> millimetre scale.

Cells are `(row, col)` with row 0 at the top of the rectified field image; field
millimetres are `(x, y)` from the field's top-left inner corner, x along columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Cell = tuple[int, int]


@dataclass(frozen=True)
class Pose:
    """Where the robot is on the field and which way it faces."""

    x_mm: float
    y_mm: float
    heading_deg: float
    """Degrees from +x (towards increasing column), positive turning left (CCW on screen)."""


@dataclass(frozen=True)
class Subfield:
    """One connected region of soil, watched by one sensor."""

    id: str
    """`S1`..`Sn`, in reading order of the centroids."""
    cells: np.ndarray
    """(N, 2) int array of the (row, col) cells whose majority is this soil."""
    centroid: tuple[float, float]
    """(row, col) of the region's centre, in cell units."""
    viewpoints: tuple[Cell, ...]
    """Navigable cells from which the robot's camera sees this subfield."""


@dataclass(frozen=True)
class FieldMap:
    """Everything planning needs to know about the field, and nothing about images."""

    navigable: np.ndarray
    """(rows, cols) bool: the robot's centre may stand in this cell (footprint inflated)."""
    cell_mm: float
    """Side of a square cell in field millimetres."""
    field_mm: tuple[float, float]
    """(width, height) of the field's inner rectangle in millimetres."""
    subfields: tuple[Subfield, ...] = ()
    soil: np.ndarray | None = None
    """(rows, cols) int16 label per cell: 0 not soil, k the k-th subfield (1-based)."""
    robot: Pose | None = None
    """The robot's pose seen in the aerial image (ArUco marker), if any."""
    dock: Cell | None = None
    corners_px: np.ndarray | None = None
    """(4, 2) float: the field's corners in the source image, top-left first, clockwise."""
    sensors: dict[str, Cell] = field(default_factory=dict)
    """Subfield id -> cell of its sensor, when known."""

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.navigable.shape[0]), int(self.navigable.shape[1]))

    def in_bounds(self, cell: Cell) -> bool:
        r, c = cell
        return 0 <= r < self.navigable.shape[0] and 0 <= c < self.navigable.shape[1]

    def cell_center_mm(self, cell: Cell) -> tuple[float, float]:
        """Field millimetres (x, y) of a cell's centre."""
        r, c = cell
        return ((c + 0.5) * self.cell_mm, (r + 0.5) * self.cell_mm)

    def cell_at_mm(self, x_mm: float, y_mm: float) -> Cell:
        """The cell containing field point (x, y); may lie outside the grid."""
        return (int(np.floor(y_mm / self.cell_mm)), int(np.floor(x_mm / self.cell_mm)))

    def subfield(self, subfield_id: str) -> Subfield:
        for s in self.subfields:
            if s.id == subfield_id:
                return s
        raise KeyError(subfield_id)
