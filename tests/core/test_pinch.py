"""Pinch points and reachability on the paper's field, against the generator's ground truth.

The truth says where the robot truly fits (`AerialTruth.clearance_mm`, with the tape as
ground: the footprint may overhang it) and where each narrowing is and how wide. Which
cells can reach which is checked by an independent search (networkx on the cell grid,
scipy.ndimage.label on the true free space), never by the planner itself.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from scipy import ndimage

from core.aerial import AerialParams, build_field_map
from core.grid import FieldMap, Pinch
from core.pinch import skeleton
from core.planner import UnreachableError, plan
from hardware.sim.aerial_image import AerialTruth, paper_scene, render_aerial

pytestmark = pytest.mark.timeout(120)

NEEDED_MM = 160.0 + 2 * 5.0  # the Firebird V and the default clearance on both sides
WIDTH_TOL_MM = 10.0


def cell_graph(navigable: np.ndarray) -> nx.Graph:
    """The planner's moves on a grid: 8 neighbours, a diagonal only past two free cells."""
    g = nx.Graph()
    free = {(int(r), int(c)) for r, c in np.argwhere(navigable)}
    g.add_nodes_from(free)
    for r, c in free:
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            n = (r + dr, c + dc)
            if n not in free:
                continue
            if dr and dc and not ((r + dr, c) in free and (r, c + dc) in free):
                continue
            g.add_edge((r, c), n)
    return g


def viewpoint_sets(fmap: FieldMap) -> dict[str, set[tuple[int, int]]]:
    return {s.id: {tuple(map(int, v)) for v in s.viewpoints} for s in fmap.subfields}


TRUE_MM_PER_PX = 2.0


def true_free(truth: AerialTruth) -> np.ndarray:
    """8-connected labels of where the robot's centre truly fits (0: it does not).

    The true path raster with the tape round it as ground, eroded by the robot's disc
    through scipy's exact distance transform (2 mm pixels; 2 mm given back for them).
    """
    ground = truth.path_mask(TRUE_MM_PER_PX)
    band = round(truth.tape_mm / TRUE_MM_PER_PX)
    ground = np.pad(ground, band, constant_values=True)
    clearance = ndimage.distance_transform_edt(np.pad(ground, 1)) * TRUE_MM_PER_PX
    free = clearance[1:-1, 1:-1] >= truth.robot_mm / 2 - TRUE_MM_PER_PX
    labels, _n = ndimage.label(free, structure=np.ones((3, 3)))
    return labels


