"""The aerial pipeline against the generator's ground truth: the geometry it drew."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from core.aerial import AerialParams, analyse_field, build_field_map
from core.errors import FieldNotFoundError, InputError
from core.grid import FieldMap, Pose
from hardware.sim.aerial_image import AerialTruth, paper_scene, pose_on_path, render_aerial

BASE = paper_scene()

# Camera viewpoints and lightings: straight down, tilted and rolled, dim and noisy,
# cluttered with JPEG loss, small and off-centre, hard light from the other side.
SCENES = {
    "straight": paper_scene(),
    "tilted": paper_scene(
        zoom=0.6, tilt_deg=25, tilt_axis_deg=30, rotation_deg=20, robot=pose_on_path(BASE, 0.6)
    ),
    "dim-noisy": paper_scene(
        zoom=0.55,
        rotation_deg=-30,
        light_gradient=0.45,
        noise_sigma=10,
        robot=pose_on_path(BASE, 0.85),
        seed=3,
    ),
    "clutter-jpeg": paper_scene(
        zoom=0.6,
        tilt_deg=15,
        rotation_deg=8,
        noise_sigma=5,
        light_gradient=0.25,
        clutter=3,
        jpeg_quality=60,
        robot=pose_on_path(BASE, 0.1),
        seed=5,
    ),
    "far-off-centre": paper_scene(
        zoom=0.45,
        pan=(0.1, -0.05),
        rotation_deg=40,
        tilt_deg=10,
        tilt_axis_deg=100,
        noise_sigma=4,
        jpeg_quality=75,
        light_gradient=0.35,
        light_angle_deg=200,
        clutter=2,
        seed=9,
    ),
}


def components(mask: np.ndarray) -> np.ndarray:
    """4-connected component labels of a boolean grid (0 = not in the mask), by plain BFS.

    4-connected reachability implies 8-connected reachability without corner cutting,
    so whatever the planner's connectivity, these cells are reachable from each other.
    """
    labels = np.zeros(mask.shape, np.int32)
    rows, cols = mask.shape
    n = 0
    for start in zip(*np.nonzero(mask), strict=True):
        if labels[start]:
            continue
        n += 1
        labels[start] = n
        queue = deque([start])
        while queue:
            r, c = queue.popleft()
            for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= nr < rows and 0 <= nc < cols and mask[nr, nc] and not labels[nr, nc]:
                    labels[nr, nc] = n
                    queue.append((nr, nc))
    return labels


@pytest.fixture(scope="module", params=sorted(SCENES))
def case(request: pytest.FixtureRequest) -> tuple[str, FieldMap, AerialTruth]:
    image, truth = render_aerial(SCENES[request.param])
    return request.param, build_field_map(image), truth


def _cell_centres_mm(fmap: FieldMap, cells: np.ndarray) -> np.ndarray:
    return np.stack([(cells[:, 1] + 0.5) * fmap.cell_mm, (cells[:, 0] + 0.5) * fmap.cell_mm], 1)


def on_ground(truth: AerialTruth, xy_mm: np.ndarray) -> np.ndarray:
    """True clearance of each point to what the robot may not cover: soil, and beyond the
    tape. The map's default edge overhang is the tape's measured width, so the footprint
    may reach onto the tape (the paper's path meets it at every vertex)."""
    return truth.clearance_mm(xy_mm, overhang_mm=truth.tape_mm)


def test_corners_within_a_pixel_of_truth(case: tuple[str, FieldMap, AerialTruth]) -> None:
    _name, fmap, truth = case
    assert fmap.corners_px is not None
    error = np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1)
    assert error.max() < 1.0, error


