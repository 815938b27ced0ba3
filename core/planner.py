"""Shortest paths on the navigable grid: BFS distance fields, paths, trips and smoothing.

The paper runs Dijkstra on unit costs, which is breadth-first search. Here the search
advances one whole frontier per step with numpy index arrays, so the work is
proportional to the cells reached and no Python code runs per cell; a frontier moving
down a straight walled corridor is advanced to the corridor's end in one step.

Moves: 4-connectivity (N, S, W, E) or 8-connectivity, where a diagonal step is allowed
only when both orthogonal cells beside it are navigable too (no corner cutting: the
robot's disc would clip the corner otherwise).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from core.errors import PlanError
from core.grid import Cell, Clearance, FieldMap, Pinch
from core.motion import Command, path_to_commands

# Direction k is (dr, dc); orthogonal first. Bit 0 of a cell's BFS state byte means
# "navigable and not reached yet"; bit k-3 (k = 4..7) means "and the diagonal step
# into this cell along direction k does not cut a corner". Reaching a cell zeroes it.
_DIRS: tuple[tuple[int, int], ...] = (
    (-1, 0),
    (1, 0),
    (0, -1),
    (0, 1),
    (-1, -1),
    (-1, 1),
    (1, -1),
    (1, 1),
)
# Below this many frontier cells one batched step (fewer numpy calls) beats a step
# per direction; above it the per-direction steps avoid a de-duplication pass.
_SMALL_FRONTIER = 512


class UnreachableError(PlanError):
    """A goal no route from the start reaches; `pinch` says where the way is too narrow."""

    def __init__(
        self,
        what: str,
        start: Cell,
        pinch: Pinch | None = None,
        clearance: Clearance | None = None,
        cell_mm: float = 0.0,
        field_mm: tuple[float, float] | None = None,
    ) -> None:
        self.what, self.start, self.pinch = what, start, pinch
        self.clearance, self.cell_mm, self.field_mm = clearance, cell_mm, field_mm
        super().__init__(self.describe())

    def describe(self, *, options: bool = False) -> str:
        """The message; with `options` the robot's settings named as command-line options."""
        from core.pinch import unreachable_reason  # it searches with this module

        head = f"{self.what} cannot be reached from start {_fmt(self.start)}"
        if self.clearance is None:
            return head
        why = unreachable_reason(
            self.pinch, self.clearance, self.cell_mm, options=options, field_mm=self.field_mm
        )
        return f"{head}: {why}"


def _unreachable(
    fmap: FieldMap,
    what: str,
    start: Cell,
    from_start: np.ndarray,
    goals: Sequence[Cell],
    connectivity: int,
) -> UnreachableError:
    """The error for goals not reached from `start`, saying where the path is too narrow."""
    from core.pinch import narrowest_between

    if fmap.clearance is None or fmap.clearance.mm.shape != getattr(fmap.free_fine, "shape", None):
        return UnreachableError(what, start)
    grid = _as_grid(fmap.navigable)
    goals = [g for g in goals if _in_bounds(grid, g)]
    pinch = narrowest_between(
        grid, fmap.clearance, fmap.cell_mm, from_start >= 0, goals, connectivity, fmap.field_mm
    )
    return UnreachableError(what, start, pinch, fmap.clearance, fmap.cell_mm, fmap.field_mm)


def _check_connectivity(connectivity: int) -> int:
    if connectivity not in (4, 8):
        raise PlanError(f"connectivity must be 4 or 8, not {connectivity}")
    return connectivity


def _as_grid(navigable: np.ndarray) -> np.ndarray:
    grid = np.asarray(navigable)
    if grid.ndim != 2:
        raise PlanError(f"the navigable grid must be 2-D, not of shape {grid.shape}")
    return grid.astype(bool, copy=False)


def _fmt(cell: Cell) -> str:
    return f"({cell[0]}, {cell[1]})"


