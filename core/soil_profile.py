"""A soil's calibration profile: its mask, its normalisation and its grey -> VWC curve, checked."""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from core.errors import CalibrationError

Normalization = Literal["none", "lightness", "card"]
NORMALIZATIONS: tuple[str, ...] = get_args(Normalization)

DEFAULT_CARD_RECT: tuple[float, float, float, float] = (0.0, 0.88, 0.12, 0.12)
"""Bottom-left corner of the frame, as fractions (x, y, w, h)."""
DEFAULT_CARD_GRAY = 118.0
"""An 18 % grey card photographed at normal exposure reads about 118 of 255."""


@dataclass(frozen=True)
class HsvBox:
    """A box in OpenCV's HSV (H 0..179, S and V 0..255), bounds inclusive.

    When `h[0] > h[1]` the hue range wraps through red: 170..10 means 170..179 and 0..10.
    """

    h: tuple[int, int]
    s: tuple[int, int]
    v: tuple[int, int]


@dataclass(frozen=True)
class MaskRanges:
    """Which pixels are soil: inside `soil` and in none of the exclusions.

    The exclusions are named after what they remove; V bounds are on the normalised frame
    (after the card gain, for `card` profiles).
    """

    soil: HsvBox = HsvBox(h=(165, 28), s=(55, 255), v=(45, 250))
    plants: HsvBox = HsvBox(h=(30, 95), s=(50, 255), v=(20, 255))
    """Green vegetation."""
    bright: HsvBox = HsvBox(h=(0, 179), s=(0, 55), v=(140, 255))
    """Stones and glare: bright and unsaturated."""
    shadow: HsvBox = HsvBox(h=(0, 179), s=(0, 255), v=(0, 60))
    """Deep shadow: too dark for its colour to mean anything."""
    edge_px: int = 1
    """Exclusions grow by this many pixels, so mixed pixels at their edges are not taken as soil."""


@dataclass(frozen=True)
class FitStats:
    """How well a profile's curve fitted its samples."""

    order: int
    n: int
    mse: float
    loo_mse: float
    """Leave-one-out mean squared error (VWC %²): the honest error on new photos."""
    r2: float

    @property
    def loo_rmse(self) -> float:
        """Square root of `loo_mse`, VWC %: one standard deviation of the curve's error."""
        return math.sqrt(self.loo_mse)


@dataclass(frozen=True)
class Profile:
    """A calibration for one soil type: the mask, the normalisation, and grey -> VWC %."""

    soil: str
    coefficients: tuple[float, ...]
    """Of VWC % as a polynomial in mean grey, highest order first (as for numpy.polyval)."""
    gray_range: tuple[float, float]
    """The grey levels the curve was fitted over; outside it estimates are clamped and flagged."""
    mask: MaskRanges = field(default_factory=MaskRanges)
    normalization: Normalization = "none"
    card_rect: tuple[float, float, float, float] = DEFAULT_CARD_RECT
    """Where the grey card is, as fractions (x, y, w, h) of the frame (for `card`)."""
    card_gray: float = DEFAULT_CARD_GRAY
    """The grey level the card is scaled to read (for `card`)."""
    card_tolerance: float = 0.08
    """Largest relative difference between parts of the card before it counts as not uniform."""
    min_soil_fraction: float = 0.2
    """Less soil than this fraction of the frame gives no estimate."""
    fitted_at: str = ""
    """ISO 8601 time of the fit."""
    fitted_from: str = ""
    """What the curve was fitted from (a file name, a table)."""
    stats: FitStats | None = None

    def __post_init__(self) -> None:
        check_profile(self)


# -- validation -------------------------------------------------------------------------------


def monotonic_problem(coefficients: Sequence[float], lo: float, hi: float) -> str | None:
    """Why the curve is not monotonic over [lo, hi], or None when it is."""
    deriv = np.polyder(np.asarray(coefficients, dtype=float))
    if deriv.size == 0 or not np.any(deriv):
        return "is constant"
    roots = np.roots(deriv) if deriv.size > 1 else np.array([])
    turning = [r.real for r in roots if abs(r.imag) < 1e-12 and lo < r.real < hi]
    if turning:
        return f"turns at grey {turning[0]:.1f}, inside its range {lo:g}..{hi:g}"
    return None


def check_profile(p: Profile) -> None:
    """Raise `CalibrationError` naming the field when `p` cannot be used."""
    if (
        not isinstance(p.soil, str)
        or not p.soil.strip()
        or any(unicodedata.category(ch).startswith("C") for ch in p.soil)
    ):
        raise CalibrationError(f"soil: expected a non-empty name on one line, got {p.soil!r}")
    if p.normalization not in NORMALIZATIONS:
        raise CalibrationError(
            f"normalization: expected one of {', '.join(NORMALIZATIONS)}, got {p.normalization!r}"
        )
    if not 1 <= len(p.coefficients) <= 4 or not all(math.isfinite(c) for c in p.coefficients):
        raise CalibrationError("coefficients: expected 1 to 4 finite numbers, highest order first")
    lo, hi = p.gray_range
    if not (0.0 <= lo < hi <= 255.0):
        raise CalibrationError(f"gray_range: expected 0 <= lo < hi <= 255, got {lo:g}..{hi:g}")
    problem = monotonic_problem(p.coefficients, lo, hi)
    if problem is not None:
        raise CalibrationError(f"coefficients: the curve {problem}; it must be monotonic")
    x, y, w, h = p.card_rect
    if not (0 <= x < 1 and 0 <= y < 1 and 0 < w <= 1 - x + 1e-9 and 0 < h <= 1 - y + 1e-9):
        raise CalibrationError(
            f"card_rect: expected fractions x,y,w,h inside the frame, got {p.card_rect}"
        )
    if not 1.0 <= p.card_gray <= 254.0:
        raise CalibrationError(f"card_gray: expected a grey level 1..254, got {p.card_gray:g}")
    if not 0.0 < p.card_tolerance < 1.0:
        raise CalibrationError(f"card_tolerance: expected 0 < t < 1, got {p.card_tolerance:g}")
    if not 0.0 <= p.min_soil_fraction <= 1.0:
        raise CalibrationError(f"min_soil_fraction: expected 0..1, got {p.min_soil_fraction:g}")
    for name in ("soil", "plants", "bright", "shadow"):
        box: HsvBox = getattr(p.mask, name)
        for axis, top in (("h", 179), ("s", 255), ("v", 255)):
            a, b = getattr(box, axis)
            if not (0 <= a <= top and 0 <= b <= top):
                raise CalibrationError(f"mask.{name}.{axis}: expected bounds 0..{top}")
            if axis != "h" and a > b:
                raise CalibrationError(f"mask.{name}.{axis}: lower bound above upper bound")
    if not 0 <= p.mask.edge_px <= 10:
        raise CalibrationError("mask.edge_px: expected 0..10 pixels")
