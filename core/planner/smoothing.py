"""Line of sight and smoothing: straight legs through a grid path, on the cells or a finer layer."""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np

from core.errors import PlanError
from core.grid import Cell
from core.planner.cells import as_grid


def line_cells(a: Cell, b: Cell) -> np.ndarray:
    """(N, 2) cells whose closed square the segment between the centres of a and b touches.

    The supercover of the segment: passing exactly through a cell corner includes all
    cells sharing that corner, so a clear line never grazes a blocked cell. Exact
    integer arithmetic, one numpy pass per segment.
    """
    (r0, c0), (r1, c1) = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
    if c1 < c0:
        (r0, c0), (r1, c1) = (r1, c1), (r0, c0)
    dr, dc = r1 - r0, c1 - c0
    if dc == 0:
        rr = np.arange(min(r0, r1), max(r0, r1) + 1)
        return np.stack([rr, np.full_like(rr, c0)], axis=1)
    cols = np.arange(c0, c1 + 1)
    # Column strip c spans x in [c, c+1]; the segment runs x from c0+1/2 to c1+1/2.
    # y(x) * 2dc = (2 r0 + 1) dc + (2x - 2 c0 - 1) dr, exact at the strip edges.
    den = 2 * dc

    def y_num(x2: np.ndarray) -> np.ndarray:  # x2 = 2x
        return (2 * r0 + 1) * dc + (x2 - 2 * c0 - 1) * dr

    left = np.maximum(2 * cols, 2 * c0 + 1)
    right = np.minimum(2 * cols + 2, 2 * c1 + 1)
    ya, yb = y_num(left), y_num(right)
    lo, hi = np.minimum(ya, yb), np.maximum(ya, yb)
    # Rows r whose [r, r+1] meets [lo, hi]/den: ceil(lo) - 1 <= r <= floor(hi).
    first = -((-lo) // den) - 1
    last = hi // den
    first = np.maximum(first, np.minimum(r0, r1))
    last = np.minimum(last, np.maximum(r0, r1))
    counts = last - first + 1
    col_of = np.repeat(cols, counts)
    starts = np.repeat(first, counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.stack([starts + offs, col_of], axis=1)


def line_of_sight(navigable: np.ndarray, a: Cell, b: Cell) -> bool:
    """True when the straight segment between the centres of a and b touches only free cells."""
    grid = as_grid(navigable)
    cells = line_cells(a, b)
    inside = (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < grid.shape[0])
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < grid.shape[1])
    )
    if not inside.all():
        return False
    return bool(grid[cells[:, 0], cells[:, 1]].all())