def _in_bounds(grid: np.ndarray, cell: Cell) -> bool:
    return 0 <= cell[0] < grid.shape[0] and 0 <= cell[1] < grid.shape[1]


def _check_cell(grid: np.ndarray, cell: Cell, what: str) -> Cell:
    try:
        r, c = int(cell[0]), int(cell[1])
    except (TypeError, ValueError, IndexError):
        raise PlanError(f"{what} {cell!r} is not a (row, col) cell") from None
    if not _in_bounds(grid, (r, c)):
        raise PlanError(
            f"{what} {_fmt((r, c))} is off the grid ({grid.shape[0]} rows x {grid.shape[1]} cols)"
        )
    return (r, c)


def _check_free(grid: np.ndarray, cell: Cell, what: str) -> Cell:
    cell = _check_cell(grid, cell, what)
    if not grid[cell]:
        raise PlanError(f"{what} {_fmt(cell)} is not navigable (soil, or too close to it)")
    return cell


@dataclass(frozen=True)
class _Padded:
    """A grid framed by one blocked cell on every side, so flat neighbours never wrap."""

    state: np.ndarray
    """Flat uint8 BFS state template (see `_DIRS`); copied for every search."""
    width: int
    offsets: np.ndarray
    """Flat index offset of each direction in `_DIRS` (only the first 4 when 4-connected)."""
    masks: np.ndarray
    """State bits a target cell must have for the step along each direction."""

    def flat(self, cell: Cell) -> int:
        return (cell[0] + 1) * self.width + cell[1] + 1

    def unpad(self, flat_values: np.ndarray) -> np.ndarray:
        return flat_values.reshape(-1, self.width)[1:-1, 1:-1]


def _pad(grid: np.ndarray, connectivity: int) -> _Padded:
    rows, cols = grid.shape
    width = cols + 2
    ndirs = 8 if connectivity == 8 else 4
    free = np.zeros((rows + 2, width), bool)
    free[1:-1, 1:-1] = grid
    state = free.view(np.uint8).copy()
    masks = np.ones(ndirs, np.uint8)
    if connectivity == 8:
        masks[4:] = 1 << np.arange(1, 5)
        # In bands of rows so the temporaries stay in cache.
        band = 256
        ok = np.empty((band, cols), bool)
        for r0 in range(0, rows, band):
            r1 = min(rows, r0 + band)
            inner = state[1 + r0 : 1 + r1, 1:-1]
            t = ok[: r1 - r0]
            for k in range(4, 8):
                dr, dc = _DIRS[k]
                # The diagonal step (dr, dc) into (r, c) comes from (r-dr, c-dc) and
                # passes beside (r-dr, c) and (r, c-dc): both must be free, and (r, c).
                side_a = free[1 + r0 - dr : 1 + r1 - dr, 1:-1]
                side_b = free[1 + r0 : 1 + r1, 1 - dc : cols + 1 - dc]
                np.logical_and(side_a, side_b, out=t)
                t &= grid[r0:r1]
                t8 = t.view(np.uint8)
                np.left_shift(t8, k - 3, out=t8)
                inner |= t8
    offsets = np.array([dr * width + dc for dr, dc in _DIRS[:ndirs]], np.intp)
    return _Padded(state.ravel(), width, offsets, masks)


