"""Synthetic soil photos at a known moisture, with their ground-truth soil mask (tests, simulator).

The colour model: soil darkens with water (its grey level falls towards that of saturated
soil) and gets more saturated. On top come grain texture, plants, stones, glare, deep
shadows, the illumination of the moment, a slight lens blur and camera noise; optionally a
grey reference card in the card rectangle. Everything is drawn with numpy/OpenCV, so a
640 x 480 frame takes a few milliseconds.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from core.soil_profile import DEFAULT_CARD_GRAY, DEFAULT_CARD_RECT

CardFault = Literal["shadow", "dirt"]

DEEP_SHADOW = 0.22
"""Light left in a deep shadow, as a fraction of the scene's."""


@dataclass(frozen=True)
class SoilColour:
    """How one soil looks at a given volumetric water content under light 1.0."""

    name: str = "loam"
    hue_deg: float = 24.0
    """Hue of the soil (brown-orange)."""
    sat_dry: float = 0.42
    sat_wet: float = 0.62
    """HSV saturation of bone-dry soil and of soil near saturation."""
    gray_dry: float = 113.0
    """Mean grey of dry soil (0 % VWC)."""
    gray_wet: float = 86.5
    """The grey level very wet soil tends to."""
    vwc_scale_pct: float = 60.0
    """How fast darkening and saturation approach their wet values with VWC."""

    def wetness(self, vwc_pct: float) -> float:
        """0 for dry soil, tending to 1 when very wet."""
        return 1.0 - math.exp(-max(vwc_pct, 0.0) / self.vwc_scale_pct)

    def gray(self, vwc_pct: float) -> float:
        """Mean grey level of this soil at `vwc_pct` (before texture, light and noise)."""
        return self.gray_dry + (self.gray_wet - self.gray_dry) * self.wetness(vwc_pct)

    def saturation(self, vwc_pct: float) -> float:
        return self.sat_dry + (self.sat_wet - self.sat_dry) * self.wetness(vwc_pct)

    def bgr(self, vwc_pct: float) -> np.ndarray:
        """The soil's mean colour (float BGR, 0..255) with the grey level of `gray`."""
        r, g, b = colorsys.hsv_to_rgb(self.hue_deg / 360.0, self.saturation(vwc_pct), 1.0)
        unit_gray = 0.299 * r + 0.587 * g + 0.114 * b
        k = self.gray(vwc_pct) / unit_gray
        return np.array([b * k, g * k, r * k], dtype=np.float32)


LOAM = SoilColour()
"""A soil whose grey spans about 111..98 over 5..50 % VWC, like Table II of the paper."""


@dataclass(frozen=True)
class SoilImage:
    """A generated frame with what it truly shows."""

    frame: np.ndarray
    """BGR uint8, H x W x 3."""
    soil_mask: np.ndarray
    """bool H x W: True where the frame shows lit soil (not plant, stone, glare, shadow, card)."""
    vwc_pct: float
    light: float
    card_rect_px: tuple[int, int, int, int] | None
    """(x0, y0, x1, y1) of the card when one was drawn."""