def test_five_subfields_match_the_true_soil(case: tuple[str, FieldMap, AerialTruth]) -> None:
    _name, fmap, truth = case
    assert [s.id for s in fmap.subfields] == list(truth.subfield_ids)
    true_labels = truth.soil_labels(fmap.cell_mm)  # sampled at cell centres
    assert fmap.soil is not None
    for k, sub in enumerate(fmap.subfields, start=1):
        found, true = fmap.soil == k, true_labels == k
        iou = (found & true).sum() / (found | true).sum()
        assert iou > 0.9, (sub.id, iou)
        cells = np.zeros_like(found)
        cells[sub.cells[:, 0], sub.cells[:, 1]] = True
        assert np.array_equal(cells, found)
        true_centroid = np.argwhere(true).mean(axis=0)
        assert np.allclose(sub.centroid, true_centroid, atol=0.5), (sub.id, sub.centroid)


def test_no_navigable_cell_lets_the_robot_touch_soil(
    case: tuple[str, FieldMap, AerialTruth],
) -> None:
    _name, fmap, truth = case
    free = fmap.navigable.copy()
    if truth.robot is not None:
        # The robot's own cell is plannable because the robot stands in it (where it
        # truly fits); its centre may be nearer the soil. Checked separately below.
        assert fmap.robot is not None
        free[fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm)] = False
        where = np.array([[truth.robot.x_mm, truth.robot.y_mm]])
        assert on_ground(truth, where)[0] >= truth.robot_mm / 2
    cells = np.argwhere(free)
    clearance = on_ground(truth, _cell_centres_mm(fmap, cells))
    # 1 mm: the edge of the true path is sampled every millimetre.
    worst = cells[np.argmin(clearance)]
    assert clearance.min() >= truth.robot_mm / 2 - 1.0, (worst, clearance.min())


def test_most_of_the_true_corridor_is_navigable(case: tuple[str, FieldMap, AerialTruth]) -> None:
    _name, fmap, truth = case
    rows, cols = fmap.shape
    every = np.argwhere(np.ones((rows, cols), bool))
    clearance = on_ground(truth, _cell_centres_mm(fmap, every)).reshape(rows, cols)
    roomy = clearance >= truth.robot_mm / 2 + 10.0  # clearly room for the robot
    assert roomy.sum() > 100
    assert (fmap.navigable & roomy).sum() >= 0.95 * roomy.sum()