def _bfs(padded: _Padded, sources: np.ndarray) -> np.ndarray:
    """Flat int32 distances (padded layout) from the flat `sources`; -1 where unreachable."""
    state = padded.state.copy()
    dist = np.full(state.size, -1, np.int32)
    front = np.unique(np.asarray(sources, np.intp))
    state[front] = 0
    dist[front] = 0
    offsets, masks = padded.offsets, padded.masks
    pairs = list(zip(offsets.tolist(), masks.tolist(), strict=True))
    corridor = _Corridor(padded)
    prev = front
    d = 0
    while front.size:
        d += 1
        if front.size < _SMALL_FRONTIER:
            # One gather for all directions; duplicates (a cell reached from two
            # frontier cells) are dropped by writing a distinct negative tag per
            # candidate into `dist` and keeping the ones whose tag survived. `dist` is
            # written for these cells anyway, so no other array is touched.
            cand = (front[:, None] + offsets).ravel()
            ok = (state[cand].reshape(-1, offsets.size) & masks) != 0
            cand = cand[ok.ravel()]
            if cand.size > 1:
                tag = np.arange(-2, -2 - cand.size, -1, dtype=np.int32)
                dist[cand] = tag
                cand = cand[dist[cand] == tag]
            state[cand] = 0
            prev, front = front, cand
        else:
            # Marking each direction's cells reached before the next direction looks
            # keeps the new frontier free of duplicates without a separate pass.
            parts = []
            for off, mask in pairs:
                cand = front + off
                cand = cand[(state[cand] & mask) != 0]
                state[cand] = 0
                parts.append(cand)
            prev, front = front, np.concatenate(parts)
        dist[front] = d
        if 0 < front.size == prev.size and front.size <= _CORRIDOR_FRONTIER:
            jumped = corridor.jump(front, prev, state, dist, d)
            if jumped:
                d += jumped
                prev, front = front + (jumped - 1) * corridor.step, front + jumped * corridor.step
    return dist


# A frontier this small that moved by one whole step is checked for a straight corridor.
_CORRIDOR_FRONTIER = 256


class _Corridor:
    """Skips BFS layers along straight corridors of constant cross-section.

    When the whole frontier F is the previous one moved by one grid step v, and around F
    the only navigable cells are F - v, F and F + v (walls on both sides), then the next
    layers are F + v, F + 2v, ... for as long as the navigable pattern around F repeats
    along v and the cells ahead are unreached: each layer's only unreached neighbours
    are the next copy, reachable by the same moves. Those layers are written in one
    vectorised step instead of one numpy round per layer; the result is identical.
    """

    def __init__(self, padded: _Padded) -> None:
        self._padded = padded
        self._free: np.ndarray | None = None
        self._ring = np.array(
            [dr * padded.width + dc for dr in (-1, 0, 1) for dc in (-1, 0, 1)], np.intp
        )
        self._steps = {int(o): k for k, o in enumerate(padded.offsets.tolist())}
        self.step = 0

    def _free_cells(self) -> np.ndarray:
        if self._free is None:
            self._free = (self._padded.state & 1).astype(bool)
        return self._free

    def jump(
        self, front: np.ndarray, prev: np.ndarray, state: np.ndarray, dist: np.ndarray, d: int
    ) -> int:
        """Layers written beyond layer d (the frontier `front`); 0 when not a corridor."""
        f, p = np.sort(front), np.sort(prev)
        v = int(f[0] - p[0])
        if v not in self._steps or not np.array_equal(f - p, np.full(f.size, v)):
            return 0
        free = self._free_cells()
        width = self._padded.width
        k = self._steps[v]
        dr, dc = _DIRS[k]
        if dr and dc and not (free[f + dr * width].all() and free[f + dc].all()):
            return 0  # a diagonal translation needs its side cells free to repeat
        around = np.unique((f[:, None] + self._ring).ravel())
        pattern = free[around]
        strip = np.concatenate([f - v, f, f + v])
        if not np.isin(around[pattern], strip).all():
            return 0  # a side opening: the BFS would spread, not translate
        # How far the pattern can be moved before leaving the padded array.
        n = free.size
        room = (n - 1 - int(around[-1])) // v if v > 0 else int(around[0]) // -v
        side = ~np.isin(around, f)  # cells around F that are not F itself
        length, chunk = 0, 64
        while length < room:
            js = np.arange(length + 1, min(length + chunk, room) + 1, dtype=np.intp)
            shifted = around[None, :] + js[:, None] * v
            # Same navigable pattern, and the cells where F lands not reached yet.
            good = free[shifted] == pattern
            good[:, ~side] &= (state[shifted[:, ~side]] & 1) != 0
            bad = np.flatnonzero(~good.all(axis=1))
            if bad.size:
                length += int(bad[0])
                break
            length = int(js[-1])
            chunk = min(chunk * 2, 1024)
        if length == 0:
            return 0
        js = np.arange(1, length + 1, dtype=np.intp)
        cells = f[None, :] + js[:, None] * v
        state[cells] = 0
        dist[cells] = d + js[:, None]
        self.step = v
        return length