def true_label(labels: np.ndarray, fmap: FieldMap, cell: tuple[int, int]) -> int:
    x, y = fmap.cell_center_mm(cell)
    band = (labels.shape[0] - round(fmap.field_mm[1] / TRUE_MM_PER_PX)) // 2
    return int(labels[int(y // TRUE_MM_PER_PX) + band, int(x // TRUE_MM_PER_PX) + band])


def near(p: Pinch, x: float, y: float, cell_mm: float = 50.0) -> bool:
    return math.hypot(p.x_mm - x, p.y_mm - y) <= cell_mm


# -- the paper's field as the paper lays it out ----------------------------------------------


@pytest.fixture(scope="module")
def paper() -> tuple[np.ndarray, AerialTruth]:
    return render_aerial(paper_scene())


def test_the_paper_field_is_one_loop_and_every_subfield_is_reached_from_anywhere(paper) -> None:
    image, _truth = paper
    fmap = build_field_map(image)
    assert fmap.pinch_points == ()
    g = cell_graph(fmap.navigable)
    parts = list(nx.connected_components(g))
    assert len(parts) == 1 and len(parts[0]) == int(fmap.navigable.sum())
    # A loop round the centre bed: the grid graph has a cycle through all four vertices.
    assert nx.cycle_basis(g)
    views = viewpoint_sets(fmap)
    assert all(views[sid] & parts[0] for sid in views)
    # The planner agrees, from every eighth navigable cell to every subfield.
    for start in sorted(parts[0])[::8]:
        for sid in views:
            assert plan(fmap, start, sid).goal in views[sid]


def test_with_the_edge_a_wall_the_vertices_split_the_map_where_the_truth_does(paper) -> None:
    image, truth = paper
    fmap = build_field_map(image, AerialParams(edge_overhang_mm=0.0))
    parts = list(nx.connected_components(cell_graph(fmap.navigable)))
    assert len(parts) == 4
    # The true gaps: on each vertex's axis, between the tape (now a wall) and the corner of
    # the centre bed, sampled every 0.5 mm; the widest disc that fits there is the passage.
    truths = []
    for axis, (x0, y0), (dx, dy) in (
        ("top", (1000.0, 0.0), (0.0, 1.0)),
        ("bottom", (1000.0, 1600.0), (0.0, -1.0)),
        ("left", (0.0, 800.0), (1.0, 0.0)),
        ("right", (2000.0, 800.0), (-1.0, 0.0)),
    ):
        t = np.arange(0.5, 300.0, 0.5)
        pts = np.stack([x0 + t * dx, y0 + t * dy], axis=1)
        c = truth.clearance_mm(pts)
        k = int(np.argmax(c))
        truths.append((axis, pts[k], 2.0 * c[k]))
    assert len(fmap.pinch_points) == 4
    for axis, (x, y), width in truths:
        found = [p for p in fmap.pinch_points if near(p, x, y)]
        assert len(found) == 1, (axis, fmap.pinch_points)
        assert found[0].width_mm == pytest.approx(width, abs=WIDTH_TOL_MM), axis
    # Top and bottom are too narrow for the robot (160 mm); left and right are wide enough
    # (200 mm) but the 30 mm band of centres there holds no 50 mm cell.
    assert truths[0][2] < NEEDED_MM < truths[2][2]


def test_an_unreachable_subfield_says_where_and_by_how_much(paper) -> None:
    image, _truth = paper
    fmap = build_field_map(image, AerialParams(edge_overhang_mm=0.0))
    with pytest.raises(UnreachableError) as err:
        plan(fmap, (8, 10), "S2")
    e = err.value
    assert e.pinch is not None and near(e.pinch, 1000.0, 80.0)
    assert e.pinch.width_mm == pytest.approx(160.0, abs=WIDTH_TOL_MM)
    text = str(e)
    assert text.startswith("subfield S2 cannot be reached from start (8, 10): the path narrows")
    assert "the robot needs 170 mm (robot 160 mm + 2 x clearance 5 mm)" in text
    assert "--robot-mm 160 + 2 x --clearance-mm 5" in e.describe(options=True)
    assert "field's edge" in text and "\n" not in text


# -- narrowed passages of known width -------------------------------------------------------

# (narrowings, scene options, map options). Mid-arm fractions: 0.125 top-right arm,
# 0.375 bottom-right, 0.625 bottom-left, 0.875 top-left.
CASES = {
    "one-on-the-loop": (((0.375, 120.0),), {}, {}),
    "two-cut-the-top-off": (((0.125, 140.0), (0.875, 100.0)), {}, {}),
    "tilted-noisy-jpeg": (
        ((0.125, 150.0), (0.625, 60.0)),
        {
            "zoom": 0.6,
            "tilt_deg": 12.0,
            "rotation_deg": 9.0,
            "noise_sigma": 5.0,
            "jpeg_quality": 70,
        },
        {},
    ),
    "25mm-cells": (((0.875, 130.0), (0.375, 150.0)), {"seed": 3}, {"cell_mm": 25.0}),
    "wide-enough": (((0.125, 200.0),), {}, {}),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def narrowed(request: pytest.FixtureRequest) -> tuple[str, FieldMap, AerialTruth]:
    narrowings, scene_kw, params_kw = CASES[request.param]
    image, truth = render_aerial(paper_scene(narrowings=narrowings, **scene_kw))
    return request.param, build_field_map(image, AerialParams(**params_kw)), truth


def test_each_narrowing_too_narrow_for_the_robot_is_a_pinch_point(narrowed) -> None:
    name, fmap, truth = narrowed
    for x, y, width in truth.narrowings_mm:
        found = [p for p in fmap.pinch_points if near(p, x, y, max(50.0, fmap.cell_mm))]
        if width > NEEDED_MM:
            # Wide enough for the robot: a pinch only where no chain of cells gets through
            # (50 mm cells need 200 + 50 mm here), and then measured as truly as the others.
            assert all(p.width_mm >= NEEDED_MM for p in found), (name, found)
        else:
            assert len(found) == 1, (name, (x, y, width), fmap.pinch_points)
            assert math.hypot(found[0].x_mm - x, found[0].y_mm - y) <= fmap.cell_mm * math.sqrt(2)
        for p in found:
            assert p.width_mm == pytest.approx(width, abs=WIDTH_TOL_MM), (name, width)
    # Nowhere else: every pinch point is one of the narrowings.
    for p in fmap.pinch_points:
        assert any(near(p, x, y, 100.0) for x, y, _w in truth.narrowings_mm), (name, p)


def test_subfields_are_reachable_exactly_when_the_truth_says(narrowed) -> None:
    name, fmap, truth = narrowed
    labels = true_free(truth)
    views = viewpoint_sets(fmap)
    g = cell_graph(fmap.navigable)
    assert fmap.dock is not None
    home = nx.node_connected_component(g, fmap.dock)
    home_truth = true_label(labels, fmap, fmap.dock)
    assert home_truth > 0
    for sid, cells in views.items():
        # Truly reachable: some viewpoint of it lies in the dock's part of the true free space.
        truly = any(true_label(labels, fmap, v) == home_truth for v in cells)
        on_map = bool(cells & home)
        assert on_map == truly, (name, sid)
        if on_map:
            assert plan(fmap, fmap.dock, sid).goal in cells
        else:
            with pytest.raises(UnreachableError) as err:
                plan(fmap, fmap.dock, sid)
            pinch = err.value.pinch
            assert pinch is not None
            closest = min(
                truth.narrowings_mm, key=lambda n: math.hypot(n[0] - pinch.x_mm, n[1] - pinch.y_mm)
            )
            assert math.hypot(closest[0] - pinch.x_mm, closest[1] - pinch.y_mm) <= 50.0 * math.sqrt(
                2
            )
            assert pinch.width_mm == pytest.approx(closest[2], abs=WIDTH_TOL_MM)


def test_a_goal_cut_off_by_two_narrowings_names_the_wider_one() -> None:
    # The top vertex is cut off by 140 mm on one side and 100 mm on the other: the widest
    # way in passes the 140 mm one, and that is the narrowest point on it.
    image, truth = render_aerial(paper_scene(narrowings=((0.125, 140.0), (0.875, 100.0))))
    fmap = build_field_map(image)
    assert fmap.dock is not None
    with pytest.raises(UnreachableError) as err:
        plan(fmap, fmap.dock, (1, 20))
    (x, y, width), _other = truth.narrowings_mm
    pinch = err.value.pinch
    assert pinch is not None and math.hypot(pinch.x_mm - x, pinch.y_mm - y) <= 50.0
    assert pinch.width_mm == pytest.approx(width, abs=WIDTH_TOL_MM)


# -- the medial axis ------------------------------------------------------------------------


def test_skeleton_keeps_components_and_holes_and_is_thin() -> None:
    mask = np.zeros((60, 80), bool)
    mask[5:55, 5:75] = True
    mask[20:40, 25:55] = False  # a ring
    mask[2:8, 60:70] = True
    axis = skeleton(mask)
    assert (axis <= mask).all()
    _, n_mask = ndimage.label(mask, structure=np.ones((3, 3)))
    _, n_axis = ndimage.label(axis, structure=np.ones((3, 3)))
    holes_mask = ndimage.label(~mask)[1] - 1
    holes_axis = ndimage.label(~axis)[1] - 1
    assert n_mask == n_axis == 1 and holes_mask == holes_axis == 1
    # One pixel wide: no 2 x 2 block of axis pixels.
    blocks = axis[:-1, :-1] & axis[1:, :-1] & axis[:-1, 1:] & axis[1:, 1:]
    assert not blocks.any()
