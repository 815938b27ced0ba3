"""The aerial pipeline's parameters (paper, section V) and their checks."""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.errors import InputError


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
    """Binary threshold on the blurred (and flattened) grey image; None means Otsu."""
    mm_per_px: float = 5.0
    """Resolution of the rectified image."""
    dock_mm: tuple[float, float] | None = None
    """The robot's dock (x, y) in field mm; used as its pose when no marker is seen."""
    dock_heading_deg: float = 90.0
    """The robot's heading at the dock (90: facing the top of the map)."""
    clearance_mm: float = 5.0
    """Extra margin kept between the robot's footprint and anything not path.

    Absorbs the map's own error at the path's edge (about a pixel: light clods of
    soil read as path), so that a footprint the map says fits really does.
    """
    blur_mm: float = 5.0
    """Sigma of the Gaussian blur before thresholding, in field mm (0: none)."""
    flatten_mm: float = 500.0
    """Radius over which uneven light is evened out before thresholding (0: off).

    Must exceed the distance from the middle of the largest soil region to the path.
    """
    tape_ratio: float = 0.45
    """Tape pixels are darker than this fraction of the brightest pixels near them."""
    min_field_frac: float = 0.02
    """The field must cover at least this fraction of the image."""
    marker_id: int | None = None
    """The robot's ArUco id (DICT_4X4_50); None takes the largest marker seen."""
    marker_mm_per_px: float = 2.0
    """Resolution of the rectified image the marker is looked for in."""
    edge_overhang_mm: float | None = None
    """How far beyond the field's edge the ground is ground the robot may cover: the tape.

    The footprint plus `clearance_mm` must stay within it, so the footprint itself may
    overhang the edge by this less the clearance. None: the tape's width as measured in
    the photo; 0: the field's edge is a wall (the footprint keeps the clearance inside).
    """


DEFAULT_PARAMS = AerialParams()
"""The defaults, as one (frozen) value for the functions that take parameters."""


def check_params(p: AerialParams) -> None:
    w, h = p.field_mm
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        raise InputError(f"field size must be positive, got {w:g} x {h:g} mm")
    if not p.mm_per_px > 0:
        raise InputError(f"mm per pixel must be positive, got {p.mm_per_px:g}")
    if not p.cell_mm >= p.mm_per_px:
        raise InputError(
            f"cell size {p.cell_mm:g} mm must be at least the {p.mm_per_px:g} mm of one pixel"
        )
    if not p.robot_mm >= 0:
        raise InputError(f"robot diameter must not be negative, got {p.robot_mm:g} mm")
    if not 0.0 <= p.min_white <= 1.0:
        raise InputError(f"min white fraction must be within 0..1, got {p.min_white:g}")
    if p.threshold is not None and not 0 <= p.threshold <= 255:
        raise InputError(f"threshold must be within 0..255, got {p.threshold}")
    if not p.robot_mm / 2.0 + p.clearance_mm >= 0:
        raise InputError(f"clearance {p.clearance_mm:g} mm is more negative than the robot radius")
    if not (p.blur_mm >= 0 and p.flatten_mm >= 0):
        raise InputError("blur and flatten radii must not be negative")
    if not 0.0 < p.tape_ratio < 1.0:
        raise InputError(f"tape ratio must be within 0..1, got {p.tape_ratio:g}")
    if not 0.0 < p.min_field_frac < 1.0:
        raise InputError(f"min field fraction must be within 0..1, got {p.min_field_frac:g}")
    if not p.marker_mm_per_px > 0:
        raise InputError(f"marker mm per pixel must be positive, got {p.marker_mm_per_px:g}")
    if p.edge_overhang_mm is not None and not (
        p.edge_overhang_mm >= 0 and math.isfinite(p.edge_overhang_mm)
    ):
        raise InputError(f"edge overhang must not be negative, got {p.edge_overhang_mm:g} mm")
    if (w / p.mm_per_px) * (h / p.mm_per_px) > 64e6:
        raise InputError(f"{p.mm_per_px:g} mm per pixel is too fine for a {w:g} x {h:g} mm field")
