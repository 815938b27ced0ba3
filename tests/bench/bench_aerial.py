"""Aerial pipeline speed: a 4000 x 3000 photo must map in under 400 ms after decoding.

Printed beside a reference measured in the same run on the same photo: the bare
OpenCV calls of the paper's steps (grey, Gaussian blur, Otsu) on the full image.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np

from core.aerial import build_field_map
from hardware.sim.aerial_image import paper_scene, pose_on_path, render_aerial

REPEATS = 9


def _median_s(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _reference(image: np.ndarray) -> None:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    blurred = cv2.GaussianBlur(grey, (5, 5), 0)
    cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)


def _photo(size: tuple[int, int]) -> tuple[np.ndarray, object]:
    scene = paper_scene(
        image_size=size,
        zoom=0.6,
        rotation_deg=10,
        tilt_deg=15,
        noise_sigma=5,
        light_gradient=0.3,
        clutter=2,
        jpeg_quality=85,
        robot=pose_on_path(paper_scene(), 0.3),
        world_mm_per_px=1.5,
    )
    image, truth = render_aerial(scene)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    # Timed from the decoded image on, as a photo read from disk would be.
    return cv2.imdecode(data, cv2.IMREAD_COLOR), truth


def test_aerial_pipeline_speed() -> None:
    rows = []
    for size in ((4000, 3000), (1280, 960)):
        image, truth = _photo(size)
        fmap = build_field_map(image)  # warm-up, and a sanity check of what is timed
        assert np.linalg.norm(fmap.corners_px - truth.corners_px, axis=1).max() < 3
        assert len(fmap.subfields) == 5 and fmap.robot is not None
        pipeline = _median_s(lambda image=image: build_field_map(image))
        reference = _median_s(lambda image=image: _reference(image))
        rows.append((size, pipeline, reference))

    scene = paper_scene(
        robot=pose_on_path(paper_scene(), 0.5),
        noise_sigma=6,
        light_gradient=0.3,
        clutter=2,
        jpeg_quality=80,
    )
    render_aerial(scene)
    generator = _median_s(lambda: render_aerial(scene))

    print()
    print(f"aerial pipeline, median of {REPEATS} runs (after decoding)")
    print(f"{'photo':>11}  {'build_field_map':>15}  {'grey+blur+Otsu':>14}  {'ratio':>5}")
    for (w, h), pipeline, reference in rows:
        print(
            f"{w:>5}x{h:<5}  {pipeline * 1e3:>12.0f} ms  {reference * 1e3:>11.0f} ms"
            f"  {pipeline / reference:>5.1f}"
        )
    print(f"synthetic 1280x960 photo (render_aerial): {generator * 1e3:.0f} ms (target ~100 ms)")

    big = rows[0]
    assert big[1] < 0.4, f"4000x3000 took {big[1] * 1e3:.0f} ms (target 400 ms)"
    # The full pipeline does far more than the three bare calls; a bound that only
    # trips when something became per-pixel Python.
    assert big[1] < 10 * big[2]
    assert generator < 0.5  # ~0.1 s on an idle machine; this one is shared
