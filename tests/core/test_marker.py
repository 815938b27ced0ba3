"""The robot's pose from its ArUco marker, on images whose marker placement is known."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.marker import detect_markers, find_robot, pose_from_corners_mm

DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


def place_marker(
    canvas: np.ndarray, marker_id: int, centre: tuple[float, float], side: float, up_deg: float
) -> np.ndarray:
    """Pastes a marker rotated so its top edge faces `up_deg` (CCW from +x, y down).

    Returns the (4, 2) corners where it was placed: its own TL, TR, BR, BL.
    """
    n = 6 * 20
    marker = cv2.aruco.generateImageMarker(DICT, marker_id, n, borderBits=1)
    a = math.radians(up_deg)
    up = np.array([math.cos(a), -math.sin(a)])
    right = np.array([math.sin(a), math.cos(a)])
    k = side / n
    # Marker pixel (u, v) -> canvas: u along right, v along -up.
    lin = np.column_stack([k * right, -k * up])
    off = np.array(centre) - lin @ np.array([(n - 1) / 2, (n - 1) / 2])
    m = np.column_stack([lin, off])
    cv2.warpAffine(
        marker,
        m,
        (canvas.shape[1], canvas.shape[0]),
        dst=canvas,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_TRANSPARENT,
    )
    h = side / 2
    local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])  # (right, up) of TL, TR, BR, BL
    return np.array(centre) + local[:, :1] * right + local[:, 1:] * up


@pytest.mark.parametrize("up_deg", [0.0, 30.0, 90.0, 135.0, 180.0, -60.0, -120.0])
def test_pose_follows_the_marker_top_edge(up_deg: float) -> None:
    canvas = np.full((400, 500), 255, np.uint8)
    corners = place_marker(canvas, 3, (260.0, 180.0), 90.0, up_deg)
    found = detect_markers(canvas)
    assert [m.id for m in found] == [3]
    assert np.abs(found[0].corners_px - corners).max() < 1.5
    pose = find_robot(canvas, mm_per_px=2.0)
    assert pose is not None
    # Pixel (i, j) samples field mm ((j, i) + 0.5) * 2.
    assert math.hypot(pose.x_mm - 521.0, pose.y_mm - 361.0) < 1.5
    turn = (pose.heading_deg - up_deg + 180.0) % 360.0 - 180.0
    assert abs(turn) < 0.5
    assert -180.0 < pose.heading_deg <= 180.0


def test_heading_convention_from_corners() -> None:
    # Marker top edge facing up the screen (towards y = 0): heading 90, positive = left.
    up = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    assert pose_from_corners_mm(up).heading_deg == pytest.approx(90.0)
    assert pose_from_corners_mm(up).x_mm == pytest.approx(5.0)
    right = np.array([[10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]])
    assert pose_from_corners_mm(right).heading_deg == pytest.approx(0.0)
    down = up[[2, 3, 0, 1]]  # turned half round: top edge at the bottom of the screen
    assert pose_from_corners_mm(down).heading_deg == pytest.approx(-90.0)
    left = right[[2, 3, 0, 1]]
    assert pose_from_corners_mm(left).heading_deg == pytest.approx(180.0)


def test_marker_id_selects_and_largest_wins() -> None:
    canvas = np.full((400, 600), 255, np.uint8)
    place_marker(canvas, 5, (150.0, 200.0), 60.0, 0.0)
    place_marker(canvas, 9, (420.0, 200.0), 120.0, 90.0)
    assert [m.id for m in detect_markers(canvas)] == [9, 5]
    assert find_robot(canvas, 1.0).heading_deg == pytest.approx(90.0, abs=0.5)
    assert find_robot(canvas, 1.0, marker_id=5).heading_deg == pytest.approx(0.0, abs=0.5)
    assert find_robot(canvas, 1.0, marker_id=11) is None


def test_no_marker() -> None:
    assert detect_markers(np.full((100, 100, 3), 200, np.uint8)) == []
    assert find_robot(np.zeros((100, 100, 3), np.uint8), 5.0) is None
