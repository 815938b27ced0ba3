"""Routes on the navigable grid, one algorithm per module.

`search` (BFS distance fields, shortest paths), `turns` (the fewest-turns shortest path),
`smoothing` (line of sight, straight legs), `trip` (the order of a trip's viewpoints) and
`route` (`plan`: a route on a field map and its commands).
"""

from core.planner.route import Plan, plan
from core.planner.search import (
    UnreachableError,
    distance_field,
    multi_distance_field,
    path_length_cells,
    path_moves,
    shortest_path,
)
from core.planner.smoothing import (
    fine_line_of_sight,
    line_cells,
    line_of_sight,
    segment_pixels,
    smooth_path,
    trace,
)
from core.planner.trip import order_trip

__all__ = [
    "Plan",
    "UnreachableError",
    "distance_field",
    "fine_line_of_sight",
    "line_cells",
    "line_of_sight",
    "multi_distance_field",
    "order_trip",
    "path_length_cells",
    "path_moves",
    "plan",
    "segment_pixels",
    "shortest_path",
    "smooth_path",
    "trace",
]