def test_every_subfield_is_seen_from_cells_reachable_from_the_dock(
    case: tuple[str, FieldMap, AerialTruth],
) -> None:
    _name, fmap, truth = case
    assert fmap.dock is not None and fmap.navigable[fmap.dock]
    labels = components(fmap.navigable)
    home = labels[fmap.dock]
    true_labels = truth.soil_labels(2.0)
    for k, sub in enumerate(fmap.subfields, start=1):
        assert sub.viewpoints, sub.id
        assert any(labels[v] == home for v in sub.viewpoints), sub.id
        for r, c in sub.viewpoints:
            assert fmap.navigable[r, c]
            # The camera sees this soil: within one robot diameter of the true region
            # (give or take two pixels of the 5 mm rectified image the edge was found on).
            x, y = (c + 0.5) * fmap.cell_mm, (r + 0.5) * fmap.cell_mm
            y0, x0 = int(max(0, y - 170) // 2), int(max(0, x - 170) // 2)
            yy, xx = np.nonzero(true_labels[y0 : y0 + 170, x0 : x0 + 170] == k)
            d = np.hypot((xx + x0 + 0.5) * 2 - x, (yy + y0 + 0.5) * 2 - y).min()
            assert d <= truth.robot_mm + 10.0, (sub.id, (r, c), d)


def test_robot_pose_from_its_marker(case: tuple[str, FieldMap, AerialTruth]) -> None:
    _name, fmap, truth = case
    if truth.robot is None:
        assert fmap.robot is None
        return
    assert fmap.robot is not None
    assert math.hypot(fmap.robot.x_mm - truth.robot.x_mm, fmap.robot.y_mm - truth.robot.y_mm) < 6
    turn = (fmap.robot.heading_deg - truth.robot.heading_deg + 180.0) % 360.0 - 180.0
    assert abs(turn) < 3.0


@pytest.mark.parametrize("name", sorted(n for n, s in SCENES.items() if s.robot is not None))
def test_the_robot_does_not_block_planning_where_it_stands(name: str) -> None:
    image, truth = render_aerial(SCENES[name])
    fmap = build_field_map(image)
    cell = fmap.cell_at_mm(truth.robot.x_mm, truth.robot.y_mm)
    assert fmap.navigable[cell]
    labels = components(fmap.navigable)
    assert labels[cell] == labels[fmap.dock]


def test_robot_on_a_cell_corner_next_to_the_tape_can_start_a_plan() -> None:
    # Near the bottom vertex of a rhombus turned 100 mm inside the edge, with the edge a
    # wall (no overhang), the robot is 90 mm from the tape (room enough), but the centre
    # of the cell it stands in is only 75 mm from it: too close for a footprint.
    pose = Pose(1010.0, 1510.0, 90.0)
    image, truth = render_aerial(paper_scene(robot=pose, zoom=0.6, vertex_inset_mm=100.0))
    assert truth.clearance_mm(np.array([[pose.x_mm, pose.y_mm]]))[0] >= 80
    fmap = build_field_map(image, AerialParams(edge_overhang_mm=0.0))
    cell = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    assert truth.clearance_mm(_cell_centres_mm(fmap, np.array([cell])))[0] < 80
    assert fmap.navigable[cell]
    labels = components(fmap.navigable)
    assert (labels == labels[cell]).sum() > 100  # joined to the loop, not an island


def test_the_robot_would_block_its_cell_if_it_were_not_recognised() -> None:
    # Same photo, marker looked for under an id it does not carry: the robot's body hides
    # the path, so the plannable cell there really comes from recognising it.
    scene = paper_scene(robot=pose_on_path(BASE, 0.6))
    image, truth = render_aerial(scene)
    blind = build_field_map(image, AerialParams(marker_id=scene.marker_id + 1))
    assert blind.robot is None
    assert not blind.navigable[blind.cell_at_mm(truth.robot.x_mm, truth.robot.y_mm)]
    # ... and its dark body is no subfield: smaller than a footprint once the marker shows.
    assert len(blind.subfields) == 5


def test_dock_defaults_to_the_navigable_cell_nearest_the_bottom_middle() -> None:
    image, _truth = render_aerial(BASE)
    fmap = build_field_map(image)
    assert fmap.dock is not None
    free = np.argwhere(fmap.navigable)
    d = np.hypot((free[:, 0] + 0.5) * 50 - 1600, (free[:, 1] + 0.5) * 50 - 1000)
    assert math.isclose(
        d.min(), math.hypot((fmap.dock[0] + 0.5) * 50 - 1600, (fmap.dock[1] + 0.5) * 50 - 1000)
    )
    assert fmap.robot is None


def test_configured_dock_is_the_robots_pose_without_a_marker() -> None:
    image, _truth = render_aerial(BASE)
    fmap = build_field_map(image, AerialParams(dock_mm=(1000.0, 1500.0)))
    assert fmap.dock == (30, 20)
    assert fmap.robot is not None
    assert (fmap.robot.x_mm, fmap.robot.y_mm, fmap.robot.heading_deg) == (1000.0, 1500.0, 90.0)
    with pytest.raises(InputError, match="outside the field"):
        build_field_map(image, AerialParams(dock_mm=(2500.0, 100.0)))


def test_other_field_size_cell_size_and_resolution() -> None:
    # A 3 x 1.2 m field, 60 mm cells (not a divisor of the field) at 4 mm per pixel.
    scene = paper_scene(field_mm=(3000.0, 1200.0), zoom=0.75, rotation_deg=-10, seed=11)
    image, truth = render_aerial(scene)
    params = AerialParams(field_mm=(3000.0, 1200.0), cell_mm=60.0, mm_per_px=4.0)
    fmap = build_field_map(image, params)
    assert fmap.shape == (20, 50)
    assert np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1).max() < 1.0
    assert len(fmap.subfields) == 5
    cells = np.argwhere(fmap.navigable)
    assert on_ground(truth, _cell_centres_mm(fmap, cells)).min() >= 79.0


