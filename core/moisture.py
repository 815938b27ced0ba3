"""Soil moisture from a camera frame: the paper's mask, luminosity, grey and calibration steps."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError
from core.soil_profile import HsvBox, MaskRanges, Profile

WORK_PIXELS = 640 * 480
"""Larger frames are area-averaged down to at most this many pixels before measuring.

The estimate is a mean over the soil; more pixels add time, not information, and a fixed
working size makes phone photos and robot frames of the same soil measure alike.
"""
LIGHTNESS_LEVEL = 128
"""The HLS lightness every pixel is set to under the `lightness` normalisation."""

OVEREXPOSED_FRACTION = 0.25
"""More than this fraction of clipped pixels (grey >= 250) makes a frame overexposed."""
BLANK_STD = 2.0
"""A frame whose grey varies less than this (standard deviation) shows nothing: blank."""
DARK_MEAN = 12.0
"""A frame darker than this on average is blank (lens cap, no light)."""
CARD_MIN_GRAY = 20.0
CARD_MAX_GRAY = 245.0
"""A card reading outside these bounds cannot be scaled to its nominal grey."""

# Reasons an estimate could not be made (MoistureEstimate.reason); stable codes for JSON.
OVEREXPOSED = "overexposed"
BLANK = "blank"
TOO_LITTLE_SOIL = "too_little_soil"
CARD_NOT_UNIFORM = "card_not_uniform"
CARD_UNREADABLE = "card_unreadable"


@dataclass(frozen=True)
class Measurement:
    """What a frame shows before the calibration curve: the soil mask and its grey level."""

    mean_gray: float | None
    """Mean grey over the soil, after normalisation; None when `reason` is set."""
    soil_fraction: float
    """Fraction of the frame taken as soil (0 when the frame was rejected before masking)."""
    reason: str | None
    detail: str | None
    gain: float
    """Brightness factor applied by the normalisation (card), 1.0 otherwise."""
    mask: np.ndarray | None
    """The soil mask (uint8 0/255) at the working resolution, when it was computed."""
    scale: int
    """The frame was measured at 1/scale of its size (area-averaged)."""


@dataclass(frozen=True)
class MoistureEstimate:
    """Volumetric water content seen in one frame, or why there is none."""

    vwc_pct: float | None
    mean_gray: float | None
    soil_fraction: float
    in_range: bool
    """True when the grey level lies inside the profile's calibrated range."""
    reason: str | None = None
    """Why there is no estimate: overexposed, blank, too_little_soil, card_not_uniform, ..."""
    detail: str | None = None
    """One human sentence about the reason or the clamping."""


@dataclass(frozen=True)
class CombinedReading:
    """Several frames of one subfield as one reading (frames without a value are ignored)."""

    mean: float
    min: float
    max: float
    spread: float
    """max - min, VWC %."""
    n: int
    """Frames that gave a value."""
    n_out_of_range: int = 0
    """Of those, frames whose grey lay outside the calibrated range (clamped)."""


def _check_frame(frame: np.ndarray) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3:
        shape = getattr(frame, "shape", None)
        raise InputError(f"expected a BGR colour frame (H x W x 3), got shape {shape}")
    if frame.dtype != np.uint8:
        raise InputError(f"expected a uint8 frame, got {frame.dtype}")
    if frame.shape[0] < 8 or frame.shape[1] < 8:
        raise InputError(f"frame of {frame.shape[1]}x{frame.shape[0]} pixels is too small")
    # OpenCV refuses some views (flipped, strided); a copy costs nothing for normal frames.
    return np.ascontiguousarray(frame)


