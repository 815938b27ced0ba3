"""Routes on the navigable grid, one algorithm per module.

`search` (BFS distance fields, shortest paths), `turns` (the fewest-turns shortest path),
`smoothing` (line of sight, straight legs), `trip` (a mission's trip: its viewpoints and
their order), `leg` (one leg of a trip, from the robot's pose) and `route` (`plan`: a
route on a field map and its commands).
"""

from core.planner.leg import cell_ahead, nearest_navigable, plan_leg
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
from core.planner.trip import choose_viewpoints, face_heading, order_trip, plan_trip

__all__ = [
    "Plan",
    "UnreachableError",
    "cell_ahead",
    "choose_viewpoints",
    "distance_field",
    "face_heading",
    "fine_line_of_sight",
    "line_cells",
    "line_of_sight",
    "multi_distance_field",
    "nearest_navigable",
    "order_trip",
    "path_length_cells",
    "path_moves",
    "plan",
    "plan_leg",
    "plan_trip",
    "segment_pixels",
    "shortest_path",
    "smooth_path",
    "trace",
]
