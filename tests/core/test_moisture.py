"""Moisture from one frame: the mask against ground truth, clamping, reasons, combining frames."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.calibration import default_profile
from core.errors import InputError
from core.moisture import (
    BLANK,
    CARD_NOT_UNIFORM,
    CARD_UNREADABLE,
    OVEREXPOSED,
    TOO_LITTLE_SOIL,
    MoistureEstimate,
    combine,
    estimate,
    measure,
    vwc_from_gray,
)
from core.soil_profile import HsvBox
from hardware.sim.soil_image import SoilColour, render_soil

PAPER = default_profile()
CARD = replace(PAPER, normalization="card")


def _paper_curve(g: float) -> float:
    return 0.0544 * g * g - 14.984 * g + 996.78


# -- the mask ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "scene",
    [
        {"clutter": 0.0},
        {"clutter": 0.3, "shadows": 0.2, "noise": 4.0},
        {"clutter": 0.2, "vwc_pct": 5.0},
        {"clutter": 0.2, "vwc_pct": 50.0, "shadows": 0.1},
    ],
)
def test_mask_agrees_with_the_generators_ground_truth(scene: dict) -> None:
    scene = {"vwc_pct": 25.0, **scene}
    im = render_soil(seed=5, **scene)
    m = measure(im.frame, PAPER)
    assert m.mask is not None and m.scale == 1
    mask = m.mask > 0
    truth = im.soil_mask
    precision = (mask & truth).sum() / mask.sum()
    recall = (mask & truth).sum() / truth.sum()
    # Almost nothing that is not soil gets in; the edges of plants/stones/shadows are given up.
    assert precision > 0.998
    assert recall > 0.85
    assert m.soil_fraction == pytest.approx(truth.mean(), abs=0.07)


def test_mask_under_card_normalisation_follows_the_light() -> None:
    for light in (0.6, 1.0, 1.4):
        im = render_soil(25.0, clutter=0.3, shadows=0.2, light=light, card=True, seed=6)
        m = measure(im.frame, CARD)
        assert m.mask is not None
        mask, truth = m.mask > 0, im.soil_mask
        assert (mask & truth).sum() / mask.sum() > 0.998
        assert (mask & truth).sum() / truth.sum() > 0.85
        assert m.gain == pytest.approx(1.0 / light, rel=0.03)


def test_measured_grey_is_the_soils_grey_not_the_clutters() -> None:
    base = measure(render_soil(30.0, seed=8).frame, PAPER).mean_gray
    cluttered = measure(render_soil(30.0, clutter=0.3, seed=8).frame, PAPER).mean_gray
    everything = float(
        cv2.cvtColor(render_soil(30.0, clutter=0.3, seed=8).frame, cv2.COLOR_BGR2GRAY).mean()
    )
    assert base is not None and cluttered is not None
    # Pale stones would lift the plain frame mean by several grey levels; the mask keeps soil only.
    assert abs(everything - base) > 3.0
    assert cluttered == pytest.approx(base, abs=0.4)


# -- clamping ---------------------------------------------------------------------------------


def test_in_range_value_follows_the_papers_curve() -> None:
    e = estimate(render_soil(30.0, seed=1).frame, PAPER)
    assert e.in_range and e.reason is None and e.mean_gray is not None
    assert 98 <= e.mean_gray <= 109
    assert e.vwc_pct == pytest.approx(_paper_curve(e.mean_gray), abs=1e-9)
    # The paper's soil model: plausible values on generated soil of the same greys.
    assert e.vwc_pct == pytest.approx(30.0, abs=5.0)


def test_dry_soil_brighter_than_the_range_is_clamped_and_flagged() -> None:
    e = estimate(render_soil(2.0, seed=1).frame, PAPER)
    assert e.mean_gray is not None and e.mean_gray > 109
    assert not e.in_range
    assert e.vwc_pct == pytest.approx(_paper_curve(109.0), abs=1e-9)
    assert e.detail is not None and "above" in e.detail


def test_very_wet_soil_darker_than_the_range_is_clamped_and_flagged() -> None:
    e = estimate(render_soil(80.0, seed=1).frame, PAPER)
    assert e.mean_gray is not None and e.mean_gray < 98
    assert not e.in_range
    assert e.vwc_pct == pytest.approx(_paper_curve(98.0), abs=1e-9)


def test_bright_frame_is_never_read_as_wet_by_the_parabolas_far_side() -> None:
    pale = SoilColour(name="pale", gray_dry=185.0, gray_wet=180.0)
    e = estimate(render_soil(20.0, soil=pale, seed=1).frame, PAPER)
    assert e.mean_gray is not None and e.mean_gray > 170
    # Beyond its turning point (~137.7) the paper's parabola climbs again: wet soil.
    assert _paper_curve(e.mean_gray) > 40
    assert not e.in_range
    assert e.vwc_pct == pytest.approx(_paper_curve(109.0))


# -- reasons ----------------------------------------------------------------------------------


def test_too_little_soil() -> None:
    im = render_soil(25.0, clutter=0.75, shadows=0.3, seed=2)
    assert im.soil_mask.mean() < 0.2
    e = estimate(im.frame, PAPER)
    assert e.vwc_pct is None and e.mean_gray is None
    assert e.reason == TOO_LITTLE_SOIL
    assert e.soil_fraction < 0.2
    assert e.detail is not None and "20%" in e.detail


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), 120, np.uint8),
        np.full((480, 640, 3), (40, 90, 140), np.uint8),
    ],
    ids=["black", "grey", "flat-soil-colour"],
)
def test_blank_frames(frame: np.ndarray) -> None:
    e = estimate(frame, PAPER)
    assert e.reason == BLANK and e.vwc_pct is None


def test_dark_frame_is_blank() -> None:
    e = estimate(render_soil(25.0, light=0.05, seed=3).frame, PAPER)
    assert e.reason == BLANK


@pytest.mark.parametrize("light", [3.0, 5.0])
def test_overexposed_frames(light: float) -> None:
    e = estimate(render_soil(25.0, light=light, seed=3).frame, PAPER)
    assert e.reason == OVEREXPOSED and e.vwc_pct is None
    assert estimate(np.full((48, 64, 3), 255, np.uint8), PAPER).reason == OVEREXPOSED


@pytest.mark.parametrize("fault", ["shadow", "dirt"])
def test_spoilt_card_makes_the_frame_unusable(fault: str) -> None:
    good = estimate(render_soil(25.0, card=True, light=0.8, seed=4).frame, CARD)
    assert good.reason is None and good.vwc_pct is not None
    bad = estimate(render_soil(25.0, card=True, card_fault=fault, light=0.8, seed=4).frame, CARD)
    assert bad.reason == CARD_NOT_UNIFORM
    assert bad.vwc_pct is None


def test_missing_card_is_unusable_not_wrong() -> None:
    # No card drawn: the card rectangle shows soil, whose grain is far from uniform grey.
    e = estimate(render_soil(25.0, seed=4).frame, CARD)
    assert e.reason == CARD_NOT_UNIFORM


def test_black_card_is_unreadable() -> None:
    im = render_soil(25.0, card=True, card_gray=5.0, seed=4)
    assert estimate(im.frame, CARD).reason == CARD_UNREADABLE


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((480, 640), np.uint8),
        np.zeros((480, 640, 3), np.float32),
        np.zeros((480, 640, 4), np.uint8),
        np.zeros((4, 4, 3), np.uint8),
    ],
    ids=["grey", "float", "bgra", "tiny"],
)
def test_frames_that_are_not_bgr_images_are_input_errors(frame: np.ndarray) -> None:
    with pytest.raises(InputError):
        estimate(frame, PAPER)


# -- resolution -------------------------------------------------------------------------------


def test_large_frames_measure_like_full_resolution() -> None:
    im = render_soil(30.0, size=(1920, 1080), clutter=0.2, shadows=0.1, seed=11)
    fast = measure(im.frame, PAPER)
    full = measure(im.frame, PAPER, max_work_pixels=None)
    assert fast.scale == 3 and full.scale == 1
    assert fast.mean_gray is not None and full.mean_gray is not None
    assert fast.mean_gray == pytest.approx(full.mean_gray, abs=0.3)
    # The one-pixel margin round exclusions is wider in full-resolution pixels when scaled down.
    assert fast.soil_fraction == pytest.approx(full.soil_fraction, abs=0.05)
    truth = float(cv2.cvtColor(im.frame, cv2.COLOR_BGR2GRAY)[im.soil_mask].mean())
    assert fast.mean_gray == pytest.approx(truth, abs=0.6)


# -- combining --------------------------------------------------------------------------------


def test_combine_ignores_frames_without_value() -> None:
    frames = [render_soil(v, clutter=0.1, seed=i).frame for i, v in enumerate((15, 20, 25, 30))]
    frames.append(np.zeros((480, 640, 3), np.uint8))
    estimates = [estimate(f, PAPER) for f in frames]
    values = [e.vwc_pct for e in estimates if e.vwc_pct is not None]
    assert len(values) == 4
    c = combine(estimates)
    assert c is not None
    assert c.n == 4
    assert c.mean == pytest.approx(sum(values) / 4)
    assert (c.min, c.max) == (min(values), max(values))
    assert c.spread == pytest.approx(max(values) - min(values))
    assert c.n_out_of_range == 0


def test_combine_counts_clamped_frames_and_returns_none_without_values() -> None:
    clamped = MoistureEstimate(9.85, 112.0, 0.9, False)
    ok = MoistureEstimate(30.0, 102.5, 0.9, True)
    none = MoistureEstimate(None, None, 0.05, False, TOO_LITTLE_SOIL)
    c = combine([clamped, ok, none])
    assert c is not None and c.n == 2 and c.n_out_of_range == 1
    assert combine([none]) is None
    assert combine([]) is None


# -- properties -------------------------------------------------------------------------------


@settings(max_examples=200)
@given(gray=st.floats(0.0, 255.0))
def test_curve_is_never_extrapolated(gray: float) -> None:
    vwc, in_range = vwc_from_gray(gray, PAPER)
    lo, hi = PAPER.gray_range
    assert in_range == (lo <= gray <= hi)
    # The paper's curve falls monotonically over 98..109: clamped values stay between its ends.
    assert _paper_curve(hi) - 1e-9 <= vwc <= _paper_curve(lo) + 1e-9
    assert vwc == pytest.approx(_paper_curve(min(max(gray, lo), hi)), abs=1e-9)


def test_the_profiles_mask_ranges_are_the_ones_used() -> None:
    frame = render_soil(25.0, seed=1).frame
    blue_soil = replace(
        PAPER, mask=replace(PAPER.mask, soil=HsvBox(h=(100, 130), s=(55, 255), v=(45, 250)))
    )
    assert estimate(frame, blue_soil).reason == TOO_LITTLE_SOIL
    no_margin = replace(PAPER, mask=replace(PAPER.mask, edge_px=0))
    cluttered = render_soil(25.0, clutter=0.3, seed=1).frame
    assert measure(cluttered, no_margin).soil_fraction > measure(cluttered, PAPER).soil_fraction


def test_flipped_view_of_a_frame_is_accepted() -> None:
    frame = render_soil(25.0, seed=1).frame
    a, b = estimate(frame, PAPER), estimate(frame[:, ::-1], PAPER)
    assert a.mean_gray is not None and b.mean_gray is not None
    assert b.mean_gray == pytest.approx(a.mean_gray, abs=0.05)