def test_grey_and_bgra_images_are_accepted() -> None:
    import cv2

    image, truth = render_aerial(BASE)
    for variant in (
        cv2.cvtColor(image, cv2.COLOR_BGR2GRAY),
        cv2.cvtColor(image, cv2.COLOR_BGR2BGRA),
    ):
        fmap = build_field_map(variant)
        assert np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1).max() < 1.0


def test_given_threshold_is_used() -> None:
    image, _truth = render_aerial(BASE)
    otsu = analyse_field(image)
    assert 60 < otsu.threshold < 220
    # A threshold above every path pixel leaves nothing navigable.
    none = analyse_field(image, AerialParams(threshold=254))
    assert none.threshold == 254 and not none.map.navigable.any()


def test_homography_maps_truth_corners_to_field_corners() -> None:
    image, truth = render_aerial(SCENES["tilted"])
    an = analyse_field(image)
    import cv2

    mm = cv2.perspectiveTransform(truth.corners_px.reshape(-1, 1, 2), an.homography).reshape(-1, 2)
    assert np.allclose(mm, [[0, 0], [2000, 0], [2000, 1600], [0, 1600]], atol=3.0)


@pytest.mark.parametrize(
    "image",
    [
        np.full((480, 640, 3), 120, np.uint8),  # featureless ground
        np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8),  # noise
    ],
    ids=["blank", "noise"],
)
def test_no_field_in_the_image(image: np.ndarray) -> None:
    with pytest.raises(FieldNotFoundError, match="no field"):
        build_field_map(image)


def test_field_partly_out_of_view_is_not_found() -> None:
    image, truth = render_aerial(paper_scene(zoom=0.9, pan=(0.25, 0.0)))
    assert truth.corners_px[:, 0].max() > image.shape[1]  # really cut off
    with pytest.raises(FieldNotFoundError):
        build_field_map(image)


def test_field_without_tape_is_not_found() -> None:
    # The same scene with tape the colour of the ground: nothing encloses the field.
    image, _truth = render_aerial(paper_scene(tape_bgr=BASE.ground_bgr))
    with pytest.raises(FieldNotFoundError):
        build_field_map(image)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (AerialParams(cell_mm=0.0), "cell size"),
        (AerialParams(field_mm=(0.0, 10.0)), "field size"),
        (AerialParams(mm_per_px=-1.0), "mm per pixel"),
        (AerialParams(min_white=1.5), "min white"),
        (AerialParams(threshold=300), "threshold"),
        (AerialParams(robot_mm=-5.0), "robot"),
        (AerialParams(field_mm=(1e6, 1e6)), "too fine"),
        (AerialParams(clearance_mm=-100.0), "clearance"),
        (AerialParams(blur_mm=-1.0), "blur"),
        (AerialParams(tape_ratio=1.5), "tape ratio"),
        (AerialParams(min_field_frac=0.0), "min field"),
        (AerialParams(marker_mm_per_px=0.0), "marker"),
    ],
)
def test_bad_parameters_name_the_problem(params: AerialParams, message: str) -> None:
    with pytest.raises(InputError, match=message):
        build_field_map(np.zeros((10, 10, 3), np.uint8), params)


def test_bad_images_are_input_errors() -> None:
    with pytest.raises(InputError):
        build_field_map(np.zeros((0, 0, 3), np.uint8))
    with pytest.raises(InputError):
        build_field_map(np.zeros((10, 10, 3), np.float32))


@pytest.mark.parametrize(("cell_mm", "mm_per_px"), [(25.0, 2.5), (20.0, 2.0), (25.0, 5.0)])
def test_fine_cells_keep_the_footprint_on_path(cell_mm: float, mm_per_px: float) -> None:
    # Fine cells put centres right at the edge of the robot's room: the map's own
    # error at the path's edge must not let the footprint onto the soil.
    image, truth = render_aerial(SCENES["dim-noisy"])
    fmap = build_field_map(image, AerialParams(cell_mm=cell_mm, mm_per_px=mm_per_px))
    cells = np.argwhere(fmap.navigable)
    assert len(cells) > 400
    assert on_ground(truth, _cell_centres_mm(fmap, cells)).min() >= truth.robot_mm / 2 - 1.0
    labels = components(fmap.navigable)
    assert all(any(labels[v] == labels[fmap.dock] for v in s.viewpoints) for s in fmap.subfields)


