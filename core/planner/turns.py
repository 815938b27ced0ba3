"""Fewest turns: of the shortest paths between two cells, one with the fewest changes of heading."""

from __future__ import annotations

import math

import numpy as np

from core.grid import Cell
from core.planner.cells import DIRS


def heading_dir(heading_deg: float | None) -> int | None:
    """The direction index a heading points along, if it is one of the 8 grid directions."""
    if heading_deg is None:
        return None
    for k, (dr, dc) in enumerate(DIRS):
        h = math.degrees(math.atan2(-dr, dc))
        if abs(math.remainder(heading_deg - h, 360.0)) < 1e-6:
            return k
    return None


def fewest_turns(
    grid: np.ndarray,
    start: Cell,
    goal: Cell,
    from_start: np.ndarray,
    to_goal: np.ndarray,
    connectivity: int,
    heading_deg: float | None,
) -> list[Cell]:
    """Among all shortest paths start -> goal, one with the fewest changes of direction.

    `from_start` and `to_goal` are the BFS distance fields from both ends. Dynamic
    programme over the cells lying on some shortest path (distance from start plus
    distance to goal equals the length), one BFS layer at a time, with state (cell,
    direction of arrival). Ties go to the lowest direction index, so it is
    deterministic. A first step along `heading_deg` counts as no turn.
    """
    total = int(from_start[goal])
    if total == 0:
        return [start]
    on_route = (from_start >= 0) & (to_goal >= 0) & (from_start + to_goal == total)
    ndirs = 8 if connectivity == 8 else 4
    rows, cols = grid.shape
    width = cols + 2
    # Flat indices into the grid framed by one blocked cell, so neighbours never wrap.
    free = np.zeros((rows + 2, width), bool)
    free[1:-1, 1:-1] = grid
    free_flat = free.ravel()
    offs = np.array([dr * width + dc for dr, dc in DIRS[:ndirs]], np.intp)
    side_r = np.array([dr * width for dr, _ in DIRS[4:ndirs]], np.intp)
    side_c = np.array([dc for _, dc in DIRS[4:ndirs]], np.intp)
    # The route's cells grouped by distance from the start; within a layer in increasing
    # flat order (argwhere is row-major and the sort stable), so a layer is searchable.
    route = np.argwhere(on_route)
    route_d = from_start[route[:, 0], route[:, 1]]
    order = np.argsort(route_d, kind="stable")
    flat = ((route[order, 0] + 1) * width + route[order, 1] + 1).astype(np.intp)
    bounds = np.searchsorted(route_d[order], np.arange(total + 2))
    del route, route_d, order
    hdir = heading_dir(heading_deg)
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