def segment_pixels(p0: tuple[float, float], p1: tuple[float, float]) -> np.ndarray:
    """(N, 2) pixels (row, col) whose closed unit square the segment p0 -> p1 touches.

    Points are (row, col) in pixel units, pixel (i, j) being the square
    [i, i + 1] x [j, j + 1]. The supercover for any real end points: a segment along a
    pixel edge or through a corner includes the pixels on both sides (a hair's breadth,
    1e-9 px, is added so rounding never drops one). One numpy pass per segment.
    """
    eps = 1e-9
    (y0, x0), (y1, x1) = (float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1]))
    if x1 < x0:
        (y0, x0), (y1, x1) = (y1, x1), (y0, x0)
    if x1 - x0 < eps:
        rr = np.arange(math.floor(min(y0, y1) - eps), math.floor(max(y0, y1) + eps) + 1)
        cc = np.arange(math.floor(x0 - eps), math.floor(x1 + eps) + 1)
        grid_r, grid_c = np.meshgrid(rr, cc, indexing="ij")
        return np.stack([grid_r.ravel(), grid_c.ravel()], axis=1)
    cols = np.arange(math.floor(x0 - eps), math.floor(x1 + eps) + 1)
    slope = (y1 - y0) / (x1 - x0)
    left = np.clip(cols.astype(float), x0, x1)
    right = np.clip(cols + 1.0, x0, x1)
    ya, yb = y0 + (left - x0) * slope, y0 + (right - x0) * slope
    first = np.floor(np.minimum(ya, yb) - eps).astype(np.int64)
    last = np.floor(np.maximum(ya, yb) + eps).astype(np.int64)
    counts = last - first + 1
    col_of = np.repeat(cols, counts)
    starts = np.repeat(first, counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.stack([starts + offs, col_of], axis=1)


def fine_line_of_sight(fine: np.ndarray, per_cell: float, a: Cell, b: Cell) -> bool:
    """True when the segment between the centres of cells a and b crosses only free pixels.

    `fine` is a boolean layer `per_cell` times finer than the cells (cell (r, c) covers
    pixels [r, r + 1) x [c, c + 1) times `per_cell`). Every pixel the segment's supercover
    touches must be free, except within one pixel of either end: the end points are cell
    centres the cell grid already admits (its test there is interpolated between the
    pixels around the centre, which need not all pass on their own).
    """
    pa = ((a[0] + 0.5) * per_cell, (a[1] + 0.5) * per_cell)
    pb = ((b[0] + 0.5) * per_cell, (b[1] + 0.5) * per_cell)
    length = math.hypot(pb[0] - pa[0], pb[1] - pa[1])
    if length <= 2.0:
        t0 = t1 = 0.5
    else:
        t0, t1 = 1.0 / length, 1.0 - 1.0 / length
    q0 = (pa[0] + t0 * (pb[0] - pa[0]), pa[1] + t0 * (pb[1] - pa[1]))
    q1 = (pa[0] + t1 * (pb[0] - pa[0]), pa[1] + t1 * (pb[1] - pa[1]))
    px = segment_pixels(q0, q1)
    rows, cols = fine.shape
    if not (
        (px[:, 0] >= 0).all()
        and (px[:, 0] < rows).all()
        and (px[:, 1] >= 0).all()
        and (px[:, 1] < cols).all()
    ):
        return False
    return bool(fine[px[:, 0], px[:, 1]].all())


def smooth_path(
    path: Sequence[Cell],
    navigable: np.ndarray,
    *,
    fine: np.ndarray | None = None,
    fine_per_cell: float | None = None,
) -> list[Cell]:
    """Waypoints of `path` joined by straight lines that keep the robot's centre where it may be.

    From each waypoint it jumps to a far later cell of the path still in line of sight:
    the goal when it is visible, else the end of a galloping then bisecting search, so
    a long path costs O(log n) sight tests per waypoint. Line of sight is tested on
    `fine` (a boolean layer `fine_per_cell` times finer than the cells, e.g. the map's
    "robot centre may stand here" pixels) when given, else with the supercover of the
    segment on the cell grid (already inflated by the robot's footprint). The result
    starts and ends where `path` does; consecutive waypoints may be several cells apart,
    and a waypoint's next cell on the path is always accepted (it is a grid step).
    """
    grid = as_grid(navigable)
    pts = [(int(r), int(c)) for r, c in path]
    last = len(pts) - 1
    if last <= 1:
        return pts
    sight: Callable[[Cell, Cell], bool]
    if fine is not None:
        if fine_per_cell is None or not fine_per_cell > 0:
            raise PlanError("a fine layer needs its pixels per cell")
        sight = functools.partial(fine_line_of_sight, as_grid(fine), float(fine_per_cell))
    else:
        sight = functools.partial(line_of_sight, grid)
    out = [pts[0]]
    i = 0
    while i < last:
        if sight(pts[i], pts[last]):
            out.append(pts[last])
            break
        # pts[lo] is in sight (the next cell always is); pts[hi] is not.
        lo, hi, step = i + 1, last, 1
        while lo + step < hi:
            if not sight(pts[i], pts[lo + step]):
                hi = lo + step
                break
            lo += step
            step *= 2
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if sight(pts[i], pts[mid]):
                lo = mid
            else:
                hi = mid
        out.append(pts[lo])
        i = lo
    return out


def _segment_interior_cells(a: Cell, b: Cell) -> list[Cell]:
    """The cells the open segment between two cell centres passes through, in order."""
    (r0, c0), (r1, c1) = a, b
    y0, x0, y1, x1 = r0 + 0.5, c0 + 0.5, r1 + 0.5, c1 + 0.5
    ts = [0.0, 1.0]
    if x1 != x0:
        k = np.arange(math.ceil(min(x0, x1)), math.floor(max(x0, x1)) + 1)
        ts.extend(((k - x0) / (x1 - x0)).tolist())
    if y1 != y0:
        k = np.arange(math.ceil(min(y0, y1)), math.floor(max(y0, y1)) + 1)
        ts.extend(((k - y0) / (y1 - y0)).tolist())
    t = np.unique(np.clip(ts, 0.0, 1.0))
    mid = (t[:-1] + t[1:]) / 2 if len(t) > 1 else t
    rows = np.floor(y0 + mid * (y1 - y0)).astype(int)
    cols = np.floor(x0 + mid * (x1 - x0)).astype(int)
    return list(zip(rows.tolist(), cols.tolist(), strict=True))


def trace(waypoints: Sequence[Cell]) -> list[Cell]:
    """The cells the polyline through `waypoints` passes through, in driving order (to draw it).

    A thin line: consecutive cells are 8-neighbours. (Clearance is checked with the
    thicker supercover of `line_cells`, not with this.)
    """
    pts = [(int(r), int(c)) for r, c in waypoints]
    if len(pts) < 2:
        return pts
    out: list[Cell] = [pts[0]]
    for a, b in itertools.pairwise(pts):
        for cell in _segment_interior_cells(a, b):
            if cell != out[-1]:
                out.append(cell)
    return out