def distance_field(navigable: np.ndarray, start: Cell, connectivity: int = 8) -> np.ndarray:
    """BFS distances in moves from `start` to every cell (int32, -1 where unreachable).

    The result is a (rows, cols) view into a slightly larger buffer (no copy is made).

    Raises PlanError when `start` is off the grid or not navigable.
    """
    grid = _as_grid(navigable)
    _check_connectivity(connectivity)
    start = _check_free(grid, start, "start")
    padded = _pad(grid, connectivity)
    return padded.unpad(_bfs(padded, np.array([padded.flat(start)])))


def multi_distance_field(
    navigable: np.ndarray, sources: Sequence[Cell], connectivity: int = 8
) -> np.ndarray:
    """BFS distances from the nearest of several navigable `sources` (-1 where unreachable)."""
    grid = _as_grid(navigable)
    _check_connectivity(connectivity)
    if not sources:
        raise PlanError("no source cells given")
    cells = [_check_free(grid, s, "source") for s in sources]
    padded = _pad(grid, connectivity)
    flat = np.array([padded.flat(c) for c in cells], np.intp)
    return padded.unpad(_bfs(padded, flat))


def _heading_dir(heading_deg: float | None) -> int | None:
    """The direction index a heading points along, if it is one of the 8 grid directions."""
    if heading_deg is None:
        return None
    for k, (dr, dc) in enumerate(_DIRS):
        h = math.degrees(math.atan2(-dr, dc))
        if abs(math.remainder(heading_deg - h, 360.0)) < 1e-6:
            return k
    return None


