"""Planning on field maps built from generated aerial photos, checked against their ground truth."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from test_planner import grid_graph, valid_step

from core import planner
from core.aerial import build_field_map
from core.grid import FieldMap, Pose
from core.motion import replay
from hardware.sim.aerial_image import AerialTruth, paper_scene, pose_on_path, render_aerial

SCENES = {
    "straight-down": {},
    "tilted-rotated": {"zoom": 0.6, "tilt_deg": 18.0, "tilt_axis_deg": 40.0, "rotation_deg": 25.0},
    "uneven-light-noise-jpeg": {
        "zoom": 0.55,
        "light_gradient": 0.35,
        "noise_sigma": 6.0,
        "jpeg_quality": 60,
        "rotation_deg": -12.0,
    },
    "tilted-clutter-robot": {
        "zoom": 0.55,
        "tilt_deg": 12.0,
        "rotation_deg": 170.0,
        "clutter": 2,
        "robot": "on-path",
        "seed": 3,
    },
}


@pytest.fixture(scope="module", params=sorted(SCENES))
def scene_map(request: pytest.FixtureRequest) -> tuple[FieldMap, AerialTruth]:
    kw = dict(SCENES[request.param])
    if kw.get("robot") == "on-path":
        kw["robot"] = pose_on_path(paper_scene(), 0.62)
    image, truth = render_aerial(paper_scene(**kw))
    return build_field_map(image), truth


def in_corridor(truth: AerialTruth, fmap: FieldMap, cells) -> np.ndarray:
    centres = np.array([fmap.cell_center_mm(c) for c in cells])
    return truth.centre_line_distance_mm(centres) < truth.path_mm / 2


def test_every_subfield_reachable_and_plans_minimal(scene_map) -> None:
    fmap, truth = scene_map
    assert fmap.dock is not None
    assert [s.id for s in fmap.subfields] == list(truth.subfield_ids)
    graph = grid_graph(fmap.navigable, 8)
    for sub in fmap.subfields:
        result = planner.plan(fmap, fmap.dock, sub.id, start_heading_deg=90.0)
        best = min(
            (
                nx.shortest_path_length(graph, fmap.dock, tuple(v))
                for v in sub.viewpoints
                if nx.has_path(graph, fmap.dock, tuple(v))
            ),
        )
        assert result.moves == best
        assert result.path[0] == fmap.dock and result.path[-1] == result.goal
        assert all(valid_step(fmap.navigable, a, b, 8) for a, b in itertools.pairwise(result.path))
        # The route never leaves the real path drawn in the photo.
        assert in_corridor(truth, fmap, result.path).all()
        x, y = fmap.cell_center_mm(fmap.dock)
        end = replay(Pose(x, y, 90.0), result.commands)
        gx, gy = fmap.cell_center_mm(result.goal)
        assert (end.x_mm, end.y_mm) == pytest.approx((gx, gy), abs=1e-6)


def test_smoothed_routes_stay_on_the_path(scene_map) -> None:
    fmap, truth = scene_map
    for sub in fmap.subfields:
        result = planner.plan(fmap, fmap.dock, sub.id, smooth=True)
        assert len(result.path) <= len(result.grid_path)
        for a, b in itertools.pairwise(result.path):
            t = np.linspace(0.0, 1.0, 400)[:, None]
            pa = np.array(fmap.cell_center_mm(a))
            pb = np.array(fmap.cell_center_mm(b))
            pts = pa + t * (pb - pa)
            # Densely sampled, the straight leg stays where the map lets the robot's centre
            # stand (its fine layer, one pixel at either end aside: those are the cell
            # centres the grid admits) and on the real path.
            assert fmap.free_fine is not None and fmap.fine_mm_per_px is not None
            mpp = fmap.fine_mm_per_px
            inner = np.minimum(np.hypot(*(pts - pa).T), np.hypot(*(pts - pb).T)) > mpp * 1.01
            px = np.floor(pts[inner][:, ::-1] / mpp).astype(int)
            assert fmap.free_fine[px[:, 0], px[:, 1]].all()
            assert (truth.centre_line_distance_mm(pts) < truth.path_mm / 2).all()


def test_trip_over_all_subfields(scene_map) -> None:
    fmap, _ = scene_map
    targets = {s.id: list(s.viewpoints) for s in fmap.subfields}
    trip = planner.order_trip(fmap.navigable, fmap.dock, targets)
    assert sorted(s for s, _ in trip) == sorted(targets)
    graph = grid_graph(fmap.navigable, 8)
    dist = dict(nx.all_pairs_shortest_path_length(graph))
    cells = [fmap.dock] + [c for _, c in trip]
    cost = sum(dist[a][b] for a, b in itertools.pairwise(cells))
    # Exact for five subfields: no order of nearest viewpoints does better.
    for order in itertools.permutations(targets):
        here, total = fmap.dock, 0
        for sid in order:
            v = min(targets[sid], key=lambda c, h=here: dist[h].get(tuple(c), 1 << 30))
            total += dist[here][tuple(v)]
            here = tuple(v)
        assert cost <= total


def test_plans_from_the_robot_marker() -> None:
    pose = pose_on_path(paper_scene(), 0.35)
    image, truth = render_aerial(paper_scene(zoom=0.6, rotation_deg=15, robot=pose, seed=4))
    fmap = build_field_map(image)
    assert fmap.robot is not None
    start = fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm)
    true_cell = fmap.cell_at_mm(truth.robot.x_mm, truth.robot.y_mm)
    assert max(abs(start[0] - true_cell[0]), abs(start[1] - true_cell[1])) <= 1
    # The robot hides the path under it; planning from where it stands still works.
    assert fmap.navigable[start]
    graph = grid_graph(fmap.navigable, 8)
    for sub in fmap.subfields:
        result = planner.plan(fmap, start, sub.id, start_heading_deg=fmap.robot.heading_deg)
        assert result.moves == min(
            nx.shortest_path_length(graph, start, tuple(v))
            for v in sub.viewpoints
            if nx.has_path(graph, start, tuple(v))
        )
