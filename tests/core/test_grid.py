"""The field map's JSON document (`fieldwatch map --json`) and its inverse."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core.errors import InputError
from core.grid import (
    FieldMap,
    Pose,
    Subfield,
    field_map_from_dict,
    field_map_to_dict,
    soil_char,
)


def small_map() -> FieldMap:
    """A hand-made 3 x 4 map: a path row in the middle, soil above and below."""
    navigable = np.array(
        [
            [False, False, False, False],
            [True, True, True, False],
            [False, False, False, False],
        ]
    )
    soil = np.array([[1, 1, 0, 2], [0, 0, 0, 0], [3, 3, 3, 0]], np.int16)
    subfields = (
        Subfield("S1", np.array([[0, 0], [0, 1]]), (0.0, 0.5), ((1, 0), (1, 1))),
        Subfield("S2", np.array([[0, 3]]), (0.0, 3.0), ((1, 2),)),
        Subfield("S3", np.array([[2, 0], [2, 1], [2, 2]]), (2.0, 1.0), ((1, 0), (1, 1), (1, 2))),
    )
    return FieldMap(
        navigable=navigable,
        cell_mm=50.0,
        field_mm=(200.0, 150.0),
        subfields=subfields,
        soil=soil,
        robot=Pose(75.0, 70.0, 90.0),
        dock=(1, 2),
        corners_px=np.array([[10.0, 20.0], [110.0, 20.0], [110.0, 95.0], [10.0, 95.0]]),
        sensors={"S1": (0, 0), "S3": (2, 1)},
    )


def test_document_fields() -> None:
    d = field_map_to_dict(small_map())
    assert d["rows"] == 3 and d["cols"] == 4
    assert d["cell_mm"] == 50.0 and d["field_mm"] == [200.0, 150.0]
    assert d["navigable"] == ["0000", "1110", "0000"]
    assert d["soil"] == ["1102", "0000", "3330"]
    assert [s["id"] for s in d["subfields"]] == ["S1", "S2", "S3"]
    assert d["subfields"][0]["cells"] == [[0, 0], [0, 1]]
    assert d["subfields"][0]["n_cells"] == 2
    assert d["subfields"][0]["centroid"] == [0.0, 0.5]
    assert d["subfields"][2]["viewpoints"] == [[1, 0], [1, 1], [1, 2]]
    assert d["robot"] == {"cell": [1, 1], "heading_deg": 90.0, "x_mm": 75.0, "y_mm": 70.0}
    assert d["dock"] == [1, 2]
    assert d["sensors"] == {"S1": [0, 0], "S3": [2, 1]}
    assert d["corners_px"] == [[10.0, 20.0], [110.0, 20.0], [110.0, 95.0], [10.0, 95.0]]
    # It is JSON as it stands (numpy scalars would not serialise).
    assert json.loads(json.dumps(d, allow_nan=False)) == d


def test_round_trip_restores_the_map() -> None:
    original = small_map()
    back = field_map_from_dict(json.loads(json.dumps(field_map_to_dict(original))))
    assert np.array_equal(back.navigable, original.navigable)
    assert back.navigable.dtype == bool
    assert np.array_equal(back.soil, original.soil)
    assert back.cell_mm == original.cell_mm and back.field_mm == original.field_mm
    assert back.robot == original.robot and back.dock == original.dock
    assert back.sensors == original.sensors
    assert np.allclose(back.corners_px, original.corners_px)
    for a, b in zip(back.subfields, original.subfields, strict=True):
        assert a.id == b.id and a.centroid == b.centroid and a.viewpoints == b.viewpoints
        assert np.array_equal(a.cells, b.cells)


def test_engine_snapshot_map_without_cells_or_corners() -> None:
    # The `map` of a control-protocol snapshot: no cells, sensors inside the subfields.
    snapshot_map = {
        "rows": 3,
        "cols": 4,
        "cell_mm": 50,
        "field_mm": [200, 150],
        "navigable": ["0000", "1110", "0000"],
        "soil": ["1102", "0000", "3330"],
        "subfields": [
            {"id": "S1", "centroid": [0, 0.5], "viewpoints": [[1, 0]], "sensor": [0, 1]},
            {"id": "S2", "centroid": [0, 3], "viewpoints": [[1, 2]], "sensor": [0, 3]},
            {"id": "S3", "centroid": [2, 1], "viewpoints": [[1, 1]]},
        ],
        "dock": [1, 0],
    }
    fmap = field_map_from_dict(snapshot_map)
    assert fmap.shape == (3, 4)
    assert fmap.robot is None and fmap.corners_px is None and fmap.dock == (1, 0)
    assert fmap.sensors == {"S1": (0, 1), "S2": (0, 3)}
    assert fmap.subfield("S3").cells.tolist() == [[2, 0], [2, 1], [2, 2]]
    assert fmap.subfield("S2").cells.tolist() == [[0, 3]]


def test_robot_without_millimetres_stands_on_its_cell_centre() -> None:
    d = field_map_to_dict(small_map())
    d["robot"] = {"cell": [1, 2], "heading_deg": -45.0}
    fmap = field_map_from_dict(d)
    assert fmap.robot == Pose(125.0, 75.0, -45.0)


@pytest.mark.parametrize(
    ("label", "char"),
    [(0, "0"), (1, "1"), (9, "9"), (10, "a"), (11, "b"), (35, "z"), (36, "#"), (400, "#")],
)
def test_soil_characters(label: int, char: str) -> None:
    assert soil_char(label) == char


def test_many_subfields_encode_and_decode() -> None:
    soil = np.arange(40, dtype=np.int16).reshape(1, 40)
    fmap = FieldMap(navigable=np.zeros((1, 40), bool), cell_mm=10.0, field_mm=(400, 10), soil=soil)
    row = field_map_to_dict(fmap)["soil"][0]
    assert row == "0123456789abcdefghijklmnopqrstuvwxyz####"
    back = field_map_from_dict(field_map_to_dict(fmap))
    assert back.soil[0, :36].tolist() == list(range(36))
    assert (back.soil[0, 36:] == -1).all()  # beyond 35: known soil, unknown number


def test_rows_of_unequal_length_are_an_input_error() -> None:
    d = field_map_to_dict(small_map())
    d["navigable"] = ["0000", "111", "0000"]
    with pytest.raises(InputError, match="unequal"):
        field_map_from_dict(d)


def test_map_without_soil_writes_zero_rows() -> None:
    fmap = FieldMap(navigable=np.ones((2, 3), bool), cell_mm=25.0, field_mm=(75.0, 50.0))
    d = field_map_to_dict(fmap)
    assert d["soil"] == ["000", "000"]
    assert d["navigable"] == ["111", "111"]
    assert d["robot"] is None and d["dock"] is None and d["corners_px"] is None


@st.composite
def field_maps(draw: st.DrawFn) -> FieldMap:
    rows = draw(st.integers(1, 12))
    cols = draw(st.integers(1, 12))
    n_sub = draw(st.integers(0, 40))
    nav = draw(arrays(np.bool_, (rows, cols)))
    soil = draw(arrays(np.int16, (rows, cols), elements=st.integers(0, n_sub)))
    subs = tuple(
        Subfield(
            f"S{k}",
            np.argwhere(soil == k),
            (draw(st.floats(0, rows, width=32)), draw(st.floats(0, cols, width=32))),
            tuple(map(tuple, np.argwhere(nav)[: draw(st.integers(0, 3))].tolist())),
        )
        for k in range(1, n_sub + 1)
    )
    cell_mm = draw(st.sampled_from([10.0, 25.0, 50.0]))
    robot = None
    if draw(st.booleans()):
        robot = Pose(
            draw(st.floats(0, cols * cell_mm - 1, width=32)),
            draw(st.floats(0, rows * cell_mm - 1, width=32)),
            draw(st.floats(-179, 180, width=32)),
        )
    return FieldMap(
        navigable=nav,
        cell_mm=cell_mm,
        field_mm=(cols * cell_mm, rows * cell_mm),
        subfields=subs,
        soil=soil,
        robot=robot,
        dock=(draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))),
    )


@given(field_maps())
def test_round_trip_property(fmap: FieldMap) -> None:
    d = json.loads(json.dumps(field_map_to_dict(fmap)))
    back = field_map_from_dict(d)
    assert np.array_equal(back.navigable, fmap.navigable)
    # Labels beyond 35 come back as -1 ("soil, number not representable").
    expected_soil = np.where(fmap.soil > 35, -1, fmap.soil)
    assert np.array_equal(back.soil, expected_soil)
    assert [s.id for s in back.subfields] == [s.id for s in fmap.subfields]
    for a, b in zip(back.subfields, fmap.subfields, strict=True):
        assert np.array_equal(a.cells, b.cells) and a.viewpoints == b.viewpoints
        assert a.centroid == pytest.approx(b.centroid, abs=1e-3)
    assert back.dock == fmap.dock
    if fmap.robot is None:
        assert back.robot is None
    else:
        assert back.robot.x_mm == pytest.approx(fmap.robot.x_mm, abs=0.05)
        assert back.robot.heading_deg == pytest.approx(fmap.robot.heading_deg, abs=0.005)
        assert d["robot"]["cell"] == list(fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm))
    # Every character is what the documented table says.
    for r, row in enumerate(d["soil"]):
        for c, ch in enumerate(row):
            assert ch == soil_char(int(fmap.soil[r, c]))


def test_home_pose_is_the_robot_seen_else_the_dock_facing_up() -> None:
    from dataclasses import replace

    from core.grid import home_pose

    docked = replace(small_map(), robot=None)
    # Dock (1, 2) on 50 mm cells: its centre, facing up the field.
    assert home_pose(docked) == Pose(125.0, 75.0, 90.0)
    seen = replace(docked, robot=Pose(12.0, 34.0, -45.0))
    assert home_pose(seen) == Pose(12.0, 34.0, -45.0)
