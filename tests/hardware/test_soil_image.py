"""The synthetic soil generator: its colour model, ground truth, determinism and speed."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from hardware.sim.soil_image import LOAM, SoilColour, render_soil

# Table II of the paper: grey 109 at 10 % VWC, 98 at 51 %.
TABLE2_DRY = (10.0, 109.0)
TABLE2_WET = (51.0, 98.0)


def _gray(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float64)


def _hsv(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_BGR2HSV).astype(np.float64)


def test_same_arguments_same_frame_and_another_seed_another_frame() -> None:
    a = render_soil(25.0, clutter=0.2, shadows=0.1, card=True, seed=3)
    b = render_soil(25.0, clutter=0.2, shadows=0.1, card=True, seed=3)
    c = render_soil(25.0, clutter=0.2, shadows=0.1, card=True, seed=4)
    assert np.array_equal(a.frame, b.frame) and np.array_equal(a.soil_mask, b.soil_mask)
    assert not np.array_equal(a.frame, c.frame)


def test_size_is_width_by_height() -> None:
    im = render_soil(20.0, size=(320, 200))
    assert im.frame.shape == (200, 320, 3) and im.frame.dtype == np.uint8
    assert im.soil_mask.shape == (200, 320) and im.soil_mask.dtype == bool


def test_soil_grey_follows_the_colour_model_and_spans_table2() -> None:
    grays = {}
    for vwc in (5.0, 10.0, 20.0, 30.0, 40.0, 50.0):
        im = render_soil(vwc, seed=1)
        grays[vwc] = float(_gray(im.frame)[im.soil_mask].mean())
        assert grays[vwc] == pytest.approx(LOAM.gray(vwc), abs=0.5)
    values = [grays[v] for v in sorted(grays)]
    assert all(a > b for a, b in itertools.pairwise(values)), "darkens with water"
    assert grays[10.0] == pytest.approx(TABLE2_DRY[1], abs=1.5)
    assert grays[50.0] == pytest.approx(TABLE2_WET[1], abs=1.5)


def test_wetter_soil_is_more_saturated_and_keeps_its_hue() -> None:
    dry, wet = render_soil(5.0, seed=2), render_soil(50.0, seed=2)
    s_dry = _hsv(dry.frame)[..., 1][dry.soil_mask].mean() / 255
    s_wet = _hsv(wet.frame)[..., 1][wet.soil_mask].mean() / 255
    assert s_wet > s_dry + 0.08
    assert s_dry == pytest.approx(LOAM.saturation(5.0), abs=0.05)
    assert s_wet == pytest.approx(LOAM.saturation(50.0), abs=0.05)
    hue = np.median(_hsv(wet.frame)[..., 0][wet.soil_mask]) * 2
    assert hue == pytest.approx(LOAM.hue_deg, abs=4)


def test_soil_has_grain_texture() -> None:
    im = render_soil(25.0, noise=0.0, blur=0.0, seed=2)
    std = _gray(im.frame)[im.soil_mask].std()
    assert 4.0 < std < 20.0


@pytest.mark.parametrize("clutter", [0.1, 0.3, 0.5])
def test_clutter_covers_the_asked_fraction_and_is_plants_and_stones(clutter: float) -> None:
    im = render_soil(25.0, clutter=clutter, noise=0.0, seed=5)
    covered = 1.0 - im.soil_mask.mean()
    assert covered == pytest.approx(clutter, abs=0.05)
    hsv = _hsv(im.frame)
    other = ~im.soil_mask
    inner = cv2.erode(other.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    green = (hsv[..., 0] >= 35) & (hsv[..., 0] <= 70) & (hsv[..., 1] > 90)
    pale = (hsv[..., 1] < 40) & (hsv[..., 2] > 140)
    # Inside the clutter (away from blurred edges) every pixel is a plant or a stone/glare.
    assert (green | pale)[inner].mean() > 0.97
    assert green[inner].mean() > 0.3 and pale[inner].mean() > 0.1


def test_deep_shadows_cover_the_asked_fraction_and_are_dark() -> None:
    lit = render_soil(25.0, noise=0.0, seed=6)
    im = render_soil(25.0, shadows=0.2, noise=0.0, seed=6)
    shadow = ~im.soil_mask
    assert shadow.mean() == pytest.approx(0.2, abs=0.03)
    ratio = _gray(im.frame)[shadow].mean() / _gray(lit.frame)[shadow].mean()
    assert ratio < 0.4


def test_light_scales_the_scene() -> None:
    a = render_soil(25.0, light=1.0, noise=0.0, seed=7)
    b = render_soil(25.0, light=0.5, noise=0.0, seed=7)
    assert _gray(b.frame).mean() / _gray(a.frame).mean() == pytest.approx(0.5, abs=0.01)


def test_camera_noise_has_the_asked_deviation() -> None:
    a = render_soil(25.0, noise=0.0, seed=8)
    b = render_soil(25.0, noise=3.0, seed=8)
    d = b.frame.astype(np.float64) - a.frame.astype(np.float64)
    assert d.std() == pytest.approx(3.0, abs=0.2)
    assert abs(d.mean()) < 0.05


def test_card_is_a_uniform_neutral_grey_under_the_scene_light() -> None:
    for light in (0.6, 1.0, 1.4):
        im = render_soil(25.0, card=True, light=light, seed=9)
        assert im.card_rect_px is not None
        x0, y0, x1, y1 = im.card_rect_px
        assert (x0, y0) == (0, round(0.88 * 480))
        assert (x1, y1) == (round(0.12 * 640), 480)
        card = im.frame[y0 + 3 : y1 - 3, x0 + 3 : x1 - 3].astype(np.float64)
        assert card.mean() == pytest.approx(118.0 * light, rel=0.02)
        assert np.abs(card.mean(axis=(0, 1)) - card.mean()).max() < 1.0, "neutral"
        assert not im.soil_mask[y0:y1, x0:x1].any()


def test_spoilt_cards() -> None:
    shadowed = render_soil(25.0, card=True, card_fault="shadow", seed=9)
    x0, y0, x1, y1 = shadowed.card_rect_px or (0, 0, 0, 0)
    g = _gray(shadowed.frame)[y0 + 3 : y1 - 3, x0 + 3 : x1 - 3]
    half = g.shape[1] // 2
    assert g[:, : half - 3].mean() < 0.7 * g[:, half + 3 :].mean()
    dirty = render_soil(25.0, card=True, card_fault="dirt", seed=9)
    g = _gray(dirty.frame)[y0 + 3 : y1 - 3, x0 + 3 : x1 - 3]
    assert (np.abs(g - 118.0) > 10).mean() > 0.05


def test_another_soil_colour() -> None:
    red = SoilColour(name="red", hue_deg=8.0, gray_dry=95.0, gray_wet=70.0)
    im = render_soil(30.0, soil=red, seed=1)
    assert float(_gray(im.frame)[im.soil_mask].mean()) == pytest.approx(red.gray(30.0), abs=0.5)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="size"):
        render_soil(20.0, size=(4, 4))
    with pytest.raises(ValueError, match="fraction"):
        render_soil(20.0, clutter=1.5)
