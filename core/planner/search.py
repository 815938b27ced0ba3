"""Breadth-first search on the navigable grid: distance fields, shortest paths, unreachable goals.

The paper runs Dijkstra on unit costs, which is breadth-first search. Here the search
advances one whole frontier per step with numpy index arrays, so the work is
proportional to the cells reached and no Python code runs per cell; a frontier moving
down a straight walled corridor is advanced to the corridor's end in one step.

Moves: 4-connectivity (N, S, W, E) or 8-connectivity, where a diagonal step is allowed
only when both orthogonal cells beside it are navigable too (no corner cutting: the
robot's disc would clip the corner otherwise).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.errors import PlanError
from core.grid import Cell, Clearance, FieldMap, Pinch
from core.planner.cells import (
    DIRS,
    as_grid,
    check_cell,
    check_connectivity,
    check_free,
    fmt_cell,
    in_bounds,
)
from core.planner.turns import fewest_turns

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

        head = f"{self.what} cannot be reached from start {fmt_cell(self.start)}"
        if self.clearance is None:
            return head
        why = unreachable_reason(
            self.pinch, self.clearance, self.cell_mm, options=options, field_mm=self.field_mm
        )
        return f"{head}: {why}"


def unreachable_error(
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
    grid = as_grid(fmap.navigable)
    goals = [g for g in goals if in_bounds(grid, g)]
    pinch = narrowest_between(
        grid, fmap.clearance, fmap.cell_mm, from_start >= 0, goals, connectivity, fmap.field_mm
    )
    return UnreachableError(what, start, pinch, fmap.clearance, fmap.cell_mm, fmap.field_mm)


@dataclass(frozen=True)
class Padded:
    """A grid framed by one blocked cell on every side, so flat neighbours never wrap."""

    state: np.ndarray
    """Flat uint8 BFS state template (see `DIRS`); copied for every search."""
    width: int
    offsets: np.ndarray
    """Flat index offset of each direction in `DIRS` (only the first 4 when 4-connected)."""
    masks: np.ndarray
    """State bits a target cell must have for the step along each direction."""

    def flat(self, cell: Cell) -> int:
        return (cell[0] + 1) * self.width + cell[1] + 1

    def unpad(self, flat_values: np.ndarray) -> np.ndarray:
        return flat_values.reshape(-1, self.width)[1:-1, 1:-1]


def pad(grid: np.ndarray, connectivity: int) -> Padded:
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
                dr, dc = DIRS[k]
                # The diagonal step (dr, dc) into (r, c) comes from (r-dr, c-dc) and
                # passes beside (r-dr, c) and (r, c-dc): both must be free, and (r, c).
                side_a = free[1 + r0 - dr : 1 + r1 - dr, 1:-1]
                side_b = free[1 + r0 : 1 + r1, 1 - dc : cols + 1 - dc]
                np.logical_and(side_a, side_b, out=t)
                t &= grid[r0:r1]
                t8 = t.view(np.uint8)
                np.left_shift(t8, k - 3, out=t8)
                inner |= t8
    offsets = np.array([dr * width + dc for dr, dc in DIRS[:ndirs]], np.intp)
    return Padded(state.ravel(), width, offsets, masks)


def bfs(padded: Padded, sources: np.ndarray) -> np.ndarray:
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

    def __init__(self, padded: Padded) -> None:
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
        dr, dc = DIRS[k]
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
    grid = as_grid(navigable)
    check_connectivity(connectivity)
    start = check_free(grid, start, "start")
    padded = pad(grid, connectivity)
    return padded.unpad(bfs(padded, np.array([padded.flat(start)])))


def multi_distance_field(
    navigable: np.ndarray, sources: Sequence[Cell], connectivity: int = 8
) -> np.ndarray:
    """BFS distances from the nearest of several navigable `sources` (-1 where unreachable)."""
    grid = as_grid(navigable)
    check_connectivity(connectivity)
    if not sources:
        raise PlanError("no source cells given")
    cells = [check_free(grid, s, "source") for s in sources]
    padded = pad(grid, connectivity)
    flat = np.array([padded.flat(c) for c in cells], np.intp)
    return padded.unpad(bfs(padded, flat))


def path_from_field(
    grid: np.ndarray,
    start: Cell,
    goal: Cell,
    from_start: np.ndarray,
    connectivity: int,
    heading_deg: float | None,
) -> list[Cell]:
    """The fewest-turns shortest path to `goal`, given the distance field from `start`."""
    if from_start[goal] < 0:
        raise PlanError(f"goal {fmt_cell(goal)} cannot be reached from start {fmt_cell(start)}")
    if from_start[goal] == 0:
        return [start]
    to_goal = distance_field(grid, goal, connectivity)
    return fewest_turns(grid, start, goal, from_start, to_goal, connectivity, heading_deg)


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
    grid = as_grid(navigable)
    check_connectivity(connectivity)
    start = check_cell(grid, start, "start")
    goal = check_cell(grid, goal, "goal")
    start = check_free(grid, start, "start")
    goal = check_free(grid, goal, "goal")
    from_start = distance_field(grid, start, connectivity)
    return path_from_field(grid, start, goal, from_start, connectivity, heading_deg)


def path_moves(path: Sequence[Cell]) -> int:
    """Grid moves along a contiguous path (its cells minus one)."""
    return max(len(path) - 1, 0)


def path_length_cells(path: Sequence[Cell]) -> float:
    """Euclidean length of a path's polyline through the cell centres, in cells."""
    if len(path) < 2:
        return 0.0
    p = np.asarray(path, float)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())
