"""Benchmark: the simulator's image generators, fast enough for a frame per viewpoint and a
live aerial camera (they were timed unit tests; speed belongs here).

Reference, same run and size: OpenCV's JPEG encode of the frame just made, a cost every
camera pipeline pays anyway. Medians of REPEATS.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import cv2

from hardware.sim.aerial_image import paper_scene, pose_on_path, render_aerial
from hardware.sim.soil_image import render_soil

REPEATS = 7


def _median_s(fn) -> float:
    fn(0)
    times = []
    for seed in range(1, REPEATS + 1):
        t0 = time.perf_counter()
        fn(seed)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def test_generators_against_a_jpeg_encode() -> None:
    soil = _median_s(lambda s: render_soil(25.0, clutter=0.2, shadows=0.1, card=True, seed=s))
    frame = render_soil(25.0).frame
    soil_ref = _median_s(lambda s: cv2.imencode(".jpg", frame))
    scene = paper_scene(noise_sigma=6, light_gradient=0.3, clutter=2, jpeg_quality=80)
    scene = dataclasses.replace(scene, robot=pose_on_path(scene, 0.5))
    aerial = _median_s(lambda s: render_aerial(dataclasses.replace(scene, seed=s)))
    photo = render_aerial(scene)[0]
    aerial_ref = _median_s(lambda s: cv2.imencode(".jpg", photo))
    print(
        f"\nsoil frame {frame.shape[1]}x{frame.shape[0]}: {soil * 1e3:.1f} ms "
        f"(JPEG encode {soil_ref * 1e3:.1f} ms); aerial photo {photo.shape[1]}x{photo.shape[0]}: "
        f"{aerial * 1e3:.1f} ms (JPEG encode {aerial_ref * 1e3:.1f} ms)"
    )
    assert soil < 0.25 and aerial < 0.4  # a frame per viewpoint; a live aerial camera
