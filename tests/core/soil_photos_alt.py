"""A second soil-photo generator, built on other assumptions than `hardware.sim.soil_image`.

Independent of the project's generator by design (none of its code, colour model or noise):
the soil's grey is set from the VWC through the inverse of the paper's Table II curve, the
soil is a redder clay-loam with a log-normal two-scale grain, the camera vignettes and the
light falls off across the frame, grass blades and straw lie on the soil, plants cast soft
partial shadows with wide penumbrae (the kind an HSV box lets through), gravel ranges from
dark to pale, and the frame goes through Gaussian sensor noise and JPEG compression.
Every pixel is labelled soil, plant, straw, stone or shadow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

SOIL, PLANT, STRAW, STONE, SHADOW = 0, 1, 2, 3, 4
"""Per-pixel labels of an `AltPhoto`."""

PAPER_CURVE = (0.0544, -14.984, 996.78)
"""VWC % = a g^2 + b g + c over grey 98..109 (section VII, fitted to Table II)."""
VWC_RANGE = (10.0, 51.0)
"""The moistures Table II covers; outside them the inverse curve is not defined by data."""
LIT = 0.9
"""Soil under at least this fraction of the light is lit soil; darker is labelled shadow."""


def gray_for_vwc(vwc_pct: float) -> float:
    """The grey the paper's soil shows at `vwc_pct`: the falling branch of its parabola."""
    a, b, c = PAPER_CURVE
    disc = b * b - 4 * a * (c - vwc_pct)
    if disc < 0:
        raise ValueError(f"{vwc_pct} % VWC is beyond the paper's curve")
    return (-b - math.sqrt(disc)) / (2 * a)


@dataclass(frozen=True)
class AltPhoto:
    frame: np.ndarray
    """BGR uint8 after JPEG round trip."""
    labels: np.ndarray
    """uint8 H x W of SOIL, PLANT, STRAW, STONE, SHADOW."""
    vwc_pct: float
    soil_gray: float
    """The grey the soil was given (before texture, light and the camera)."""

    @property
    def soil_mask(self) -> np.ndarray:
        return self.labels == SOIL


def _smooth(rng: np.random.Generator, h: int, w: int, sigma: float) -> np.ndarray:
    n = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), sigma)
    return n / max(float(n.std()), 1e-6)


def _soil_bgr(gray: float, hue_deg: float, sat: float) -> np.ndarray:
    """A colour of hue/saturation whose BT.601 grey is `gray` (float BGR)."""
    h6 = (hue_deg % 360) / 60.0
    x = 1 - abs(h6 % 2 - 1)
    r, g, b = [(1, x, 0), (x, 1, 0), (0, 1, x), (0, x, 1), (x, 0, 1), (1, 0, x)][int(h6)]
    r, g, b = (1 - sat) + sat * r, (1 - sat) + sat * g, (1 - sat) + sat * b
    k = gray / (0.299 * r + 0.587 * g + 0.114 * b)
    return np.array([b * k, g * k, r * k], np.float32)


def _blade(img: np.ndarray, lab: np.ndarray, rng: np.random.Generator, label: int, bgr) -> None:
    h, w = lab.shape
    x, y = float(rng.uniform(0, w)), float(rng.uniform(0, h))
    angle = rng.uniform(0, math.pi)
    length = rng.uniform(0.05, 0.15) * min(w, h)
    width = int(rng.integers(2, 6))
    bend = rng.uniform(-0.4, 0.4)
    pts = []
    for t in np.linspace(0, 1, 8):
        a = angle + bend * t
        pts.append((x + math.cos(a) * length * t, y + math.sin(a) * length * t))
    p = np.array(pts, np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [p], False, bgr, width, cv2.LINE_AA)
    cv2.polylines(lab, [p], False, label, width + 1, cv2.LINE_8)


def render_alt(
    vwc_pct: float,
    *,
    seed: int,
    size: tuple[int, int] = (640, 480),
    plants: float = 0.0,
    stones: float = 0.0,
    shadows: float = 0.0,
    noise: float = 2.0,
    jpeg_quality: int = 85,
    exposure: float = 1.0,
) -> AltPhoto:
    """A photo of soil at `vwc_pct` with `plants`, `stones` and `shadows` as target fractions."""
    w, h = size
    rng = np.random.default_rng(seed)
    soil_gray = gray_for_vwc(vwc_pct)
    # A redder soil than the project's loam (hue 14 deg, not 24), saturation rising with water.
    wet = (vwc_pct - VWC_RANGE[0]) / (VWC_RANGE[1] - VWC_RANGE[0])
    base = _soil_bgr(soil_gray, 14.0, 0.46 + 0.12 * wet)
    # Log-normal grain at two scales (coarser than the project's), mean exactly 1.
    grain = 0.09 * _smooth(rng, h, w, 1.6) + 0.06 * _smooth(rng, h, w, 6.0)
    texture = np.exp(grain - grain.var() / 2).astype(np.float32)
    img = base[None, None, :] * texture[:, :, None]
    labels = np.zeros((h, w), np.uint8)

    # Gravel: dark basalt to pale limestone, hardly saturated, with a darker rim.
    while (labels == STONE).mean() < stones:
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        ax = (int(rng.uniform(3, 18)), int(rng.uniform(3, 14)))
        v = float(rng.choice([rng.uniform(50, 80), rng.uniform(150, 215)]))
        col = _soil_bgr(v, 30.0, float(rng.uniform(0.0, 0.12)))
        ang = float(rng.uniform(0, 180))
        cv2.ellipse(img, c, ax, ang, 0, 360, [float(x) for x in col], -1, cv2.LINE_AA)
        cv2.ellipse(labels, c, (ax[0] + 1, ax[1] + 1), ang, 0, 360, STONE, -1, cv2.LINE_8)

    # Grass blades (green to yellow-green) and a few straws (pale, yellow, low saturation).
    while ((labels == PLANT) | (labels == STRAW)).mean() < plants:
        if rng.random() < 0.8:
            col = _soil_bgr(rng.uniform(55, 140), rng.uniform(70, 130), rng.uniform(0.4, 0.8))
            _blade(img, labels, rng, PLANT, [float(x) for x in col])
        else:
            col = _soil_bgr(rng.uniform(150, 190), rng.uniform(40, 52), rng.uniform(0.25, 0.45))
            _blade(img, labels, rng, STRAW, [float(x) for x in col])

    # Light: exposure, a gradient across the frame, vignetting (cos^4 of the field angle).
    # The soil's grey is what the centre of the frame shows; the corners get 15 % less.
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / (0.5 * math.hypot(w, h)) ** 2
    steady = exposure * (1 + 0.06 * (xx / w - 0.5)) * (1 - 0.15 * r2)
    light = steady
    # Soft canopy shadows: 45..75 % of the light left, with a wide penumbra.
    if shadows > 0:
        blobs = _smooth(rng, h, w, min(w, h) / 10)
        cut = float(np.quantile(blobs, 1 - shadows))
        region = (blobs > cut).astype(np.float32)
        shade = cv2.GaussianBlur(region, (0, 0), 5.0)
        depth = float(rng.uniform(0.25, 0.55))
        light = light * (1 - depth * shade)
    flat = light / steady
    labels[(labels == SOIL) & (flat < LIT)] = SHADOW

    frame = img * light[:, :, None]
    frame = cv2.GaussianBlur(frame, (0, 0), 0.6)
    frame += rng.normal(0, noise, frame.shape).astype(np.float32)
    raw = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    assert ok
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return AltPhoto(frame=out, labels=labels, vwc_pct=float(vwc_pct), soil_gray=soil_gray)
