"""`core.planner.plan` on hand-made field maps: goals, subfields, snapping, smoothing, commands."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from test_planner import dense_cells, grid_graph, valid_step

from core import planner
from core.errors import PlanError
from core.grid import FieldMap, Pose, Subfield
from core.motion import Forward, Rotate, replay

CELL_MM = 50.0


def ring_map() -> FieldMap:
    """A 14 x 20 field: a ring road round two soil blocks, and a walled-off pocket."""
    nav = np.zeros((14, 20), bool)
    nav[1, 1:16] = nav[12, 1:16] = True
    nav[1:13, 1] = nav[1:13, 15] = nav[1:13, 8] = True
    nav[2:6, 17:19] = True  # the pocket: navigable but cut off from the ring
    soil = np.zeros(nav.shape, np.int16)
    soil[3:11, 3:7] = 1
    soil[3:11, 10:14] = 2
    soil[8:12, 17:19] = 3
    subs = (
        Subfield("S1", np.argwhere(soil == 1), (6.5, 4.5), ((6, 1), (6, 8), (1, 4))),
        Subfield("S2", np.argwhere(soil == 2), (6.5, 11.5), ((12, 12), (6, 15))),
        Subfield("S3", np.argwhere(soil == 3), (9.5, 17.5), ((5, 17), (5, 18))),
    )
    return FieldMap(nav, CELL_MM, (20 * CELL_MM, 14 * CELL_MM), subs, soil, dock=(12, 8))


def replay_end(fmap: FieldMap, start, heading: float, commands) -> Pose:
    x, y = fmap.cell_center_mm(start)
    return replay(Pose(x, y, heading), commands)


def assert_ends_on(fmap: FieldMap, start, heading: float, result: planner.Plan) -> None:
    end = replay_end(fmap, start, heading, result.commands)
    gx, gy = fmap.cell_center_mm(result.goal)
    assert end.x_mm == pytest.approx(gx, abs=1e-6)
    assert end.y_mm == pytest.approx(gy, abs=1e-6)
    assert end.heading_deg == pytest.approx(result.final_heading_deg, abs=1e-9)


def test_plan_to_cell() -> None:
    fmap = ring_map()
    graph = grid_graph(fmap.navigable, 8)
    result = planner.plan(fmap, (12, 8), (1, 15), start_heading_deg=90.0)
    assert result.path[0] == (12, 8) and result.path[-1] == (1, 15) == result.goal
    assert result.moves == nx.shortest_path_length(graph, (12, 8), (1, 15)) == len(result.path) - 1
    assert all(valid_step(fmap.navigable, a, b, 8) for a, b in itertools.pairwise(result.path))
    assert result.length_mm == pytest.approx(result.moves * CELL_MM)  # all straight moves here
    assert result.snapped_from is None and result.subfield is None
    assert result.grid_path == result.path
    assert_ends_on(fmap, (12, 8), 90.0, result)
    # Up the spine first (already facing north), then east: one turn.
    assert result.commands == (Forward(550.0), Rotate(-90.0), Forward(350.0))
    assert result.final_heading_deg == 0.0


def test_plan_to_subfield_takes_nearest_viewpoint() -> None:
    fmap = ring_map()
    graph = grid_graph(fmap.navigable, 8)
    for start in [(12, 8), (1, 1), (12, 15), (1, 14)]:
        for sid in ("S1", "S2"):
            vps = fmap.subfield(sid).viewpoints
            best = min(nx.shortest_path_length(graph, start, v) for v in vps)
            result = planner.plan(fmap, start, sid)
            assert result.subfield == sid
            assert result.goal in vps
            assert result.moves == best
            assert_ends_on(fmap, start, 0.0, result)
    assert planner.plan(fmap, (12, 8), "s2").subfield == "S2"


def test_plan_subfield_errors() -> None:
    fmap = ring_map()
    with pytest.raises(PlanError, match=r"unknown subfield S9 \(the map has: S1, S2, S3\)"):
        planner.plan(fmap, (12, 8), "S9")
    with pytest.raises(PlanError, match=r"subfield S3 cannot be reached from start \(12, 8\)"):
        planner.plan(fmap, (12, 8), "S3")


def test_plan_goal_errors() -> None:
    fmap = ring_map()
    with pytest.raises(PlanError, match=r"goal \(5, 5\) is not navigable"):
        planner.plan(fmap, (12, 8), (5, 5))
    with pytest.raises(PlanError, match=r"goal \(3, 17\) cannot be reached"):
        planner.plan(fmap, (12, 8), (3, 17))
    with pytest.raises(PlanError, match=r"goal \(14, 0\) is off the grid"):
        planner.plan(fmap, (12, 8), (14, 0))
    with pytest.raises(PlanError, match=r"start \(0, 0\) is not navigable"):
        planner.plan(fmap, (0, 0), (1, 1))
    with pytest.raises(PlanError, match=r"start \(3, -1\) is off the grid"):
        planner.plan(fmap, (3, -1), (1, 1))


def test_snap_goal_on_soil() -> None:
    fmap = ring_map()
    graph = grid_graph(fmap.navigable, 8)
    reachable = nx.node_connected_component(graph, (12, 8))
    for goal in [(5, 5), (6, 12), (9, 17), (0, 0)]:
        result = planner.plan(fmap, (12, 8), goal, snap=True)
        assert result.snapped_from == goal
        # The nearest cell (straight-line) that the robot can get to.
        d2 = min((r - goal[0]) ** 2 + (c - goal[1]) ** 2 for r, c in reachable)
        assert result.goal in reachable
        assert (result.goal[0] - goal[0]) ** 2 + (result.goal[1] - goal[1]) ** 2 == d2
        assert_ends_on(fmap, (12, 8), 0.0, result)
    # A goal that is fine is not snapped.
    assert planner.plan(fmap, (12, 8), (1, 1), snap=True).snapped_from is None


def test_smooth_plan() -> None:
    nav = np.ones((20, 30), bool)
    nav[5:20, 10] = False
    nav[0:15, 20] = False
    fmap = FieldMap(nav, CELL_MM, (1500.0, 1000.0))
    plain = planner.plan(fmap, (19, 0), (0, 29))
    smooth = planner.plan(fmap, (19, 0), (0, 29), smooth=True)
    assert smooth.moves == plain.moves
    assert smooth.grid_path == plain.path
    assert len(smooth.path) < len(plain.path)
    assert len(smooth.commands) <= len(plain.commands)
    assert smooth.length_mm < plain.length_mm
    for a, b in itertools.pairwise(smooth.path):
        assert all(nav[c] for c in dense_cells(a, b))
    assert_ends_on(fmap, (19, 0), 0.0, smooth)


def test_max_leg_splits() -> None:
    fmap = ring_map()
    result = planner.plan(fmap, (12, 8), (1, 15), start_heading_deg=90.0, max_leg_mm=200.0)
    forwards = [c.mm for c in result.commands if isinstance(c, Forward)]
    assert max(forwards) <= 200.0
    assert sum(forwards) == pytest.approx(900.0)
    assert_ends_on(fmap, (12, 8), 90.0, result)


def test_plan_connectivity_4() -> None:
    nav = np.ones((6, 6), bool)
    fmap = FieldMap(nav, CELL_MM, (300.0, 300.0))
    result = planner.plan(fmap, (0, 0), (5, 5), connectivity=4)
    assert result.moves == 10
    assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in itertools.pairwise(result.path))
    with pytest.raises(PlanError, match="connectivity"):
        planner.plan(fmap, (0, 0), (5, 5), connectivity=3)
