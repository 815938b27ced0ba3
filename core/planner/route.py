"""A route on a field map: `plan` from a cell to a cell or a subfield, and its drive commands."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import PlanError
from core.grid import Cell, FieldMap
from core.motion import Command, path_to_commands
from core.planner.cells import (
    as_grid,
    check_cell,
    check_connectivity,
    check_free,
    fmt_cell,
    in_bounds,
)
from core.planner.search import (
    distance_field,
    path_from_field,
    path_length_cells,
    path_moves,
    unreachable_error,
)
from core.planner.smoothing import smooth_path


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
    grid = as_grid(fmap.navigable)
    check_connectivity(connectivity)
    start = check_free(grid, start, "start")
    from_start = distance_field(grid, start, connectivity)
    snapped_from: Cell | None = None
    subfield: str | None = None
    if isinstance(goal, str):
        subfield, target = _subfield_goal(fmap, goal, start, from_start, connectivity)
    else:
        target = check_cell(grid, goal, "goal")
        if snap and (not grid[target] or from_start[target] < 0):
            near = _nearest_reachable(from_start, target)
            if near is None:
                raise PlanError(f"no cell reachable from start {fmt_cell(start)} to snap to")
            snapped_from, target = target, near
        else:
            target = check_free(grid, target, "goal")
        if from_start[target] < 0:
            what = f"goal {fmt_cell(target)}"
            raise unreachable_error(fmap, what, start, from_start, [target], connectivity)
    grid_path = path_from_field(grid, start, target, from_start, connectivity, start_heading_deg)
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
        if not in_bounds(from_start, v):
            continue
        d = int(from_start[v])
        if d >= 0 and (best is None or d < best_d):
            best, best_d = v, d
    if best is None:
        if not sub.viewpoints:
            raise PlanError(f"subfield {sid} has no viewpoint on the navigable grid")
        views = [(int(v[0]), int(v[1])) for v in sub.viewpoints]
        raise unreachable_error(fmap, f"subfield {sid}", start, from_start, views, connectivity)
    return sid, best