def _field(rng: np.random.Generator, w: int, h: int, cell: int) -> np.ndarray:
    """Smooth noise of unit variance with features about `cell` pixels across."""
    small = rng.standard_normal((max(2, h // cell + 2), max(2, w // cell + 2)), dtype=np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    std = float(big.std())
    return (big - float(big.mean())) / (std if std > 0 else 1.0)


def _camera_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """Zero-mean noise of standard deviation `sigma`: the sum of two uniform bytes (triangular).

    Close enough to a sensor's noise for these tests, and several times faster to draw than
    Gaussian noise, which matters at one frame per viewpoint.
    """
    count = int(np.prod(shape))
    a = np.frombuffer(rng.bytes(count), np.uint8).reshape(shape)
    b = np.frombuffer(rng.bytes(count), np.uint8).reshape(shape)
    # Var of one uniform byte is (256^2 - 1) / 12; two of them: std 104.5.
    scale = np.float32(sigma / math.sqrt(2 * (256**2 - 1) / 12))
    return cv2.subtract(a, b, dtype=cv2.CV_16S).astype(np.float32) * scale


def _hsv_bgr(h_deg: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb((h_deg % 360.0) / 360.0, s, v)
    return (b * 255.0, g * 255.0, r * 255.0)


def _draw_clutter(
    scene: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator,
    target: float,
    keep_clear: tuple[int, int, int, int] | None,
) -> None:
    """Plants, stones and glare spots until they cover `target` of the frame."""
    h, w = labels.shape
    unit = min(w, h)
    total = w * h
    for _ in range(5000):
        if cv2.countNonZero(labels) >= target * total:
            break
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        kind = rng.random()
        if kind < 0.6:  # a plant: a rosette of leaves
            leaves = int(rng.integers(4, 8))
            size = unit * rng.uniform(0.03, 0.07)
            base = rng.uniform(85.0, 130.0)
            for i in range(leaves):
                angle = 360.0 * i / leaves + rng.uniform(-20, 20)
                length = size * rng.uniform(0.7, 1.3)
                dx = math.cos(math.radians(angle)) * length * 0.6
                dy = math.sin(math.radians(angle)) * length * 0.6
                colour = _hsv_bgr(
                    base + rng.uniform(-10, 10), rng.uniform(0.45, 0.85), rng.uniform(0.35, 0.8)
                )
                centre = (int(cx + dx), int(cy + dy))
                axes = (max(2, int(length * 0.6)), max(1, int(length * 0.22)))
                cv2.ellipse(scene, centre, axes, angle, 0, 360, colour, -1, cv2.LINE_8)
                cv2.ellipse(labels, centre, axes, angle, 0, 360, 1, -1, cv2.LINE_8)
        elif kind < 0.95:  # a stone: pale, hardly saturated
            axes = (int(unit * rng.uniform(0.015, 0.06)), int(unit * rng.uniform(0.012, 0.045)))
            colour = _hsv_bgr(rng.uniform(20, 50), rng.uniform(0.0, 0.1), rng.uniform(0.62, 0.9))
            angle = float(rng.uniform(0, 180))
            cv2.ellipse(scene, (cx, cy), axes, angle, 0, 360, colour, -1, cv2.LINE_8)
            cv2.ellipse(labels, (cx, cy), axes, angle, 0, 360, 2, -1, cv2.LINE_8)
        else:  # glare: a wet speck or a shiny stone reflecting the sky
            r = max(2, int(unit * rng.uniform(0.004, 0.012)))
            cv2.circle(scene, (cx, cy), r, (252.0, 252.0, 252.0), -1, cv2.LINE_8)
            cv2.circle(labels, (cx, cy), r, 3, -1, cv2.LINE_8)
        if keep_clear is not None:
            x0, y0, x1, y1 = keep_clear
            labels[y0:y1, x0:x1] = 0


def render_soil(
    vwc_pct: float,
    *,
    size: tuple[int, int] = (640, 480),
    light: float = 1.0,
    clutter: float = 0.0,
    shadows: float = 0.0,
    noise: float = 2.0,
    card: bool = False,
    seed: int = 0,
    soil: SoilColour = LOAM,
    card_rect: tuple[float, float, float, float] = DEFAULT_CARD_RECT,
    card_gray: float = DEFAULT_CARD_GRAY,
    card_fault: CardFault | None = None,
    blur: float = 0.7,
) -> SoilImage:
    """A camera frame of `soil` at `vwc_pct`, with ground truth.

    `size` is (width, height). `light` scales the whole scene (1.0: the light the soil
    colour is defined for). `clutter` is the fraction of the frame covered by plants,
    stones and glare, `shadows` the fraction under deep shadow. `noise` is the camera's
    per-channel noise (grey levels, standard deviation). `card` draws a neutral grey card
    reading `card_gray` at light 1.0 in `card_rect` (fractions x, y, w, h); `card_fault`
    spoils it with a shadow across it or dirt on it. Same arguments, same frame.
    """
    w, h = size
    if w < 8 or h < 8:
        raise ValueError(f"size {size}: expected at least 8 x 8 pixels")
    if not 0.0 <= clutter < 1.0 or not 0.0 <= shadows < 1.0:
        raise ValueError("clutter and shadows are fractions of the frame, 0 <= f < 1")
    rng = np.random.default_rng(seed)
    card_px: tuple[int, int, int, int] | None = None
    if card:
        x, y, rw, rh = card_rect
        card_px = (
            round(x * w),
            round(y * h),
            min(w, round((x + rw) * w)),
            min(h, round((y + rh) * h)),
        )

    # Grain texture: fine grains plus clumps, multiplicative and of mean 1.
    grains = cv2.GaussianBlur(rng.standard_normal((h, w), dtype=np.float32), (0, 0), 0.8)
    grains *= 1.0 / max(float(grains.std()), 1e-6)
    texture = 1.0 + 0.07 * grains + 0.04 * _field(rng, w, h, 14)
    np.clip(texture, 0.65, 1.35, out=texture)
    tint = 1.0 + 0.02 * np.stack([_field(rng, w, h, 40) for _ in range(3)], axis=2)
    scene = soil.bgr(vwc_pct)[None, None, :] * tint * texture[:, :, None]

    labels = np.zeros((h, w), np.uint8)
    if clutter > 0:
        _draw_clutter(scene, labels, rng, clutter, card_px)
        # Plants and stones have a little texture of their own.
        own = np.where(labels > 0, 1.0 + 0.03 * grains, 1.0).astype(np.float32)
        scene *= own[:, :, None]

    # Deep shadows: irregular blobs with a narrow penumbra.
    illum = np.full((h, w), light, np.float32)
    in_shadow = np.zeros((h, w), bool)
    if shadows > 0:
        blobs = _field(rng, w, h, max(8, min(w, h) // 5))
        if card_px is not None:
            x0, y0, x1, y1 = card_px
            blobs[y0:y1, x0:x1] = -1e9
        # A subsample gives the cut for the wanted area closely enough, and 16x faster.
        cut = float(np.quantile(blobs[::4, ::4], 1.0 - shadows))
        shade = cv2.GaussianBlur((blobs > cut).astype(np.float32), (0, 0), 1.0)
        illum *= 1.0 - (1.0 - DEEP_SHADOW) * shade
        in_shadow = shade > 0.5

    if card_px is not None:
        x0, y0, x1, y1 = card_px
        scene[y0:y1, x0:x1] = card_gray
        labels[y0:y1, x0:x1] = 4
        if card_fault == "shadow":
            illum[y0:y1, x0 : (x0 + x1) // 2] *= 0.55
        elif card_fault == "dirt":
            cw, ch = x1 - x0, y1 - y0
            for _ in range(3):
                centre = (x0 + int(rng.integers(0, cw)), y0 + int(rng.integers(0, ch)))
                axes = (max(2, cw // 5), max(2, ch // 6))
                dirt = tuple(float(c) for c in soil.bgr(40.0))
                patch = scene[y0:y1, x0:x1]
                cv2.ellipse(patch, (centre[0] - x0, centre[1] - y0), axes, 0, 0, 360, dirt, -1)

    frame = scene * illum[:, :, None]
    if blur > 0:
        frame = cv2.GaussianBlur(frame, (0, 0), blur)
    if noise > 0:
        frame += _camera_noise(rng, frame.shape, noise)
    # Saturating, rounding conversion, as a sensor's ADC clips.
    out = cv2.convertScaleAbs(np.maximum(frame, 0.0, out=frame))
    soil_mask = (labels == 0) & ~in_shadow
    return SoilImage(
        frame=out, soil_mask=soil_mask, vwc_pct=float(vwc_pct), light=light, card_rect_px=card_px
    )
