"""The robot's pose from the ArUco marker (DICT_4X4_50) on its top, seen in a rectified field image.

The marker is mounted flat on the robot, centred over its wheel axis, printed upright
so that the marker's top edge faces the robot's front: the robot's heading is the
direction from the marker's bottom edge to its top edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.grid import Pose

DICTIONARY = cv2.aruco.DICT_4X4_50
"""The ArUco dictionary of the robot's marker."""


@dataclass(frozen=True)
class MarkerSighting:
    """One ArUco marker found in an image."""

    id: int
    corners_px: np.ndarray
    """(4, 2) image points of the marker's own corners, top-left first, clockwise."""

    @property
    def side_px(self) -> float:
        """Mean side length in pixels."""
        c = self.corners_px
        return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def detect_markers(image: np.ndarray) -> list[MarkerSighting]:
    """Every DICT_4X4_50 marker in a BGR or grey image, largest first."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    params = cv2.aruco.DetectorParameters()
    # Sub-pixel corners make the heading good to a fraction of a degree.
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), params)
    corners, ids, _rejected = detector.detectMarkers(grey)
    if ids is None:
        return []
    found = [
        MarkerSighting(int(i), np.asarray(c, dtype=np.float64).reshape(4, 2))
        for c, i in zip(corners, ids.ravel(), strict=True)
    ]
    return sorted(found, key=lambda m: -m.side_px)


def pose_from_corners_mm(corners_mm: np.ndarray) -> Pose:
    """The robot pose a marker's four corners (field mm, marker TL, TR, BR, BL) stand for."""
    c = np.asarray(corners_mm, dtype=np.float64).reshape(4, 2)
    centre = c.mean(axis=0)
    up = (c[0] + c[1]) / 2.0 - (c[3] + c[2]) / 2.0
    # Field y grows downwards while headings turn counter-clockwise seen from above.
    heading = math.degrees(math.atan2(-up[1], up[0]))
    if heading <= -180.0:
        heading += 360.0
    return Pose(float(centre[0]), float(centre[1]), heading)


def find_robot(
    rectified: np.ndarray, mm_per_px: float, marker_id: int | None = None
) -> Pose | None:
    """The robot's pose from its marker in a rectified field image at `mm_per_px`, or None.

    With `marker_id` None the largest marker of the dictionary is taken as the robot's.
    """
    for m in detect_markers(rectified):
        if marker_id is None or m.id == marker_id:
            # Pixel centres sit half a pixel into the millimetre cell they sample.
            return pose_from_corners_mm((m.corners_px + 0.5) * mm_per_px)
    return None
