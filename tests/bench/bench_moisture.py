"""Moisture benchmark: one frame estimated, beside a plain per-step OpenCV reference.

The reference is the paper's steps written the straightforward way at full resolution:
cvtColor to HSV, one inRange per mask box (two for the soil's hue wrapping through red),
bitwise combination, cvtColor to grey, masked mean, polynomial. The project's `estimate`
does the same work plus the frame checks (blank, overexposed) and the edge margin, on a
frame area-averaged to at most 640 x 480, with lookup tables instead of inRange. Both run
on the same generated frames in the same run; medians of several repeats are quoted.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import replace

import cv2
import numpy as np
import pytest

from core.calibration import default_profile
from core.moisture import estimate
from core.soil_profile import Profile
from hardware.sim.soil_image import render_soil

REPEATS = 9
CALLS = 15
TARGET_MS = {(1920, 1080): 15.0, (640, 480): 3.0}


def reference(frame: np.ndarray, p: Profile) -> float:
    """The paper's steps, one OpenCV call each, full resolution."""
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    m = p.mask

    def box(b: object) -> np.ndarray:
        h, s, v = b.h, b.s, b.v  # type: ignore[attr-defined]
        if h[0] <= h[1]:
            return cv2.inRange(hsv, (h[0], s[0], v[0]), (h[1], s[1], v[1]))
        return cv2.bitwise_or(
            cv2.inRange(hsv, (h[0], s[0], v[0]), (179, s[1], v[1])),
            cv2.inRange(hsv, (0, s[0], v[0]), (h[1], s[1], v[1])),
        )

    excluded = cv2.bitwise_or(cv2.bitwise_or(box(m.plants), box(m.bright)), box(m.shadow))
    soil = cv2.bitwise_and(box(m.soil), cv2.bitwise_not(excluded))
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    g = cv2.mean(gray, soil)[0]
    lo, hi = p.gray_range
    return float(np.polyval(p.coefficients, min(max(g, lo), hi)))


def median_ms(fns: dict[str, Callable[[], object]]) -> dict[str, float]:
    """Median ms per call of each function, their repeats interleaved so load hits all alike."""
    per_repeat: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(REPEATS):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(CALLS):
                fn()
            per_repeat[name].append((time.perf_counter() - t0) / CALLS * 1e3)
    return {name: statistics.median(times) for name, times in per_repeat.items()}


@pytest.mark.parametrize("size", [(1920, 1080), (640, 480)], ids=["1080p", "vga"])
def test_moisture_estimate_speed(size: tuple[int, int]) -> None:
    p = default_profile()
    frame = render_soil(30.0, size=size, clutter=0.2, shadows=0.1, noise=3.0, seed=1).frame
    card_frame = render_soil(30.0, size=size, clutter=0.2, card=True, seed=1).frame
    card, lightness = replace(p, normalization="card"), replace(p, normalization="lightness")
    ms = median_ms(
        {
            "ours": lambda: estimate(frame, p),
            "reference": lambda: reference(frame, p),
            "full": lambda: estimate(frame, p, max_work_pixels=None),
            "card": lambda: estimate(card_frame, card),
            "lightness": lambda: estimate(frame, lightness),
        }
    )
    ours, ref = ms["ours"], ms["reference"]
    e, r = estimate(frame, p), reference(frame, p)
    target = TARGET_MS[size]
    w, h = size
    print(
        f"\nmoisture estimate {w}x{h}: {ours:.2f} ms (target < {target:g} ms)"
        f" | plain per-step OpenCV reference {ref:.2f} ms | ours at full resolution"
        f" {ms['full']:.2f} ms | card {ms['card']:.2f} ms | lightness {ms['lightness']:.2f} ms"
        f" | VWC {e.vwc_pct:.2f} % vs reference {r:.2f} %"
    )
    # Same answer as the plain steps (the margin at mask edges moves it a little) ...
    assert e.vwc_pct == pytest.approx(r, abs=1.5)
    # ... at most 2.5 times their time, and near the target. `estimate` does more than the
    # plain steps since issue 12 (the grey-outlier tests, the Huber centre, the tile standard
    # error: about twice the reference's time at 640 x 480, still under it at 1920 x 1080).
    # The idle machine meets the target (docs/moisture.md); under a load average of 8 on its
    # 2 cores every figure here triples, the reference's too, so the target is asserted with
    # that allowance.
    assert ours < 2.5 * ref
    assert ours < 3.0 * target
