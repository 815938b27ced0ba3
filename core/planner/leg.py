"""One leg of a trip: the commands from the robot's pose to a stop, and the cell it drives into."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.errors import PlanError
from core.grid import Cell, FieldMap, Pose
from core.mission import Leg, Stop
from core.motion import Command, Forward, Rotate, normalize_deg, path_to_commands
from core.planner.cells import as_cell
from core.planner.search import shortest_path
from core.planner.smoothing import smooth_path

# A pose this close to its cell's centre counts as on it: no correcting move first.
ON_CENTRE_MM = 5.0
# Turns smaller than this are not worth a command (the robot's turn resolution is ~4 deg).
MIN_TURN_DEG = 0.5


def nearest_navigable(grid: np.ndarray, cell: Cell) -> Cell | None:
    """The navigable cell nearest (Euclidean) to `cell`; itself when navigable."""
    r, c = cell
    if 0 <= r < grid.shape[0] and 0 <= c < grid.shape[1] and grid[r, c]:
        return cell
    free = np.argwhere(grid)
    if free.size == 0:
        return None
    d2 = ((free - np.asarray(cell)) ** 2).sum(axis=1)
    return as_cell(free[int(np.argmin(d2))])


def plan_leg(
    fmap: FieldMap,
    pose: Pose,
    stop: Stop,
    *,
    navigable: np.ndarray | None = None,
    connectivity: int = 8,
    max_leg_mm: float | None = None,
    smooth: bool = True,
) -> Leg:
    """Commands taking the robot from `pose` to `stop`'s cell centre, then facing the soil.

    When the pose is off its cell's centre (after a partial move or a re-localisation) the
    leg first drives straight to the centre of the nearest navigable cell.
    Raises PlanError when the stop cannot be reached.
    """
    grid = fmap.navigable if navigable is None else navigable
    here = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    start = nearest_navigable(grid, here)
    if start is None:
        raise PlanError("no navigable cell left on the map")
    path = shortest_path(grid, start, stop.cell, connectivity, heading_deg=pose.heading_deg)
    if smooth and len(path) > 2:
        # Straight legs are checked on the map's fine layer when it has one (closed where
        # this trip found cells blocked), else on the cells.
        path = smooth_path(path, grid, fine=fmap.fine_free(grid), fine_per_cell=fmap.fine_per_cell)
    commands: list[Command] = []
    heading = pose.heading_deg
    cx, cy = fmap.cell_center_mm(start)
    off = math.hypot(cx - pose.x_mm, cy - pose.y_mm)
    if off > ON_CENTRE_MM:
        turn, heading = _turn(heading, math.degrees(math.atan2(-(cy - pose.y_mm), cx - pose.x_mm)))
        commands.extend(turn)
        commands.append(Forward(off))
    moves, heading = path_to_commands(path, heading, fmap.cell_mm, max_leg_mm)
    commands.extend(moves)
    if stop.face_deg is not None:
        turn, heading = _turn(heading, stop.face_deg)
        commands.extend(turn)
    return Leg(tuple(as_cell(c) for c in path), tuple(commands), heading, stop)


def _turn(heading: float, target: float) -> tuple[list[Command], float]:
    """The rotation (if worth one) from `heading` to `target`, and the heading after it."""
    d = normalize_deg(target - heading)
    if abs(d) < MIN_TURN_DEG:
        return [], heading
    return [Rotate(d)], normalize_deg(heading + d)


def cell_ahead(fmap: FieldMap, pose: Pose, path: Sequence[Cell]) -> Cell | None:
    """The cell the robot was driving into: the next cell of `path` after the one it is in.

    Falls back to the cells ahead along the heading (0.75 to 1.75 cell lengths) when the
    pose is not on a waypoint of the path (mid-way along a long smoothed leg), or when that
    next cell is not navigable: a leg checked on the map's fine layer may cut across cells
    that are not, and marking one of those blocked would change nothing. A navigable cell
    ahead is preferred; else the first one ahead on the grid.
    """
    here = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    cells = [as_cell(c) for c in path]
    if here in cells:
        i = cells.index(here)
        if i + 1 < len(cells):
            step = _first_step_towards(here, cells[i + 1])
            if not fmap.in_bounds(step) or fmap.navigable[step]:
                return step
    h = math.radians(pose.heading_deg)
    ahead_cells: list[Cell] = []
    for k in (0.75, 1.25, 1.75):
        ahead = fmap.cell_at_mm(
            pose.x_mm + k * fmap.cell_mm * math.cos(h), pose.y_mm - k * fmap.cell_mm * math.sin(h)
        )
        if ahead != here and fmap.in_bounds(ahead) and ahead not in ahead_cells:
            ahead_cells.append(ahead)
    for ahead in ahead_cells:
        if fmap.navigable[ahead]:
            return ahead
    return ahead_cells[0] if ahead_cells else None


def _first_step_towards(a: Cell, b: Cell) -> Cell:
    """The neighbour of `a` on the straight way to `b` (smoothed paths jump several cells)."""
    dr, dc = b[0] - a[0], b[1] - a[1]
    n = max(abs(dr), abs(dc))
    if n <= 1:
        return b
    return (a[0] + round(dr / n), a[1] + round(dc / n))
