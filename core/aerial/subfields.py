"""The soil regions of the rectified field as subfields, numbered in reading order."""

from __future__ import annotations

import math

import cv2
import numpy as np

from core.aerial.navigable import cell_centres_px
from core.aerial.params import AerialParams
from core.grid import Cell, Subfield


def find_subfields(
    white: np.ndarray, navigable: np.ndarray, params: AerialParams, field_px: tuple[int, int]
) -> tuple[np.ndarray, tuple[Subfield, ...]]:
    """Per-cell soil labels and the subfields: connected soil regions bigger than a footprint.

    A cell belongs to the subfield that covers more than half of it.
    """
    rows, cols = navigable.shape
    mpp = params.mm_per_px
    fw, fh = field_px
    soil_px = np.zeros_like(white)
    soil_px[:fh, :fw] = cv2.bitwise_not(white[:fh, :fw])
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(soil_px, connectivity=8)
    min_area_mm2 = max(math.pi * (params.robot_mm / 2.0) ** 2, params.cell_mm**2)
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] * mpp * mpp >= min_area_mm2]
    # Centroids in cell units: cell (r, c) has its centre at (r, c).
    cent = {
        k: (
            (centroids[k, 1] + 0.5) * mpp / params.cell_mm - 0.5,
            (centroids[k, 0] + 0.5) * mpp / params.cell_mm - 0.5,
        )
        for k in keep
    }
    ordered = _reading_order(keep, cent, max(1.0, params.robot_mm / params.cell_mm))

    soil = np.zeros((rows, cols), np.int16)
    best = np.zeros((rows, cols), np.float32)
    for new, k in enumerate(ordered, start=1):
        frac = cv2.resize(
            (labels == k).astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA
        )
        take = (frac > 0.5) & (frac > best)
        soil[take] = new
        best = np.maximum(best, frac)

    cell_px = params.cell_mm / mpp
    mx, my = cell_centres_px((rows, cols), cell_px)
    nav_r, nav_c = np.nonzero(navigable)
    px, py = mx[nav_r, nav_c], my[nav_r, nav_c]
    margin = math.ceil(params.robot_mm / mpp + 0.5 + cell_px) + 1
    subfields = []
    for new, k in enumerate(ordered, start=1):
        # Viewpoints: navigable cell centres within one robot diameter of this soil,
        # measured on a distance transform of the region's neighbourhood only.
        x, y, bw, bh = (int(v) for v in stats[k, :4])
        x0, y0 = max(0, x - margin), max(0, y - margin)
        x1, y1 = min(white.shape[1], x + bw + margin), min(white.shape[0], y + bh + margin)
        sel = (px >= x0) & (px <= x1 - 1) & (py >= y0) & (py <= y1 - 1)
        views: tuple[Cell, ...] = ()
        if np.any(sel):
            crop = (labels[y0:y1, x0:x1] != k).astype(np.uint8)
            dist = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            d = cv2.remap(
                dist,
                (px[sel] - x0).reshape(1, -1).astype(np.float32),
                (py[sel] - y0).reshape(1, -1).astype(np.float32),
                cv2.INTER_LINEAR,
            ).ravel()
            near = d - 0.5 <= params.robot_mm / mpp
            views = tuple(
                (int(r), int(c)) for r, c in zip(nav_r[sel][near], nav_c[sel][near], strict=True)
            )
        subfields.append(
            Subfield(
                id=f"S{new}",
                cells=np.argwhere(soil == new).astype(np.int64),
                centroid=(float(cent[k][0]), float(cent[k][1])),
                viewpoints=views,
            )
        )
    return soil, tuple(subfields)


def _reading_order(
    keys: list[int], centroid: dict[int, tuple[float, float]], line_cells: float
) -> list[int]:
    """Top to bottom in lines (within `line_cells` rows of a line's first), left to right."""
    by_row = sorted(keys, key=lambda k: centroid[k])
    lines: list[list[int]] = []
    for k in by_row:
        if lines and centroid[k][0] - centroid[lines[-1][0]][0] <= line_cells:
            lines[-1].append(k)
        else:
            lines.append([k])
    return [k for line in lines for k in sorted(line, key=lambda k: centroid[k][1])]
