"""Path against soil in the rectified field, the robot's clearance, and the navigable cells."""

from __future__ import annotations

import math

import cv2
import numpy as np

from core.aerial.params import AerialParams


def path_mask(
    rectified: np.ndarray, params: AerialParams, field_px: tuple[int, int]
) -> tuple[np.ndarray, float]:
    """uint8 mask (255 = path) of a rectified grey field image, and the threshold used.

    Grey, Gaussian blur, light flattened, then Otsu's threshold (or the given one).
    Pixels outside the field's `field_px` (width, height) are never path.
    """
    mpp = params.mm_per_px
    grey = rectified
    if params.blur_mm > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), params.blur_mm / mpp)
    if params.flatten_mm > 0:
        grey = _flatten(grey, params.flatten_mm / mpp)
    fw, fh = field_px
    inner = grey[:fh, :fw]
    if params.threshold is None:
        threshold, _ = cv2.threshold(inner, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    else:
        threshold = float(params.threshold)
    _, white = cv2.threshold(grey, threshold, 255, cv2.THRESH_BINARY)
    white[fh:, :] = 0
    white[:, fw:] = 0
    return white, float(threshold)


def _flatten(grey: np.ndarray, radius_px: float) -> np.ndarray:
    """Grey divided by the local white level, so uneven light no longer moves the threshold."""
    h, w = grey.shape
    step = max(1, int(radius_px // 12))
    tiny = cv2.resize(grey, (max(1, w // step), max(1, h // step)), interpolation=cv2.INTER_AREA)
    k = 2 * max(1, round(radius_px / step)) + 1
    local = cv2.dilate(tiny, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    local = cv2.GaussianBlur(local, (0, 0), k / 4.0)
    local = cv2.resize(local, (w, h), interpolation=cv2.INTER_LINEAR)
    local = cv2.max(local, 1)
    return cv2.divide(grey, local, scale=220.0)


def cell_centres_px(shape: tuple[int, int], cell_px: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = shape
    xs = ((np.arange(cols) + 0.5) * cell_px - 0.5).astype(np.float32)
    ys = ((np.arange(rows) + 0.5) * cell_px - 0.5).astype(np.float32)
    return np.meshgrid(xs, ys)


def clearance_px(
    white: np.ndarray, band_px: int = 0, field_px: tuple[int, int] | None = None
) -> np.ndarray:
    """float32 distance (pixels, centre to centre) from each pixel to the nearest non-path one.

    Beyond the image counts as not path, except a band `band_px` wide all round the field
    (its first `field_px` (width, height) pixels): the tape, which the robot may overhang.
    """
    pad = 1 + max(0, band_px)
    padded = cv2.copyMakeBorder(white, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    if band_px > 0:
        fw, fh = field_px if field_px is not None else (white.shape[1], white.shape[0])
        inner = padded[pad : pad + fh, pad : pad + fw].copy()
        b = band_px
        padded[pad - b : pad + fh + b, pad - b : pad + fw + b] = 255
        padded[pad : pad + fh, pad : pad + fw] = inner
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist[pad:-pad, pad:-pad]


def centre_may_stand(clearance: np.ndarray, params: AerialParams) -> np.ndarray:
    """bool per rectified pixel: the robot's disc plus clearance fits wherever in the pixel
    its centre stands.

    The inflated-obstacle layer at the image's own resolution (what `navigable_cells`
    samples at cell centres), kept in the map so that straight legs can be checked
    finer than the cells: a segment touching only such pixels keeps the footprint on path.
    """
    # A pixel's distance is centre to centre; the edge of path lies half a pixel nearer, and
    # a point of the pixel up to half its diagonal away from its centre.
    margin_px = 0.5 + math.sqrt(0.5)
    need_mm = params.robot_mm / 2.0 + params.clearance_mm
    return (clearance - margin_px) * params.mm_per_px >= need_mm


def navigable_cells(
    white: np.ndarray,
    params: AerialParams,
    shape: tuple[int, int],
    clearance: np.ndarray | None = None,
) -> np.ndarray:
    """(rows, cols) bool: enough path in the cell and the robot's disc fits on path around it.

    The footprint is checked once for the whole image with a distance transform
    (inflation as in a costmap, `clearance_px`, passed in when already computed), then
    sampled at the cell centres.
    """
    rows, cols = shape
    mpp = params.mm_per_px
    dist = clearance_px(white) if clearance is None else clearance
    mx, my = cell_centres_px(shape, params.cell_mm / mpp)
    at_centre = cv2.remap(dist, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # A pixel's distance is centre to centre; the edge of path lies half a pixel nearer.
    fits = (at_centre - 0.5) * mpp >= params.robot_mm / 2.0 + params.clearance_mm
    fraction = cv2.resize(
        (white > 0).astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA
    )
    return fits & (fraction >= params.min_white - 1e-6) & (at_centre > 0)
