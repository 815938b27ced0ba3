"""The synthetic aerial photo: its pixels agree with the truth it returns."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.grid import Pose
from hardware.sim.aerial_image import (
    camera_homography,
    paper_scene,
    pose_on_path,
    render_aerial,
)

BASE = paper_scene()


def to_px(truth_h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(xy, np.float64).reshape(-1, 1, 2), truth_h).reshape(
        -1, 2
    )


def test_paper_scene_is_the_study_field() -> None:
    assert BASE.field_mm == (2000.0, 1600.0)
    assert BASE.path_mm == 250.0
    assert BASE.distance_mm == 8000.0
    assert BASE.tape_mm == 50.0
    # The rhombus joins the edge midpoints, as the paper lays it out.
    _image, truth = render_aerial(BASE)
    assert truth.centre_line_mm.tolist() == [[1000, 0], [2000, 800], [1000, 1600], [0, 800]]
    assert paper_scene(noise_sigma=3.0).noise_sigma == 3.0
    with pytest.raises(TypeError):
        paper_scene(no_such_field=1)


def test_deterministic_per_seed() -> None:
    scene = paper_scene(noise_sigma=8, clutter=2, jpeg_quality=70, seed=4)
    a, ta = render_aerial(scene)
    b, tb = render_aerial(scene)
    c, _tc = render_aerial(paper_scene(noise_sigma=8, clutter=2, jpeg_quality=70, seed=5))
    assert np.array_equal(a, b)
    assert np.array_equal(ta.corners_px, tb.corners_px)
    assert not np.array_equal(a, c)


def test_image_size_and_type() -> None:
    image, _truth = render_aerial(paper_scene(image_size=(640, 480)))
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8


def test_corners_are_the_homography_of_the_field_corners() -> None:
    scene = paper_scene(tilt_deg=20, rotation_deg=15, zoom=0.6)
    _image, truth = render_aerial(scene)
    corners_mm = np.array([[0, 0], [2000, 0], [2000, 1600], [0, 1600]], np.float64)
    assert np.allclose(to_px(truth.mm_to_px, corners_mm), truth.corners_px)
    assert np.allclose(truth.px_to_mm @ truth.mm_to_px, np.eye(3), atol=1e-9)
    assert np.allclose(camera_homography(scene), truth.mm_to_px)
    # Clockwise on screen (y down): positive shoelace sum.
    x, y = truth.corners_px[:, 0], truth.corners_px[:, 1]
    assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_straight_down_camera_scale_and_centre() -> None:
    # Looking straight down, the field is a centred rectangle zoom * width wide.
    _image, truth = render_aerial(paper_scene(zoom=0.5))
    c = truth.corners_px
    assert c[1, 0] - c[0, 0] == pytest.approx(0.5 * 1280, rel=1e-9)
    assert c[3, 1] - c[0, 1] == pytest.approx(0.5 * 1280 * 1600 / 2000, rel=1e-9)
    assert c.mean(axis=0) == pytest.approx([639.5, 479.5])


def test_pixels_show_tape_path_and_soil_where_the_truth_says() -> None:
    scene = paper_scene(tilt_deg=15, rotation_deg=10, zoom=0.6)
    image, truth = render_aerial(scene)
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [2000, 1600], (4000, 2))
    clearance = truth.clearance_mm(pts)
    labels = truth.soil_labels(10.0)
    on_path = pts[clearance > 20]
    cells = (pts // 10).astype(int)
    on_soil = pts[(labels[cells[:, 1], cells[:, 0]] > 0) & (clearance == 0)]
    # keep soil points away from the path's edge
    on_soil = on_soil[truth.centre_line_distance_mm(on_soil) > scene.path_mm / 2 + 20]
    on_soil = on_soil[np.min(np.stack([on_soil[:, 0], 2000 - on_soil[:, 0]]), axis=0) > 20]

    def sample(points: np.ndarray) -> np.ndarray:
        px = np.round(to_px(truth.mm_to_px, points)).astype(int)
        return grey[px[:, 1], px[:, 0]]

    path_grey = float(cv2.cvtColor(np.uint8([[scene.path_bgr]]), cv2.COLOR_BGR2GRAY)[0, 0])
    soil_grey = float(cv2.cvtColor(np.uint8([[scene.soil_bgr]]), cv2.COLOR_BGR2GRAY)[0, 0])
    assert abs(np.median(sample(on_path)) - path_grey) < 10
    assert abs(np.median(sample(on_soil)) - soil_grey) < 10
    # Tape: 25 mm outside each edge's middle.
    tape = np.array([[1000, -25], [2025, 800], [1000, 1625], [-25, 800], [500, -25]])
    assert (sample(tape) < 45).all()


def test_truth_clearance_is_exact_at_known_points() -> None:
    _image, truth = render_aerial(BASE)
    # On the centre line mid-segment: the half width. Below the top vertex, on its axis:
    # the tape above (or its far side, 50 mm further, where the robot may overhang it)
    # and the corner of the centre bed below, where the path's inner edges meet
    # 125 / sin(atan(1000 / 800)) = 160.08 mm under the edge.
    apex = 125.0 * math.hypot(1000.0, 800.0) / 1000.0
    mid = (truth.centre_line_mm[0] + truth.centre_line_mm[1]) / 2
    pts = np.array([mid, [1000.0, 40.0], [1000.0, 100.0], [1000.0, 800.0], [10.0, 10.0]])
    assert truth.clearance_mm(pts) == pytest.approx([125.0, 40.0, apex - 100.0, 0.0, 0.0], abs=0.01)
    assert truth.clearance_mm(pts, overhang_mm=50.0) == pytest.approx(
        [125.0, 90.0, apex - 100.0, 0.0, 0.0], abs=0.01
    )
    # 50 mm off the centre line, mid-segment, inwards: 75 mm left.
    d = truth.centre_line_mm[1] - truth.centre_line_mm[0]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    assert truth.clearance_mm(mid + 50 * n) == pytest.approx([75.0], abs=0.01)


def test_truth_soil_labels_are_five_regions_in_reading_order() -> None:
    _image, truth = render_aerial(BASE)
    labels = truth.soil_labels(5.0)
    assert set(np.unique(labels)) == {0, 1, 2, 3, 4, 5}
    for k in range(1, 6):
        n, _lab = cv2.connectedComponents((labels == k).astype(np.uint8), connectivity=8)
        assert n == 2  # background and one connected region
    cy, cx = (np.mean(np.argwhere(labels == k), axis=0) for k in (1,)).__next__()
    assert cy < 160 and cx < 200  # S1 is top-left (rows 0..319, cols 0..399)
    centre = np.argwhere(labels == 3).mean(axis=0)
    assert centre == pytest.approx([159.5, 199.5], abs=1.0)


def test_marker_is_readable_at_the_robot_pose() -> None:
    pose = pose_on_path(BASE, 0.3)
    scene = paper_scene(robot=pose, rotation_deg=20)
    image, truth = render_aerial(scene)
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
    )
    corners, ids, _ = detector.detectMarkers(image)
    assert ids is not None and ids.ravel().tolist() == [scene.marker_id]
    mm = to_px(truth.px_to_mm, corners[0].reshape(4, 2))
    assert np.linalg.norm(mm.mean(axis=0) - [pose.x_mm, pose.y_mm]) < 4.0
    up = (mm[0] + mm[1]) / 2 - (mm[2] + mm[3]) / 2
    heading = math.degrees(math.atan2(-up[1], up[0]))
    assert (heading - pose.heading_deg + 180) % 360 - 180 == pytest.approx(0.0, abs=2.0)
    assert truth.robot == pose


def test_pose_on_path_runs_along_the_centre_line() -> None:
    _image, truth = render_aerial(BASE)
    for f in np.linspace(0, 1, 17, endpoint=False):
        pose = pose_on_path(BASE, float(f))
        assert truth.centre_line_distance_mm(np.array([[pose.x_mm, pose.y_mm]]))[0] < 1e-9
        ahead = pose_on_path(BASE, float(f) + 0.005)
        step = math.degrees(math.atan2(-(ahead.y_mm - pose.y_mm), ahead.x_mm - pose.x_mm))
        if abs(ahead.heading_deg - pose.heading_deg) < 1e-9:  # same segment
            assert step == pytest.approx(pose.heading_deg, abs=1e-6)
    assert pose_on_path(BASE, 0.0) == Pose(1000.0, 0.0, pytest.approx(-38.660, abs=0.01))
    inset = paper_scene(vertex_inset_mm=100.0)
    assert pose_on_path(inset, 0.0) == Pose(1000.0, 100.0, pytest.approx(-37.875, abs=0.01))


def test_clutter_lies_on_soil_not_on_the_path() -> None:
    _image, truth = render_aerial(paper_scene(clutter=3, seed=2))
    assert len(truth.objects_mm) >= 4
    for x, y, r in truth.objects_mm:
        assert truth.clearance_mm(np.array([[x, y]]))[0] == 0.0
        assert truth.centre_line_distance_mm(np.array([[x, y]]))[0] > 125 + r


def test_robot_off_the_field_or_the_drawn_ground() -> None:
    plain, _truth = render_aerial(BASE)
    for pose in (Pose(-5000.0, 0.0, 0.0), Pose(2600.0, 2200.0, 45.0)):
        image, truth = render_aerial(paper_scene(robot=pose))
        assert truth.robot == pose
        assert np.array_equal(image, plain)  # nothing of it is in view
    image, _truth = render_aerial(paper_scene(robot=Pose(-300.0, 800.0, 0.0)))
    assert not np.array_equal(image, plain)  # on the ground beside the field: drawn


def test_narrowings_close_the_path_to_their_width() -> None:
    scene = paper_scene(narrowings=((0.125, 140.0), (0.625, 100.0)))
    image, truth = render_aerial(scene)
    assert [n[2] for n in truth.narrowings_mm] == [140.0, 100.0]
    for x, y, width in truth.narrowings_mm:
        # On the centre line, half the width to the discs on either side; it is the
        # narrowest place: a little way along the path in both directions it is wider.
        assert truth.centre_line_distance_mm(np.array([[x, y]]))[0] < 1e-9
        assert truth.clearance_mm(np.array([[x, y]]))[0] == pytest.approx(width / 2, abs=0.01)
        pose = pose_on_path(scene, 0.125 if width == 140.0 else 0.625)
        h = math.radians(pose.heading_deg)
        for along in (-40.0, 40.0):
            p = np.array([[x + along * math.cos(h), y - along * math.sin(h)]])
            assert truth.clearance_mm(p)[0] > width / 2 + 1.0
    # The photo shows soil where the discs cover what was path: 20 mm past the gap's edge.
    x, y, _r = truth.narrow_discs_mm[0]
    px_, py_, width = truth.narrowings_mm[0]
    u = np.array([x - px_, y - py_]) / math.hypot(x - px_, y - py_)
    inside = np.array([[px_, py_]]) + (width / 2 + 20.0) * u
    plain_image, plain_truth = render_aerial(paper_scene())
    assert plain_truth.clearance_mm(inside)[0] > 0 and truth.clearance_mm(inside)[0] == 0
    c, rr = to_px(truth.mm_to_px, inside)[0].round().astype(int)
    assert image[rr, c].mean() < plain_image[rr, c].mean() - 40
    # Soil labels: the discs belong to the bed beside them, never to the path.
    labels = truth.soil_labels(5.0)
    for x, y, _r in truth.narrow_discs_mm:
        assert labels[int(y // 5), int(x // 5)] > 0