def _working(frame: np.ndarray, max_pixels: int | None) -> tuple[np.ndarray, int]:
    h, w = frame.shape[:2]
    if not max_pixels or h * w <= max_pixels:
        return frame, 1
    scale = math.ceil(math.sqrt(h * w / max_pixels))
    return cv2.resize(frame, (w // scale, h // scale), interpolation=cv2.INTER_AREA), scale


def _rect_px(rect: tuple[float, float, float, float], w: int, h: int) -> tuple[int, int, int, int]:
    x, y, rw, rh = rect
    x0, y0 = round(x * w), round(y * h)
    x1, y1 = min(w, round((x + rw) * w)), min(h, round((y + rh) * h))
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


_BOXES = ("soil", "plants", "bright", "shadow")
"""Bit i of a mask code says the pixel is inside box _BOXES[i]."""
_SOIL_BITS = 0b0001
_EXCLUDED_BITS = 0b1110


def _box_luts(mask: MaskRanges, gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-channel lookup tables whose AND says, bit by bit, which boxes hold a pixel.

    Three table lookups and two ANDs replace one 3-channel inRange per box (and two for a
    box whose hue wraps through red).
    """
    levels = np.arange(256)
    luts = [np.zeros(256, np.uint8) for _ in range(3)]
    for bit, name in enumerate(_BOXES):
        box: HsvBox = getattr(mask, name)
        h_lo, h_hi = box.h
        if h_lo <= h_hi:
            in_h = (levels >= h_lo) & (levels <= h_hi)
        else:
            in_h = (levels >= h_lo) | (levels <= h_hi)
        # V bounds hold on the normalised frame; comparing raw V with bounds / gain is the
        # same test without scaling the whole frame.
        v_lo = math.ceil(box.v[0] / gain - 1e-9)
        v_hi = 255 if box.v[1] >= 255 else math.floor(box.v[1] / gain + 1e-9)
        in_s = (levels >= box.s[0]) & (levels <= box.s[1])
        in_v = (levels >= v_lo) & (levels <= v_hi)
        for lut, inside in zip(luts, (in_h, in_s, in_v), strict=True):
            lut[inside] |= np.uint8(1 << bit)
    return luts[0], luts[1], luts[2]


def _soil_mask(hsv: np.ndarray, mask: MaskRanges, gain: float) -> np.ndarray:
    lut_h, lut_s, lut_v = _box_luts(mask, gain)
    h, s, v = cv2.split(hsv)
    code = cv2.bitwise_and(cv2.LUT(h, lut_h), cv2.LUT(s, lut_s))
    code = cv2.bitwise_and(code, cv2.LUT(v, lut_v))
    soil = cv2.compare(cv2.bitwise_and(code, _SOIL_BITS), 0, cv2.CMP_NE)
    excluded = cv2.compare(cv2.bitwise_and(code, _EXCLUDED_BITS), 0, cv2.CMP_NE)
    if mask.edge_px > 0:
        k = 2 * mask.edge_px + 1
        excluded = cv2.dilate(excluded, np.ones((k, k), np.uint8))
    # Saturating: soil (255) minus excluded (255) is 0.
    return cv2.subtract(soil, excluded)


def _card_gain(gray: np.ndarray, profile: Profile) -> tuple[float | None, str | None, str | None]:
    """(gain, reason, detail): the factor that makes the card read its nominal grey."""
    h, w = gray.shape
    x0, y0, x1, y1 = _rect_px(profile.card_rect, w, h)
    card = gray[y0:y1, x0:x1]
    level = float(np.median(card))
    if not CARD_MIN_GRAY <= level <= CARD_MAX_GRAY:
        return None, CARD_UNREADABLE, f"grey card reads {level:.0f}, outside 20..245"
    # Cell means catch a shadow across the card; the outlier count catches dirt spots.
    cells = cv2.resize(card, (3, 3), interpolation=cv2.INTER_AREA).astype(np.float32)
    cell_spread = float(cells.max() - cells.min()) / level
    outliers = float(np.count_nonzero(np.abs(card.astype(np.float32) - level) > 0.25 * level))
    outlier_fraction = outliers / card.size
    if cell_spread > profile.card_tolerance or outlier_fraction > 0.05:
        return (
            None,
            CARD_NOT_UNIFORM,
            f"grey card is not uniform (parts differ by {cell_spread:.0%},"
            f" {outlier_fraction:.0%} of it off): shadowed or dirty",
        )
    mean = float(cv2.mean(card)[0])
    return profile.card_gray / mean, None, None


def _lightness_gray(frame: np.ndarray) -> np.ndarray:
    hls = cv2.cvtColor(frame, cv2.COLOR_BGR2HLS)
    hls[:, :, 1] = LIGHTNESS_LEVEL
    return cv2.cvtColor(cv2.cvtColor(hls, cv2.COLOR_HLS2BGR), cv2.COLOR_BGR2GRAY)


def measure(
    frame_bgr: np.ndarray, profile: Profile, *, max_work_pixels: int | None = WORK_PIXELS
) -> Measurement:
    """Steps 2 and 3 of the paper and the grey mean of step 4: mask, normalise, average.

    `max_work_pixels=None` measures at full resolution.
    """
    frame, scale = _working(_check_frame(frame_bgr), max_work_pixels)
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    total = gray.size

    def rejected(reason: str, detail: str, fraction: float = 0.0) -> Measurement:
        return Measurement(None, fraction, reason, detail, 1.0, None, scale)

    clipped = cv2.countNonZero(cv2.compare(gray, 250, cv2.CMP_GE)) / total
    mean, std = (float(v[0][0]) for v in cv2.meanStdDev(gray))
    if clipped > OVEREXPOSED_FRACTION:
        return rejected(OVEREXPOSED, f"overexposed: {clipped:.0%} of the frame is clipped white")
    if std < BLANK_STD or mean < DARK_MEAN:
        return rejected(BLANK, f"blank frame (mean grey {mean:.0f}, variation {std:.1f})")

    gain = 1.0
    if profile.normalization == "card":
        card_gain, reason, detail = _card_gain(gray, profile)
        if card_gain is None:
            return rejected(reason or CARD_NOT_UNIFORM, detail or "grey card unusable")
        gain = card_gain

    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    mask = _soil_mask(hsv, profile.mask, gain)
    if profile.normalization == "card":
        h, w = gray.shape
        x0, y0, x1, y1 = _rect_px(profile.card_rect, w, h)
        mask[y0:y1, x0:x1] = 0
    soil = cv2.countNonZero(mask)
    fraction = soil / total
    if soil == 0 or fraction < profile.min_soil_fraction:
        return Measurement(
            None,
            fraction,
            TOO_LITTLE_SOIL,
            f"too little soil in view ({fraction:.0%} of the frame,"
            f" needs {profile.min_soil_fraction:.0%})",
            gain,
            mask,
            scale,
        )
    levels = _lightness_gray(frame) if profile.normalization == "lightness" else gray
    mean_gray = float(cv2.mean(levels, mask)[0]) * gain
    return Measurement(mean_gray, fraction, None, None, gain, mask, scale)


def vwc_from_gray(gray: float, profile: Profile) -> tuple[float, bool]:
    """(VWC %, in_range): the profile's curve at `gray`, clamped to its calibrated range."""
    lo, hi = profile.gray_range
    in_range = lo <= gray <= hi
    g = min(max(gray, lo), hi)
    vwc = float(np.polyval(profile.coefficients, g))
    return min(max(vwc, 0.0), 100.0), in_range


def estimate(
    frame_bgr: np.ndarray, profile: Profile, *, max_work_pixels: int | None = WORK_PIXELS
) -> MoistureEstimate:
    """VWC % of the soil in one BGR frame under `profile` (paper section VII, Table I).

    Outside the calibrated grey range the value is that of the range's end, with
    `in_range=False`: the curve is never extrapolated.
    """
    m = measure(frame_bgr, profile, max_work_pixels=max_work_pixels)
    if m.mean_gray is None:
        return MoistureEstimate(None, None, m.soil_fraction, False, m.reason, m.detail)
    vwc, in_range = vwc_from_gray(m.mean_gray, profile)
    detail = None
    if not in_range:
        lo, hi = profile.gray_range
        side = "above" if m.mean_gray > hi else "below"
        detail = (
            f"grey {m.mean_gray:.1f} is {side} the calibrated {lo:g}..{hi:g};"
            f" clamped to {min(max(m.mean_gray, lo), hi):g}"
        )
    return MoistureEstimate(vwc, m.mean_gray, m.soil_fraction, in_range, None, detail)


def combine(estimates: Iterable[MoistureEstimate]) -> CombinedReading | None:
    """One reading from several frames; None when no frame gave a value."""
    usable = [e for e in estimates if e.vwc_pct is not None]
    if not usable:
        return None
    values = np.array([e.vwc_pct for e in usable], dtype=float)
    lo, hi = float(values.min()), float(values.max())
    return CombinedReading(
        mean=float(values.mean()),
        min=lo,
        max=hi,
        spread=hi - lo,
        n=len(usable),
        n_out_of_range=sum(not e.in_range for e in usable),
    )
