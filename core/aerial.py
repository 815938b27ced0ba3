"""Aerial image -> field map: find the taped field, rectify it, grid it, find subfields."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AerialParams:
    """The parameters of the aerial pipeline (paper, section V)."""

    field_mm: tuple[float, float] = (2000.0, 1600.0)
    """(width, height) of the field's inner rectangle, inside the tape."""
    cell_mm: float = 50.0
    robot_mm: float = 160.0
    """Diameter of the robot's footprint disc (Firebird V)."""
    min_white: float = 0.5
    """A cell is navigable when at least this fraction of its pixels is path (white)."""
    threshold: int | None = None
    """Binary threshold on the blurred grey image; None means Otsu."""
    mm_per_px: float = 5.0
    """Resolution of the rectified image."""
    dock_mm: tuple[float, float] | None = None
    """The robot's dock (x, y) in field mm; used as its pose when no marker is seen."""