def _fewest_turns(
    grid: np.ndarray,
    start: Cell,
    goal: Cell,
    from_start: np.ndarray,
    connectivity: int,
    heading_deg: float | None,
) -> list[Cell]:
    """Among all shortest paths start -> goal, one with the fewest changes of direction.

    Dynamic programme over the cells lying on some shortest path (distance from start
    plus distance to goal equals the length), one BFS layer at a time, with state
    (cell, direction of arrival). Ties go to the lowest direction index, so it is
    deterministic. A first step along `heading_deg` counts as no turn.
    """
    total = int(from_start[goal])
    if total == 0:
        return [start]
    to_goal = distance_field(grid, goal, connectivity)
    on_route = (from_start >= 0) & (to_goal >= 0) & (from_start + to_goal == total)
    ndirs = 8 if connectivity == 8 else 4
    rows, cols = grid.shape
    width = cols + 2
    # Flat indices into the grid framed by one blocked cell, so neighbours never wrap.
    free = np.zeros((rows + 2, width), bool)
    free[1:-1, 1:-1] = grid
    free_flat = free.ravel()
    offs = np.array([dr * width + dc for dr, dc in _DIRS[:ndirs]], np.intp)
    side_r = np.array([dr * width for dr, _ in _DIRS[4:ndirs]], np.intp)
    side_c = np.array([dc for _, dc in _DIRS[4:ndirs]], np.intp)
    # The route's cells grouped by distance from the start; within a layer in increasing
    # flat order (argwhere is row-major and the sort stable), so a layer is searchable.
    route = np.argwhere(on_route)
    route_d = from_start[route[:, 0], route[:, 1]]
    order = np.argsort(route_d, kind="stable")
    flat = ((route[order, 0] + 1) * width + route[order, 1] + 1).astype(np.intp)
    bounds = np.searchsorted(route_d[order], np.arange(total + 2))
    del route, route_d, order
    hdir = _heading_dir(heading_deg)
    prev_cost = np.zeros((1, ndirs), np.int32)
    if hdir is not None:
        prev_cost[:] = 1
        prev_cost[0, hdir] = 0
    kk = np.arange(ndirs, dtype=np.int8)
    choices: list[np.ndarray] = []
    big = np.int32(1 << 20)
    prev = flat[bounds[0] : bounds[1]]
    for d in range(1, total + 1):
        cells = flat[bounds[d] : bounds[d + 1]]
        # Arriving along k comes from cells - offs[k]: a step of a shortest path when that
        # cell is in the previous layer, and, for a diagonal, neither side cell is blocked.
        src = cells[:, None] - offs
        pos = np.minimum(np.searchsorted(prev, src), len(prev) - 1)
        ok = prev[pos] == src
        if ndirs == 8:
            ok[:, 4:] &= free_flat[cells[:, None] - side_r] & free_flat[cells[:, None] - side_c]
        j = np.where(ok, pos, 0)
        prev_best = prev_cost.min(axis=1)
        prev_arg = prev_cost.argmin(axis=1).astype(np.int8)
        straight = prev_cost[j, kk]
        turned = prev_best[j] + 1
        keep = straight <= turned
        prev_cost = np.where(ok, np.where(keep, straight, turned), big).astype(np.int32)
        choices.append(np.where(keep, kk, prev_arg[j]))
        prev = cells
    # Walk back from the goal's best arrival direction.
    here = (goal[0] + 1) * width + goal[1] + 1
    k = int(np.argmin(prev_cost[int(np.searchsorted(prev, here))]))
    path = [goal]
    for d in range(total, 0, -1):
        i = int(np.searchsorted(flat[bounds[d] : bounds[d + 1]], here))
        prev_k = int(choices[d - 1][i, k])
        here -= int(offs[k])
        path.append((here // width - 1, here % width - 1))
        k = prev_k
    path.reverse()
    return path


def _path_from_field(
    grid: np.ndarray,
    start: Cell,
    goal: Cell,
    from_start: np.ndarray,
    connectivity: int,
    heading_deg: float | None,
) -> list[Cell]:
    if from_start[goal] < 0:
        raise PlanError(f"goal {_fmt(goal)} cannot be reached from start {_fmt(start)}")
    return _fewest_turns(grid, start, goal, from_start, connectivity, heading_deg)


def shortest_path(
    navigable: np.ndarray,
    start: Cell,
    goal: Cell,
    connectivity: int = 8,
    *,
    heading_deg: float | None = None,
) -> list[Cell]:
    """A shortest path of cells from `start` to `goal`, both included.

    Of all shortest paths it returns one with the fewest changes of direction (a first
    step along `heading_deg`, when given, counts as straight on); deterministic.
    Raises PlanError saying what is wrong: start or goal off the grid, not navigable,
    or the goal unreachable.
    """
    grid = _as_grid(navigable)
    _check_connectivity(connectivity)
    start = _check_cell(grid, start, "start")
    goal = _check_cell(grid, goal, "goal")
    start = _check_free(grid, start, "start")
    goal = _check_free(grid, goal, "goal")
    from_start = distance_field(grid, start, connectivity)
    return _path_from_field(grid, start, goal, from_start, connectivity, heading_deg)


def path_moves(path: Sequence[Cell]) -> int:
    """Grid moves along a contiguous path (its cells minus one)."""
    return max(len(path) - 1, 0)


def path_length_cells(path: Sequence[Cell]) -> float:
    """Euclidean length of a path's polyline through the cell centres, in cells."""
    if len(path) < 2:
        return 0.0
    p = np.asarray(path, float)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


# -- line of sight and smoothing ---------------------------------------------------------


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
    grid = _as_grid(navigable)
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
    grid = _as_grid(navigable)
    pts = [(int(r), int(c)) for r, c in path]
    last = len(pts) - 1
    if last <= 1:
        return pts
    sight: Callable[[Cell, Cell], bool]
    if fine is not None:
        if fine_per_cell is None or not fine_per_cell > 0:
            raise PlanError("a fine layer needs its pixels per cell")
        sight = functools.partial(fine_line_of_sight, _as_grid(fine), float(fine_per_cell))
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


# -- trips over several subfields ---------------------------------------------------------


def order_trip(
    navigable: np.ndarray,
    start: Cell,
    targets: Mapping[str, Sequence[Cell]],
    connectivity: int = 8,
    *,
    return_to: Cell | None = None,
) -> list[tuple[str, Cell]]:
    """An order of the subfields, and one viewpoint of each, minimising the total moves.

    `targets` maps a subfield id to its candidate viewpoints. Exact (Held-Karp over
    subsets, every candidate) for up to 8 subfields; beyond, nearest neighbour then 2-opt
    with the best viewpoint per subfield for the order. One BFS per candidate gives
    all the distances. With `return_to` the way back there counts too. Deterministic:
    ties go to the earlier subfield (mapping order) and the earlier viewpoint.
    Raises PlanError naming a subfield none of whose viewpoints can be reached.
    """
    grid = _as_grid(navigable)
    _check_connectivity(connectivity)
    start = _check_free(grid, start, "start")
    ids = list(targets)
    if not ids:
        return []
    padded = _pad(grid, connectivity)
    from_start = padded.unpad(_bfs(padded, np.array([padded.flat(start)])))
    cand: list[Cell] = []
    group: list[int] = []
    for g, sid in enumerate(ids):
        found = False
        for v in targets[sid]:
            v = _check_cell(grid, v, f"viewpoint of {sid}")
            if from_start[v] >= 0:
                cand.append(v)
                group.append(g)
                found = True
        if not found:
            raise PlanError(f"subfield {sid} cannot be reached from start {_fmt(start)}")
    unique = list(dict.fromkeys(cand))
    fields = {c: padded.unpad(_bfs(padded, np.array([padded.flat(c)]))) for c in unique}
    rr = np.array([c[0] for c in cand])
    cc = np.array([c[1] for c in cand])
    dm = np.stack([fields[c][rr, cc] for c in cand]).astype(np.int64)  # dm[i, j]: i -> j
    start_d = from_start[rr, cc].astype(np.int64)
    end_d = None
    if return_to is not None:
        home = _check_free(grid, return_to, "return cell")
        if from_start[home] < 0:
            raise PlanError(f"return cell {_fmt(home)} cannot be reached from {_fmt(start)}")
        end_d = np.array([fields[c][home] for c in cand], np.int64)
    groups = np.array(group)
    if len(ids) <= 8:
        order = _held_karp(len(ids), groups, start_d, dm, end_d)
    else:
        order = _two_opt_trip(len(ids), groups, start_d, dm, end_d)
    return [(ids[group[i]], cand[i]) for i in order]


def _held_karp(
    m: int, groups: np.ndarray, start_d: np.ndarray, dm: np.ndarray, end_d: np.ndarray | None
) -> list[int]:
    """Exact: best[mask][i] = cheapest walk from start covering subfields `mask`, ending at i."""
    n = len(groups)
    inf = np.int64(1) << 50
    best = np.full((1 << m, n), inf, np.int64)
    back = np.full((1 << m, n), -1, np.int64)
    bits = np.int64(1) << groups
    first = bits
    best[first, np.arange(n)] = start_d
    members = [np.flatnonzero(groups == g) for g in range(m)]
    for mask in range(1, 1 << m):
        row = best[mask]
        if row.min() >= inf:
            continue
        for g in range(m):
            if mask >> g & 1:
                continue
            nxt = mask | (1 << g)
            js = members[g]
            # total[i, j] = best[mask, i] + dm[i, j]; argmin over i keeps the earliest.
            total = row[:, None] + dm[:, js]
            arg = total.argmin(axis=0)
            val = total[arg, np.arange(len(js))]
            better = val < best[nxt, js]
            best[nxt, js[better]] = val[better]
            back[nxt, js[better]] = arg[better]
    full = (1 << m) - 1
    final = best[full] + (end_d if end_d is not None else 0)
    i = int(np.argmin(final))
    order = [i]
    mask = full
    while True:
        j = int(back[mask, i])
        if j < 0:
            break
        mask &= ~(1 << int(groups[i]))
        order.append(j)
        i = j
    order.reverse()
    return order


def _best_viewpoints(
    seq: Sequence[int],
    members: list[np.ndarray],
    start_d: np.ndarray,
    dm: np.ndarray,
    end_d: np.ndarray | None,
) -> tuple[int, list[int]]:
    """For a fixed order of subfields, the best viewpoint of each (a layered shortest path)."""
    cost = start_d[members[seq[0]]].copy()
    backs = []
    for a, b in itertools.pairwise(seq):
        total = cost[:, None] + dm[np.ix_(members[a], members[b])]
        arg = total.argmin(axis=0)
        backs.append(arg)
        cost = total[arg, np.arange(total.shape[1])]
    if end_d is not None:
        cost = cost + end_d[members[seq[-1]]]
    k = int(np.argmin(cost))
    picks = [k]
    for arg in reversed(backs):
        k = int(arg[k])
        picks.append(k)
    picks.reverse()
    return int(cost.min()), [int(members[g][p]) for g, p in zip(seq, picks, strict=True)]


def _two_opt_trip(
    m: int, groups: np.ndarray, start_d: np.ndarray, dm: np.ndarray, end_d: np.ndarray | None
) -> list[int]:
    members = [np.flatnonzero(groups == g) for g in range(m)]
    # Nearest neighbour over candidates, one subfield at a time.
    seq: list[int] = []
    done = np.zeros(m, bool)
    here_d = start_d
    while len(seq) < m:
        masked = np.where(done[groups], np.int64(1) << 50, here_d)
        i = int(np.argmin(masked))
        seq.append(int(groups[i]))
        done[groups[i]] = True
        here_d = dm[i]
    best_cost, best_pick = _best_viewpoints(seq, members, start_d, dm, end_d)
    improved = True
    while improved:
        improved = False
        for i in range(m - 1):
            for j in range(i + 1, m):
                trial = seq[:i] + seq[i : j + 1][::-1] + seq[j + 1 :]
                cost, pick = _best_viewpoints(trial, members, start_d, dm, end_d)
                if cost < best_cost:
                    seq, best_cost, best_pick = trial, cost, pick
                    improved = True
    return best_pick


# -- plans on a field map ---------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """A route on the field map and the robot commands that drive it."""

    path: tuple[Cell, ...]
    """Cells driven through, start to goal; with smoothing, the waypoints of straight legs."""
    moves: int
    """Grid moves of the shortest path (its length in the BFS sense)."""
    length_mm: float
    """Length driven, along the centres of `path`."""
    commands: tuple[Command, ...]
    final_heading_deg: float
    goal: Cell
    """The cell reached: the goal, its snapped substitute, or the subfield's viewpoint."""
    snapped_from: Cell | None = None
    """The requested goal when it was not navigable and `snap` moved it."""
    subfield: str | None = None
    """The subfield whose viewpoint was the goal, if the goal was a subfield."""
    grid_path: tuple[Cell, ...] = ()
    """The contiguous shortest path on the grid, before any smoothing."""


def _nearest_reachable(grid_dist: np.ndarray, cell: Cell) -> Cell | None:
    """The reachable cell nearest (Euclidean) to `cell`; ties to the nearer by moves, then rows."""
    free = np.argwhere(grid_dist >= 0)
    if free.size == 0:
        return None
    d2 = ((free - np.asarray(cell)) ** 2).sum(axis=1)
    moves = grid_dist[free[:, 0], free[:, 1]]
    i = np.lexsort((free[:, 1], free[:, 0], moves, d2))[0]
    return (int(free[i, 0]), int(free[i, 1]))


def plan(
    fmap: FieldMap,
    start: Cell,
    goal: Cell | str,
    *,
    start_heading_deg: float = 0.0,
    connectivity: int = 8,
    smooth: bool = False,
    snap: bool = False,
    max_leg_mm: float | None = None,
) -> Plan:
    """The shortest route from `start` to `goal` on `fmap`, and its Rotate/Forward commands.

    `goal` is a cell or a subfield id (`S3`): then the nearest of its viewpoints by moves,
    found from one search. With `snap`, a goal cell that is not navigable (or cannot be
    reached) moves to the nearest cell that can be, and `Plan.snapped_from` says so.
    Raises PlanError for a start or goal off the grid or on soil, an unknown subfield
    or an unreachable goal.
    """
    grid = _as_grid(fmap.navigable)
    _check_connectivity(connectivity)
    start = _check_free(grid, start, "start")
    from_start = distance_field(grid, start, connectivity)
    snapped_from: Cell | None = None
    subfield: str | None = None
    if isinstance(goal, str):
        subfield, target = _subfield_goal(fmap, goal, start, from_start, connectivity)
    else:
        target = _check_cell(grid, goal, "goal")
        if snap and (not grid[target] or from_start[target] < 0):
            near = _nearest_reachable(from_start, target)
            if near is None:
                raise PlanError(f"no cell reachable from start {_fmt(start)} to snap to")
            snapped_from, target = target, near
        else:
            target = _check_free(grid, target, "goal")
        if from_start[target] < 0:
            what = f"goal {_fmt(target)}"
            raise _unreachable(fmap, what, start, from_start, [target], connectivity)
    grid_path = _path_from_field(grid, start, target, from_start, connectivity, start_heading_deg)
    path = (
        smooth_path(grid_path, grid, fine=fmap.free_fine, fine_per_cell=fmap.fine_per_cell)
        if smooth
        else grid_path
    )
    commands, heading = path_to_commands(path, start_heading_deg, fmap.cell_mm, max_leg_mm)
    return Plan(
        path=tuple(path),
        moves=path_moves(grid_path),
        length_mm=path_length_cells(path) * fmap.cell_mm,
        commands=tuple(commands),
        final_heading_deg=heading,
        goal=target,
        snapped_from=snapped_from,
        subfield=subfield,
        grid_path=tuple(grid_path),
    )


def _subfield_goal(
    fmap: FieldMap, goal: str, start: Cell, from_start: np.ndarray, connectivity: int = 8
) -> tuple[str, Cell]:
    sid = goal.strip().upper()
    try:
        sub = fmap.subfield(sid)
    except KeyError:
        known = ", ".join(s.id for s in fmap.subfields) or "none"
        raise PlanError(f"unknown subfield {goal} (the map has: {known})") from None
    best: Cell | None = None
    best_d = -1
    for v in sub.viewpoints:
        v = (int(v[0]), int(v[1]))
        if not _in_bounds(from_start, v):
            continue
        d = int(from_start[v])
        if d >= 0 and (best is None or d < best_d):
            best, best_d = v, d
    if best is None:
        if not sub.viewpoints:
            raise PlanError(f"subfield {sid} has no viewpoint on the navigable grid")
        views = [(int(v[0]), int(v[1])) for v in sub.viewpoints]
        raise _unreachable(fmap, f"subfield {sid}", start, from_start, views, connectivity)
    return sid, best
