"""The tape as ground: its width measured in the photo, and the footprint allowed onto it.

Against the generator's truth (the tape it drew, the path it drew) and scipy's exact
distance transform, never the pipeline's own earlier output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from core.aerial import AerialParams, analyse_field, build_field_map
from core.errors import InputError
from core.grid import Pose
from core.planner import plan
from hardware.sim.aerial_image import paper_scene, render_aerial

pytestmark = pytest.mark.timeout(120)

TAPE_SCENES = {
    "straight": {},
    "tilted-rolled": {"zoom": 0.6, "tilt_deg": 22.0, "tilt_axis_deg": 60.0, "rotation_deg": 17.0},
    "noisy-jpeg-clutter": {"noise_sigma": 8.0, "jpeg_quality": 60, "clutter": 3, "seed": 4},
    "uneven-light": {"zoom": 0.5, "light_gradient": 0.45, "rotation_deg": -25.0, "seed": 2},
    "narrow-tape": {"tape_mm": 30.0},
    "wide-tape": {"tape_mm": 80.0, "zoom": 0.6},
    "4000x3000": {"image_size": (4000, 3000)},
}


@pytest.mark.parametrize("name", sorted(TAPE_SCENES))
def test_the_tape_is_measured_as_wide_as_it_was_laid(name: str) -> None:
    image, truth = render_aerial(paper_scene(**TAPE_SCENES[name]))
    analysis = analyse_field(image)
    assert analysis.tape_mm is not None
    assert analysis.tape_mm == pytest.approx(truth.tape_mm, abs=1.5)
    # Unless told otherwise, the footprint plus clearance may reach that far onto it.
    assert analysis.edge_overhang_mm == analysis.tape_mm
    assert analysis.map.clearance is not None
    assert analysis.map.clearance.edge_overhang_mm == analysis.tape_mm


def _expected_layer(white: np.ndarray, field_px: tuple[int, int], band_px: int, mpp: float):
    """The distance layer by scipy: path pixels, plus a band of tape round the field."""
    fw, fh = field_px
    pad = band_px + 1
    ground = np.zeros((white.shape[0] + 2 * pad, white.shape[1] + 2 * pad), bool)
    ground[pad - band_px : pad + fh + band_px, pad - band_px : pad + fw + band_px] = True
    ground[pad : pad + fh, pad : pad + fw] = white[:fh, :fw] > 0
    edt = ndimage.distance_transform_edt(ground)[pad:-pad, pad:-pad]
    return np.maximum(edt - 0.5, 0.0) * mpp


@pytest.mark.parametrize("overhang", [0.0, 20.0, None])
def test_the_distance_layer_counts_the_tape_as_ground_as_far_as_the_overhang(overhang) -> None:
    image, _truth = render_aerial(paper_scene(rotation_deg=5.0))
    analysis = analyse_field(image, AerialParams(edge_overhang_mm=overhang))
    layer = analysis.map.clearance
    assert layer is not None
    used = analysis.edge_overhang_mm
    assert used == (overhang if overhang is not None else analysis.tape_mm)
    band = math.floor(used / layer.mm_per_px + 1e-6)
    expected = _expected_layer(analysis.white, (400, 320), band, layer.mm_per_px)
    assert np.abs(layer.mm - expected).max() < 1e-3
    # 0 is the field's edge as a wall: the footprint keeps the clearance inside it.
    if overhang == 0.0:
        no_band = _expected_layer(analysis.white, (400, 320), 0, layer.mm_per_px)
        assert np.abs(layer.mm - no_band).max() < 1e-3


def test_a_robot_overhanging_the_tape_at_a_vertex_is_seen_and_can_drive_on() -> None:
    # Round the top vertex the robot's centre passes 55 mm below the edge: its disc
    # covers 25 mm of the tape, and its marker's white margin reaches onto it.
    pose = Pose(1000.0, 55.0, 0.0)
    image, truth = render_aerial(paper_scene(robot=pose, zoom=0.6, rotation_deg=10.0))
    assert truth.clearance_mm(np.array([[pose.x_mm, pose.y_mm]]), overhang_mm=50.0)[0] >= 80.0
    assert truth.clearance_mm(np.array([[pose.x_mm, pose.y_mm]]))[0] < 80.0
    fmap = build_field_map(image)
    assert np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1).max() < 1.0
    assert fmap.robot is not None
    assert math.hypot(fmap.robot.x_mm - pose.x_mm, fmap.robot.y_mm - pose.y_mm) < 6.0
    cell = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    assert fmap.navigable[cell]
    for sid in ("S1", "S2", "S3", "S4", "S5"):
        plan(fmap, cell, sid)  # raises when it cannot be reached


def test_a_negative_overhang_is_refused() -> None:
    image, _truth = render_aerial(paper_scene())
    with pytest.raises(InputError, match="edge overhang"):
        build_field_map(image, AerialParams(edge_overhang_mm=-1.0))
