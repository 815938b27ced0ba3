"""Straight legs checked on the map's fine "robot centre may stand here" layer.

Against the generator's ground truth: the smoothed legs keep the robot's disc on the true
path (exact clearance from `AerialTruth`), and at the default 50 mm cells the diagonal legs
of the paper's rhombus become a few straight legs instead of a staircase.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import networkx as nx
import numpy as np
import pytest
from test_planner import grid_graph, segment_touches_square, valid_step

from core import planner
from core.aerial import AerialParams, build_field_map
from core.errors import PlanError
from core.grid import FieldMap, Pose, field_map_from_dict, field_map_to_dict
from core.mission import Stop
from core.motion import Forward, Rotate, replay
from core.planner import cell_ahead, plan_leg
from hardware.sim.aerial_image import AerialTruth, paper_scene, pose_on_path, render_aerial

SCENES = {
    "straight-down": ({}, {}),
    "tilted-rotated": (
        {"zoom": 0.6, "tilt_deg": 18.0, "tilt_axis_deg": 40.0, "rotation_deg": 25.0},
        {},
    ),
    "uneven-light-noise-jpeg": (
        {
            "zoom": 0.55,
            "light_gradient": 0.35,
            "noise_sigma": 6.0,
            "jpeg_quality": 60,
            "rotation_deg": -12.0,
        },
        {},
    ),
    "tilted-clutter-robot": (
        {"zoom": 0.55, "tilt_deg": 12.0, "rotation_deg": 170.0, "clutter": 2, "robot": 0.62},
        {},
    ),
    "wide-path-25mm-cells": ({"path_mm": 300.0, "seed": 5}, {"cell_mm": 25.0}),
    "40mm-cells-4mm-px": ({"rotation_deg": 7.0, "seed": 2}, {"cell_mm": 40.0, "mm_per_px": 4.0}),
}
# The true path's edge is sampled every millimetre by `AerialTruth.clearance_mm`.
TRUTH_TOL_MM = 1.0
# A single grid step between two navigable cells is the cell grid's own (only the cells'
# centres are checked, not the way between them): at the rhombus' inner vertices the
# clearance dips about 1.2 mm below the footprint's half-way between two such centres,
# inside the map's 5 mm clearance margin. Not a matter of smoothing; long legs get none.
GRID_STEP_TOL_MM = 2.5


@pytest.fixture(scope="module", params=sorted(SCENES))
def scene(request: pytest.FixtureRequest) -> tuple[str, FieldMap, AerialTruth]:
    scene_kw, params_kw = SCENES[request.param]
    kw = dict(scene_kw)
    if "robot" in kw:
        kw["robot"] = pose_on_path(paper_scene(), float(kw["robot"]))  # type: ignore[arg-type]
    image, truth = render_aerial(paper_scene(**kw))
    return request.param, build_field_map(image, AerialParams(**params_kw)), truth


def on_ground(truth: AerialTruth, xy_mm: np.ndarray) -> np.ndarray:
    """True clearance to what the robot may not cover: soil, and beyond the tape (the map's
    default edge overhang is the tape's measured width: the footprint may reach onto it)."""
    return truth.clearance_mm(xy_mm, overhang_mm=truth.tape_mm)


def worst_clearance(fmap: FieldMap, truth: AerialTruth, path) -> tuple[float, float]:
    """True clearance along the path: the least over its long legs, and over its grid steps."""
    long_min, step_min = math.inf, math.inf
    for a, b in itertools.pairwise(path):
        c = float(on_ground(truth, segment_points(fmap, [a, b])).min())
        if max(abs(a[0] - b[0]), abs(a[1] - b[1])) > 1:
            long_min = min(long_min, c)
        else:
            step_min = min(step_min, c)
    return long_min, step_min


def assert_on_path(fmap: FieldMap, truth: AerialTruth, path, what: object = None) -> None:
    long_min, step_min = worst_clearance(fmap, truth, path)
    assert long_min >= truth.robot_mm / 2 - TRUTH_TOL_MM, (what, long_min)
    assert step_min >= truth.robot_mm / 2 - GRID_STEP_TOL_MM, (what, step_min)


def segment_points(fmap: FieldMap, path, step_mm: float = 1.0) -> np.ndarray:
    """Points every `step_mm` along the straight legs between the path's cell centres."""
    out = []
    for a, b in itertools.pairwise(path):
        pa, pb = np.array(fmap.cell_center_mm(a)), np.array(fmap.cell_center_mm(b))
        n = max(2, math.ceil(np.linalg.norm(pb - pa) / step_mm) + 1)
        out.append(pa + np.linspace(0.0, 1.0, n)[:, None] * (pb - pa))
    return np.vstack(out) if out else np.zeros((0, 2))


def rotations(commands) -> int:
    return sum(isinstance(c, Rotate) for c in commands)


def long_legs(fmap: FieldMap, path) -> list[tuple]:
    return [
        (a, b) for a, b in itertools.pairwise(path) if max(abs(a[0] - b[0]), abs(a[1] - b[1])) > 1
    ]


# -- the fine layer itself --------------------------------------------------------------------


def test_the_map_keeps_its_fine_layer(scene) -> None:
    name, fmap, truth = scene
    params = AerialParams(**SCENES[name][1])
    assert fmap.free_fine is not None and fmap.fine_mm_per_px == params.mm_per_px
    assert fmap.free_fine.dtype == bool
    rows, cols = fmap.shape
    assert fmap.free_fine.shape == (
        round(rows * fmap.cell_mm / params.mm_per_px),
        round(cols * fmap.cell_mm / params.mm_per_px),
    )
    # Every pixel where the map lets the robot's centre stand, the robot truly fits (the
    # robot's own footprint, painted in as path where it stands, aside).
    ys, xs = np.nonzero(fmap.free_fine)
    pts = (np.stack([xs, ys], axis=1) + 0.5) * fmap.fine_mm_per_px
    if truth.robot is not None:
        far = np.hypot(pts[:, 0] - truth.robot.x_mm, pts[:, 1] - truth.robot.y_mm)
        pts = pts[far > truth.robot_mm]
    clearance = on_ground(truth, pts)
    assert clearance.min() >= truth.robot_mm / 2 - TRUTH_TOL_MM, clearance.min()
    # And it is not empty where the corridor is: the true band of centres is mostly there.
    assert fmap.free_fine.mean() > 0.02


def test_the_fine_layer_does_not_travel_in_json_and_smoothing_falls_back(scene) -> None:
    _name, fmap, _truth = scene
    back = field_map_from_dict(field_map_to_dict(fmap))
    assert back.free_fine is None and back.fine_per_cell is None
    assert np.array_equal(back.navigable, fmap.navigable)
    for sub in back.subfields:
        p = planner.plan(back, back.dock, sub.id, smooth=True)
        for a, b in itertools.pairwise(p.path):
            cells = planner.line_cells(a, b)
            assert back.navigable[cells[:, 0], cells[:, 1]].all()


# -- smoothed legs against the truth ------------------------------------------------------------


def test_smoothed_legs_keep_the_robot_on_the_true_path(scene) -> None:
    _name, fmap, truth = scene
    rng = np.random.default_rng(11)
    free = np.argwhere(fmap.navigable)
    dist = planner.distance_field(fmap.navigable, fmap.dock)
    reach = [tuple(map(int, c)) for c in free if dist[tuple(c)] >= 0]
    goals: list[tuple] = [(fmap.dock, s.id) for s in fmap.subfields]
    for i in rng.choice(len(reach), size=(20, 2)):
        goals.append((reach[i[0]], reach[i[1]]))
    used_fine = 0
    for start, goal in goals:
        p = planner.plan(fmap, start, goal, smooth=True)
        assert p.path[0] == p.grid_path[0] and p.path[-1] == p.grid_path[-1]
        assert_on_path(fmap, truth, p.path, (start, goal))
        used_fine += any(
            not fmap.navigable[c[0], c[1]].all()
            for a, b in long_legs(fmap, p.path)
            for c in [planner.line_cells(a, b).T]
        )
        # The commands still take the robot from the start cell's centre to the goal's.
        x, y = fmap.cell_center_mm(p.path[0])
        end = replay(Pose(x, y, 0.0), p.commands)
        gx, gy = fmap.cell_center_mm(p.goal)
        assert math.hypot(end.x_mm - gx, end.y_mm - gy) < 1e-6
        assert p.length_mm <= planner.path_length_cells(p.grid_path) * fmap.cell_mm + 1e-6
    # Somewhere the fine layer let a leg cross cells the cell grid would have refused.
    assert used_fine > 0


def test_paper_field_at_50mm_cells_drives_the_diagonals_straight() -> None:
    image, truth = render_aerial(paper_scene())
    fmap = build_field_map(image)
    assert fmap.cell_mm == 50.0 and fmap.free_fine is not None
    # The route from the dock (the rhombus' bottom vertex) to any subfield follows at most
    # two of the rhombus' straight edges: one turn at the start, at most one at the vertex
    # between them, at most one for stepping from a vertex cell into the band and one at
    # the end per edge: 1 + 2 * 2 = 5 rotations. The staircase needs one per 50 mm step.
    for sub in fmap.subfields:
        rough = planner.plan(fmap, fmap.dock, sub.id, start_heading_deg=90.0)
        smooth = planner.plan(fmap, fmap.dock, sub.id, start_heading_deg=90.0, smooth=True)
        assert smooth.goal == rough.goal
        assert rotations(smooth.commands) <= 5, (sub.id, smooth.commands)
        assert rotations(smooth.commands) <= rotations(rough.commands)
        if rotations(rough.commands) > 6:
            assert rotations(smooth.commands) * 4 <= rotations(rough.commands)
        forwards = [c.mm for c in smooth.commands if isinstance(c, Forward)]
        assert sum(forwards) == pytest.approx(smooth.length_mm)
        assert_on_path(fmap, truth, smooth.path, sub.id)
    # The diagonal subfields' routes (S1, S2 top corners) really were staircases before.
    assert rotations(planner.plan(fmap, fmap.dock, "S2", start_heading_deg=90.0).commands) > 12


def test_legs_of_a_trip_use_the_fine_layer_and_avoid_cells_blocked_on_the_trip() -> None:
    image, truth = render_aerial(paper_scene())
    fmap = build_field_map(image)
    x, y = fmap.cell_center_mm(fmap.dock)
    stop = Stop(fmap.subfield("S2").viewpoints[0], "S2", None)
    leg = plan_leg(fmap, Pose(x, y, 90.0), stop, max_leg_mm=None)
    assert rotations(leg.commands) <= 5
    # Block a navigable cell the first long leg crosses: the fine layer closes there too.
    a, b = long_legs(fmap, leg.path)[0]
    crossed = [tuple(map(int, c)) for c in planner.line_cells(a, b)]
    blocked = next(c for c in crossed[len(crossed) // 2 :] if fmap.navigable[c])
    grid = fmap.navigable.copy()
    grid[blocked] = False
    fine = fmap.fine_free(grid)
    assert fine is not None and fmap.free_fine is not None
    assert (fine <= fmap.free_fine).all() and fine.sum() < fmap.free_fine.sum()
    leg2 = plan_leg(fmap, Pose(x, y, 90.0), stop, navigable=grid, max_leg_mm=None)
    pts = segment_points(fmap, leg2.path)
    cells = {fmap.cell_at_mm(px, py) for px, py in pts}
    assert blocked not in cells
    assert_on_path(fmap, truth, leg2.path)
    # A long leg cut into parts no longer than max_leg_mm drives the same line.
    leg3 = plan_leg(fmap, Pose(x, y, 90.0), stop, max_leg_mm=200.0)
    assert leg3.path == leg.path
    assert all(c.mm <= 200.0 + 1e-6 for c in leg3.commands if isinstance(c, Forward))


def test_cell_ahead_on_a_long_leg_is_a_navigable_cell_ahead_of_the_robot() -> None:
    image, _truth = render_aerial(paper_scene())
    fmap = build_field_map(image)
    x, y = fmap.cell_center_mm(fmap.dock)
    leg = plan_leg(fmap, Pose(x, y, 90.0), Stop(fmap.subfield("S2").viewpoints[0], "S2"))
    a, b = long_legs(fmap, leg.path)[0]
    (ax, ay), (bx, by) = fmap.cell_center_mm(a), fmap.cell_center_mm(b)
    heading = math.degrees(math.atan2(-(by - ay), bx - ax))
    for f in (0.0, 0.3, 0.55, 0.8):
        pose = Pose(ax + f * (bx - ax), ay + f * (by - ay), heading)
        ahead = cell_ahead(fmap, pose, leg.path)
        assert ahead is not None and fmap.navigable[ahead]
        here = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
        assert ahead != here
        # Ahead: the cell's centre lies in front of the robot, within two cells.
        cx, cy = fmap.cell_center_mm(ahead)
        along = (cx - pose.x_mm) * math.cos(math.radians(heading)) - (cy - pose.y_mm) * math.sin(
            math.radians(heading)
        )
        assert 0 < along <= 2.5 * fmap.cell_mm


# -- the supercover of a segment between real points --------------------------------------------


def _touches(p0, p1, r: int, c: int, eps: float = 1e-12) -> bool:
    """Liang-Barsky: does the segment meet the closed square [r, r+1] x [c, c+1]?"""
    (y0, x0), (y1, x1) = p0, p1
    t0, t1 = 0.0, 1.0
    for p, q in (
        (-(x1 - x0), x0 - c),
        (x1 - x0, c + 1 - x0),
        (-(y1 - y0), y0 - r),
        (y1 - y0, r + 1 - y0),
    ):
        if abs(p) < eps:
            if q < -eps:
                return False
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
    return t0 <= t1 + 1e-9


def test_segment_pixels_is_the_exact_supercover() -> None:
    rng = np.random.default_rng(3)
    cases = [((0.5, 0.5), (0.5, 7.5)), ((2.0, 2.0), (6.0, 6.0)), ((1.0, 3.0), (5.0, 3.0))]
    cases += [(tuple(rng.uniform(0, 12, 2)), tuple(rng.uniform(0, 12, 2))) for _ in range(150)]
    # End points on pixel corners and edges, as cell centres are on an even-sized fine grid.
    cases += [
        (tuple(rng.integers(0, 12, 2).astype(float)), tuple(rng.integers(0, 12, 2) / 2.0))
        for _ in range(150)
    ]
    for p0, p1 in cases:
        got = {tuple(map(int, v)) for v in planner.segment_pixels(p0, p1)}
        want = {(r, c) for r in range(-1, 14) for c in range(-1, 14) if _touches(p0, p1, r, c)}
        assert got == want, (p0, p1, got ^ want)


def test_segment_pixels_between_cell_centres_is_line_cells() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        a, b = tuple(rng.integers(0, 30, 2)), tuple(rng.integers(0, 30, 2))
        got = {tuple(map(int, v)) for v in planner.segment_pixels(np.add(a, 0.5), np.add(b, 0.5))}
        want = {tuple(map(int, v)) for v in planner.line_cells(a, b)}
        assert got == want


def test_fine_sight_on_a_hand_made_layer() -> None:
    # Cells of 4 pixels; a free diagonal band 3 pixels wide, no whole cell free along it.
    n = 40
    yy, xx = np.mgrid[0:n, 0:n] + 0.5
    fine = np.abs(yy - xx) <= 1.6
    cells = np.zeros((10, 10), bool)
    for k in range(10):
        cells[k, k] = True
    assert planner.fine_line_of_sight(fine, 4.0, (0, 0), (9, 9))
    assert not planner.line_of_sight(np.zeros((10, 10), bool) | cells, (0, 0), (9, 8))
    assert not planner.fine_line_of_sight(fine, 4.0, (0, 0), (9, 7))
    # Off the layer's edge is not free.
    assert not planner.fine_line_of_sight(fine, 4.0, (0, 0), (12, 12))
    path = [(k, k) for k in range(10)]
    assert planner.smooth_path(path, cells, fine=fine, fine_per_cell=4.0) == [(0, 0), (9, 9)]
    with pytest.raises(PlanError):
        planner.smooth_path(path, cells, fine=fine)


def clear_on_cells(grid: np.ndarray, a, b) -> bool:
    """Whether every cell whose closed square the segment between centres meets is navigable
    (exact clipping per cell, not the planner's supercover)."""
    box = itertools.product(
        range(max(min(a[0], b[0]) - 1, 0), min(max(a[0], b[0]) + 2, grid.shape[0])),
        range(max(min(a[1], b[1]) - 1, 0), min(max(a[1], b[1]) + 2, grid.shape[1])),
    )
    return all(grid[r, c] for r, c in box if segment_touches_square(a, b, r, c))


def test_a_map_without_the_fine_layer_is_unchanged() -> None:
    """Without the fine layer a route is the plain cell-grid one: a shortest path to S2's
    nearest viewpoint, smoothed into legs clear on the cells, each as long as they allow."""
    image, _truth = render_aerial(paper_scene())
    fmap = dataclasses.replace(build_field_map(image), free_fine=None, fine_mm_per_px=None)
    grid = fmap.navigable
    p = planner.plan(fmap, fmap.dock, "S2", start_heading_deg=90.0, smooth=True)
    # The goal: the viewpoint of S2 nearest the dock in moves, by an independent search.
    moves = nx.single_source_shortest_path_length(grid_graph(grid, 8), fmap.dock)
    views = {(int(r), int(c)) for r, c in fmap.subfield("S2").viewpoints}
    nearest = min(moves[v] for v in views if v in moves)
    assert p.goal in views
    assert moves[p.goal] == nearest == p.moves
    # The grid path: legal moves from the dock, as many as the search says.
    cells = list(p.grid_path)
    assert cells[0] == fmap.dock and cells[-1] == p.goal and len(cells) == nearest + 1
    assert all(valid_step(grid, a, b, 8) for a, b in itertools.pairwise(cells))
    # The legs: cells of the grid path in its order, each clear on the cells and as long as
    # the cells allow (the grid path's next cell is out of sight); fewer than its steps.
    at = [cells.index(w) for w in p.path]
    assert at[0] == 0 and at[-1] == len(cells) - 1
    assert all(i < j for i, j in itertools.pairwise(at))
    assert len(p.path) < len(cells)
    for i, j in itertools.pairwise(at):
        assert clear_on_cells(grid, cells[i], cells[j]), (cells[i], cells[j])
        if j < len(cells) - 1:
            assert not clear_on_cells(grid, cells[i], cells[j + 1]), (cells[i], cells[j + 1])
