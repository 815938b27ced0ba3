"""The tape's width, measured across the field's edges in the photo."""

from __future__ import annotations

import cv2
import numpy as np

from core.aerial.quad import MIN_CONTRAST

# Tape profiles: this far out from the field's edge, in steps of this, per side this many.
_TAPE_SEARCH_MM = 200.0
_TAPE_STEP_MM = 1.0
_TAPE_PROFILES = 64


def measure_tape_mm(
    value: np.ndarray, corners: np.ndarray, field_mm: tuple[float, float]
) -> float | None:
    """The width of the dark tape outside the field's edge, in field mm (None: not seen).

    `value` is the photo's brightest channel and `corners` the field's inner corners in
    its pixels (top-left first, clockwise). Along each side, brightness profiles run out
    from the inner edge through the tape onto the ground beyond; the tape's outer edge is
    where a profile crosses halfway between the tape and the ground, as the inner edge
    was found. Each side's width is the median over its profiles (clutter against the
    tape widens a few), and the narrowest side's is the tape's.
    """
    w, h = field_mm
    rect = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    to_px = cv2.getPerspectiveTransform(rect, np.asarray(corners, np.float32))
    s = np.arange(0.0, _TAPE_SEARCH_MM + 1e-9, _TAPE_STEP_MM)
    u = np.linspace(0.1, 0.9, _TAPE_PROFILES)
    sides = (
        (np.stack([u * w, 0 * u], 1), (0.0, -1.0)),
        (np.stack([0 * u + w, u * h], 1), (1.0, 0.0)),
        (np.stack([u * w, 0 * u + h], 1), (0.0, 1.0)),
        (np.stack([0 * u, u * h], 1), (-1.0, 0.0)),
    )
    img = value.astype(np.float32)
    widths = []
    for base, out in sides:
        pts = base[:, None, :] + s[None, :, None] * np.array(out)[None, None, :]
        px = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), to_px).reshape(len(u), len(s), 2)
        prof = cv2.remap(
            img,
            px[..., 0].astype(np.float32),
            px[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1.0,
        )
        side = _tape_widths(prof)
        if len(side) >= _TAPE_PROFILES // 4:
            widths.append(float(np.median(side)))
    return min(widths) if widths else None


def _tape_widths(prof: np.ndarray) -> np.ndarray:
    """Where each profile (tape first, from the field's edge at 0) turns bright again, mm."""
    lo = np.percentile(prof, 10, axis=1)
    hi = np.percentile(prof, 90, axis=1)
    mid = (lo + hi) / 2.0
    below = prof < mid[:, None]
    seen = np.maximum.accumulate(below, axis=1)
    crossing = seen & ~below
    j = np.argmax(crossing, axis=1)
    start = np.argmax(below, axis=1)
    ok = (
        crossing.any(axis=1)
        & (hi - lo >= MIN_CONTRAST)
        & (start * _TAPE_STEP_MM <= 10.0)
        & (prof.min(axis=1) >= 0.0)
        & (j > 0)
    )
    rows = np.flatnonzero(ok)
    j = j[rows]
    v0, v1 = prof[rows, j - 1], prof[rows, j]
    frac = (mid[rows] - v0) / np.maximum(v1 - v0, 1e-6)
    return (j - 1 + np.clip(frac, 0.0, 1.0)) * _TAPE_STEP_MM
