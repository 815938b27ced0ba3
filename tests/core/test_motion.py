"""Motion tests: paths to Rotate/Forward commands, replayed with the pose arithmetic."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.grid import Pose
from core.motion import (
    Forward,
    Rotate,
    command_from_dict,
    command_to_dict,
    heading_of,
    normalize_deg,
    path_to_commands,
    replay,
)

STEPS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def centre(cell, cell_mm: float) -> tuple[float, float]:
    # Independent of FieldMap: x along columns, y along rows, both from the top-left corner.
    return ((cell[1] + 0.5) * cell_mm, (cell[0] + 0.5) * cell_mm)


def replay_from(path, heading: float, cell_mm: float, commands) -> Pose:
    x, y = centre(path[0], cell_mm)
    return replay(Pose(x, y, heading), commands)


def test_normalize_deg_range() -> None:
    assert normalize_deg(180.0) == 180.0
    assert normalize_deg(-180.0) == 180.0
    assert normalize_deg(540.0) == 180.0
    assert normalize_deg(-190.0) == 170.0
    assert normalize_deg(0.0) == 0.0


def test_heading_convention() -> None:
    # Screen y grows downwards: moving up a row is +90 (north, a left turn from east).
    assert heading_of(0, 1) == 0.0
    assert heading_of(-1, 0) == 90.0
    assert heading_of(0, -1) == 180.0
    assert heading_of(1, 0) == -90.0
    assert heading_of(-1, 1) == 45.0
    assert heading_of(1, -1) == -135.0


def test_straight_path_is_one_forward() -> None:
    path = [(3, c) for c in range(2, 9)]
    commands, heading = path_to_commands(path, 0.0, 50.0)
    assert commands == [Forward(300.0)]
    assert heading == 0.0


def test_turn_signs_follow_convention() -> None:
    # East, then up the screen (north): a left turn, positive.
    commands, heading = path_to_commands([(5, 5), (5, 6), (4, 6)], 0.0, 10.0)
    assert commands == [Forward(10.0), Rotate(90.0), Forward(10.0)]
    assert heading == 90.0
    # East, then down the screen: a right turn, negative.
    commands, _ = path_to_commands([(5, 5), (5, 6), (6, 6)], 0.0, 10.0)
    assert commands[1] == Rotate(-90.0)
    # Turning back is +180, never -180.
    commands, heading = path_to_commands([(5, 5), (5, 4)], 0.0, 10.0)
    assert commands[0] == Rotate(180.0)
    assert heading == 180.0


def test_first_rotation_from_start_heading() -> None:
    commands, heading = path_to_commands([(0, 0), (1, 1)], 90.0, 50.0)
    assert commands[0] == Rotate(-135.0)
    assert commands[1].mm == pytest.approx(50.0 * math.sqrt(2))
    assert heading == -45.0


def test_legs_split_equally_at_max() -> None:
    path = [(0, c) for c in range(11)]  # 10 cells of 50 mm: 500 mm
    commands, _ = path_to_commands(path, 0.0, 50.0, max_leg_mm=180.0)
    assert commands == [Forward(500.0 / 3)] * 3
    commands, _ = path_to_commands(path, 0.0, 50.0, max_leg_mm=500.0)
    assert commands == [Forward(500.0)]
    commands, _ = path_to_commands(path, 0.0, 50.0, max_leg_mm=250.0)
    assert commands == [Forward(250.0), Forward(250.0)]


def test_empty_and_single_cell_paths() -> None:
    assert path_to_commands([], 30.0, 50.0) == ([], 30.0)
    assert path_to_commands([(2, 2)], 370.0, 50.0) == ([], 10.0)
    # A repeated cell is not a move.
    assert path_to_commands([(2, 2), (2, 2), (2, 3)], 0.0, 50.0) == ([Forward(50.0)], 0.0)


def test_waypoints_any_distance_apart() -> None:
    commands, heading = path_to_commands([(0, 0), (3, 4)], 0.0, 10.0)
    assert commands[0].deg == pytest.approx(-math.degrees(math.atan2(3, 4)))
    assert commands[1].mm == pytest.approx(50.0)
    assert heading == pytest.approx(commands[0].deg)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="cell_mm"):
        path_to_commands([(0, 0), (0, 1)], 0.0, 0.0)
    with pytest.raises(ValueError, match="max_leg_mm"):
        path_to_commands([(0, 0), (0, 1)], 0.0, 50.0, max_leg_mm=0.0)


grid_paths = st.lists(st.sampled_from(STEPS), min_size=0, max_size=40).map(
    lambda steps: list(
        itertools.accumulate(steps, lambda p, s: (p[0] + s[0], p[1] + s[1]), initial=(20, 20))
    )
)
waypoint_paths = st.lists(
    st.tuples(st.integers(-30, 30), st.integers(-30, 30)), min_size=1, max_size=12
)


@given(
    st.one_of(grid_paths, waypoint_paths),
    st.floats(-720.0, 720.0, allow_nan=False),
    st.sampled_from([5.0, 25.0, 50.0, 73.5]),
    st.one_of(st.none(), st.floats(10.0, 400.0)),
)
def test_replay_ends_on_goal_centre(path, heading, cell_mm, max_leg_mm) -> None:
    commands, final = path_to_commands(path, heading, cell_mm, max_leg_mm)
    end = replay_from(path, heading, cell_mm, commands)
    gx, gy = centre(path[-1], cell_mm)
    assert end.x_mm == pytest.approx(gx, abs=1e-6)
    assert end.y_mm == pytest.approx(gy, abs=1e-6)
    assert math.isclose(math.remainder(end.heading_deg - final, 360.0), 0.0, abs_tol=1e-9)
    assert -180.0 < final <= 180.0
    for c in commands:
        if isinstance(c, Rotate):
            assert -180.0 < c.deg <= 180.0 and c.deg != 0.0
        else:
            assert c.mm > 0
            if max_leg_mm is not None:
                assert c.mm <= max_leg_mm + 1e-9
    # Never two rotations in a row: zero turns dropped, collinear legs merged.
    kinds = [type(c) for c in commands]
    assert all(not (a is Rotate and b is Rotate) for a, b in itertools.pairwise(kinds))
    # The distance driven is the polyline's length.
    driven = sum(c.mm for c in commands if isinstance(c, Forward))
    length = sum(math.dist(p, q) for p, q in itertools.pairwise(path)) * cell_mm
    assert driven == pytest.approx(length, abs=1e-6)


@given(grid_paths)
def test_forwards_split_only_at_turns_without_max(path) -> None:
    commands, _ = path_to_commands(path, 0.0, 50.0)
    kinds = [type(c) for c in commands]
    assert all(not (a is Forward and b is Forward) for a, b in itertools.pairwise(kinds))


def test_command_dicts_round_trip() -> None:
    for command in (Rotate(-45.0), Forward(250.0)):
        data = command_to_dict(command)
        assert command_from_dict(data) == command
    assert command_to_dict(Rotate(90.0)) == {"op": "rotate", "deg": 90.0}
    assert command_to_dict(Forward(12.5)) == {"op": "forward", "mm": 12.5}
    for bad in ({"op": "jump"}, {"op": "forward"}, {"op": "rotate", "deg": "x"}, []):
        with pytest.raises(ValueError):
            command_from_dict(bad)  # type: ignore[arg-type]
