"""Legs of a trip: replayed onto their stops over navigable cells only, and the cell ahead."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_engine_fixtures import DOCK, bfs_moves, dock_pose, make_field

from core.errors import PlanError
from core.grid import Pose
from core.mission import Stop
from core.motion import Forward, Rotate, normalize_deg, replay
from core.planner import cell_ahead, choose_viewpoints, face_heading, plan_leg
from core.planner.leg import MIN_TURN_DEG, ON_CENTRE_MM


def _end_pose(fmap, pose, leg) -> Pose:
    return replay(pose, list(leg.commands))


def test_leg_replays_to_the_stop_facing_the_soil() -> None:
    fmap = make_field()
    s4 = fmap.subfield("S4")
    for vp in choose_viewpoints(s4, 3):
        stop = Stop(vp, "S4", face_heading(fmap, s4, vp))
        start = dock_pose(fmap)
        leg = plan_leg(fmap, start, stop, smooth=False)
        end = _end_pose(fmap, start, leg)
        x, y = fmap.cell_center_mm(vp)
        assert math.hypot(end.x_mm - x, end.y_mm - y) < 1e-6
        assert abs(normalize_deg(end.heading_deg - stop.face_deg)) < 0.5
        assert leg.final_heading_deg == pytest.approx(end.heading_deg)
        # Path: valid steps on navigable cells, as short as the independent search says.
        assert leg.path[0] == DOCK and leg.path[-1] == vp
        assert all(fmap.navigable[c] for c in leg.path)
        assert len(leg.path) - 1 == bfs_moves(fmap.navigable, DOCK)[vp]


def test_smoothed_leg_never_crosses_soil() -> None:
    fmap = make_field()
    stop = Stop((2, 2))
    start = dock_pose(fmap)
    leg = plan_leg(fmap, start, stop, smooth=True)
    pose = start
    for cmd in leg.commands:
        nxt = replay(pose, [cmd])
        for t in np.linspace(0, 1, 50):
            x = pose.x_mm + t * (nxt.x_mm - pose.x_mm)
            y = pose.y_mm + t * (nxt.y_mm - pose.y_mm)
            assert fmap.navigable[fmap.cell_at_mm(x, y)], (x, y)
        pose = nxt
    assert fmap.cell_at_mm(pose.x_mm, pose.y_mm) == (2, 2)


def test_leg_from_an_off_centre_pose_first_drives_to_the_centre() -> None:
    fmap = make_field()
    x, y = fmap.cell_center_mm(DOCK)
    start = Pose(x + 18.0, y - 12.0, 30.0)
    stop = Stop((16, 19))
    leg = plan_leg(fmap, start, stop)
    end = replay(start, list(leg.commands))
    cx, cy = fmap.cell_center_mm((16, 19))
    assert math.hypot(end.x_mm - cx, end.y_mm - cy) < 1e-6
    assert isinstance(leg.commands[0], Rotate)


def test_leg_to_a_blocked_cell_is_a_plan_error() -> None:
    fmap = make_field()
    grid = fmap.navigable.copy()
    grid[16, 19] = False
    with pytest.raises(PlanError):
        plan_leg(fmap, dock_pose(fmap), Stop((16, 19)), navigable=grid)


def test_cell_ahead_follows_the_path() -> None:
    fmap = make_field()
    x, y = fmap.cell_center_mm(DOCK)
    path = [DOCK, (29, 19), (28, 19)]
    assert cell_ahead(fmap, Pose(x, y, 90.0), path) == (29, 19)
    # A smoothed path jumping several cells: the first step on the way.
    assert cell_ahead(fmap, Pose(x, y, 90.0), [DOCK, (20, 19)]) == (29, 19)
    # Off the path: one cell along the heading.
    assert cell_ahead(fmap, Pose(x, y, 0.0), [(0, 0)]) == (30, 20)


FIELD = make_field()
FREE = [tuple(map(int, c)) for c in np.argwhere(FIELD.navigable)]


@settings(max_examples=40)
@given(
    start=st.sampled_from(FREE),
    goal=st.sampled_from(FREE),
    heading=st.floats(-179.9, 180.0),
    dx=st.floats(-20.0, 20.0),
    dy=st.floats(-20.0, 20.0),
    face=st.one_of(st.none(), st.floats(-179.9, 180.0)),
)
def test_any_leg_replays_onto_its_stop_over_the_path_only(start, goal, heading, dx, dy, face):
    x, y = FIELD.cell_center_mm(start)
    pose = Pose(x + dx, y + dy, heading)
    leg = plan_leg(FIELD, pose, Stop(goal, None, face), max_leg_mm=500.0)
    end = replay(pose, list(leg.commands))
    gx, gy = FIELD.cell_center_mm(goal)
    # An offset within ON_CENTRE_MM is not worth a move: it is carried to the goal unchanged.
    off = math.hypot(dx, dy)
    carried = (dx, dy) if off <= ON_CENTRE_MM else (0.0, 0.0)
    # A turn under MIN_TURN_DEG towards the centre is skipped: off x sin(0.5 deg) at most.
    slack = off * math.sin(math.radians(MIN_TURN_DEG)) if off > ON_CENTRE_MM else 0.0
    assert math.hypot(end.x_mm - gx - carried[0], end.y_mm - gy - carried[1]) <= slack + 1e-6
    if face is not None:
        assert abs(normalize_deg(end.heading_deg - face)) < 0.5
    # Every straight move stays on navigable cells (sampled densely along it).
    here = pose
    for cmd in leg.commands:
        nxt = replay(here, [cmd])
        for t in np.linspace(0.0, 1.0, 12):
            px = here.x_mm + t * (nxt.x_mm - here.x_mm) - carried[0]
            py = here.y_mm + t * (nxt.y_mm - here.y_mm) - carried[1]
            assert FIELD.navigable[FIELD.cell_at_mm(px, py)], (cmd, px, py)
        if isinstance(cmd, Forward):
            assert 0 < cmd.mm <= 500.0 + 1e-9
        here = nxt