@pytest.mark.parametrize(
    "overrides",
    [
        {"soil_bgr": (30, 45, 70)},  # wet, dark soil: nearly as dark as the tape
        {"ground_bgr": (225, 225, 225)},  # bright paving around the field
        {"ground_bgr": (40, 40, 40)},  # asphalt: the tape merges into the ground
        {"noise_sigma": 25, "jpeg_quality": 30},
        {"light_gradient": 0.8, "light_angle_deg": 120},
        {"blur_px": 2.0},
        {"clutter": 6, "seed": 8},
    ],
    ids=[
        "dark-soil",
        "bright-ground",
        "dark-ground",
        "noise-jpeg30",
        "gradient-80",
        "blur",
        "clutter6",
    ],
)
def test_field_found_in_hard_conditions(overrides: dict) -> None:
    image, truth = render_aerial(paper_scene(zoom=0.6, rotation_deg=12, tilt_deg=10, **overrides))
    fmap = build_field_map(image)
    assert np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1).max() < 1.0
    true_labels = truth.soil_labels(fmap.cell_mm)
    assert len(fmap.subfields) == 5
    for k in range(1, 6):
        found, true = fmap.soil == k, true_labels == k
        assert (found & true).sum() / (found | true).sum() > 0.9
    cells = np.argwhere(fmap.navigable)
    assert on_ground(truth, _cell_centres_mm(fmap, cells)).min() >= truth.robot_mm / 2 - 1.0


@settings(max_examples=10)
@given(
    zoom=st.floats(0.3, 0.55),
    rotation=st.floats(-40, 40),
    tilt=st.floats(0, 35),
    tilt_axis=st.floats(0, 360),
    gradient=st.floats(0, 0.6),
    noise=st.floats(0, 15),
    jpeg=st.sampled_from([None, 40, 70, 95]),
    clutter=st.integers(0, 4),
    seed=st.integers(0, 10**6),
    # On the centre line but not at a vertex, where it runs onto the tape (a robot driving
    # round a vertex overhangs the tape off the line: test_aerial_overhang.py).
    robot_at=st.one_of(
        st.none(), st.floats(0, 1).filter(lambda f: abs(4 * f - round(4 * f)) > 0.12)
    ),
)
def test_any_camera_and_light(
    zoom: float,
    rotation: float,
    tilt: float,
    tilt_axis: float,
    gradient: float,
    noise: float,
    jpeg: int | None,
    clutter: int,
    seed: int,
    robot_at: float | None,
) -> None:
    scene = paper_scene(
        zoom=zoom,
        rotation_deg=rotation,
        tilt_deg=tilt,
        tilt_axis_deg=tilt_axis,
        light_gradient=gradient,
        noise_sigma=noise,
        jpeg_quality=jpeg,
        clutter=clutter,
        seed=seed,
        robot=None if robot_at is None else pose_on_path(BASE, robot_at),
    )
    image, truth = render_aerial(scene)
    c = truth.corners_px
    assume((c[:, 0] > 60).all() and (c[:, 0] < 1220).all())
    assume((c[:, 1] > 60).all() and (c[:, 1] < 900).all())  # whole field in view
    fmap = build_field_map(image)
    assert np.linalg.norm(fmap.corners_px - c, axis=1).max() < 1.0
    assert len(fmap.subfields) == 5
    free = fmap.navigable.copy()
    if truth.robot is not None:
        assert fmap.robot is not None
        assert (
            math.hypot(fmap.robot.x_mm - truth.robot.x_mm, fmap.robot.y_mm - truth.robot.y_mm) < 6
        )
        free[fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm)] = False
    cells = np.argwhere(free)
    assert on_ground(truth, _cell_centres_mm(fmap, cells)).min() >= truth.robot_mm / 2 - 1.0
