"""End to end on generated soil: calibrate on one set of frames, check estimates on another."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.calibration import default_profile, fit, profile_from_fit
from core.moisture import estimate, measure
from core.soil_profile import Profile
from hardware.sim.soil_image import render_soil

CAL_VWC = np.linspace(5.0, 50.0, 10)
"""The paper's procedure: known water added to dry soil, one photo per step."""
N_TEST = 24


def _calibrate(normalization: str, *, light: float = 1.0) -> Profile:
    base = replace(default_profile(), normalization=normalization)
    card = normalization == "card"
    grays = []
    for i, vwc in enumerate(CAL_VWC):
        im = render_soil(vwc, clutter=0.1, light=light, card=card, seed=100 + i)
        m = measure(im.frame, base)
        assert m.mean_gray is not None, m.detail
        grays.append(m.mean_gray)
    f = fit(grays, CAL_VWC)
    return profile_from_fit(f, soil="sim-loam", fitted_at="", fitted_from="generated", base=base)


def _test_set(*, vary_light: bool, card: bool) -> list[tuple[float, np.ndarray]]:
    """Different seeds, moistures, clutter up to 30 %, shadows, noise; light 0.6..1.4 if asked."""
    rng = np.random.default_rng(2024)
    lights = np.linspace(0.6, 1.4, N_TEST) if vary_light else np.ones(N_TEST)
    rng.shuffle(lights)
    frames = []
    for i in range(N_TEST):
        vwc = float(rng.uniform(5.0, 50.0))
        im = render_soil(
            vwc,
            clutter=float(rng.uniform(0.0, 0.3)),
            shadows=float(rng.uniform(0.0, 0.2)),
            noise=float(rng.uniform(1.0, 4.0)),
            light=float(lights[i]),
            card=card,
            seed=5000 + i,
        )
        frames.append((vwc, im.frame))
    return frames


def _rmse(profile: Profile, frames: list[tuple[float, np.ndarray]]) -> float:
    errors = []
    for vwc, frame in frames:
        e = estimate(frame, profile)
        assert e.vwc_pct is not None, e.detail
        errors.append(e.vwc_pct - vwc)
    return float(np.sqrt(np.mean(np.square(errors))))


@pytest.fixture(scope="module")
def steady_frames() -> list[tuple[float, np.ndarray]]:
    return _test_set(vary_light=False, card=False)


@pytest.fixture(scope="module")
def changing_light_frames() -> list[tuple[float, np.ndarray]]:
    return _test_set(vary_light=True, card=True)


def test_none_under_steady_light_within_2_pct_vwc(steady_frames: list) -> None:
    rmse = _rmse(_calibrate("none"), steady_frames)
    assert rmse <= 2.0, rmse


def test_card_under_light_from_0_6_to_1_4_within_2_pct_vwc(changing_light_frames: list) -> None:
    rmse = _rmse(_calibrate("card"), changing_light_frames)
    assert rmse <= 2.0, rmse


def test_card_calibrated_under_other_light_still_holds(changing_light_frames: list) -> None:
    # Calibrated in dim light, used in any light: the card takes the difference out.
    assert _rmse(_calibrate("card", light=0.7), changing_light_frames) <= 2.0


def test_none_fails_when_the_light_changes(changing_light_frames: list) -> None:
    # The reason `card` exists: without it a cloud reads as water.
    profile = _calibrate("none")
    frames = changing_light_frames
    errors = []
    for vwc, frame in frames:
        e = estimate(frame, profile)
        if e.vwc_pct is not None:
            errors.append(e.vwc_pct - vwc)
    assert float(np.sqrt(np.mean(np.square(errors)))) > 8.0


def test_lightness_leaves_little_of_the_moisture_signal() -> None:
    none = default_profile()
    lightness = replace(none, normalization="lightness")

    def gray(profile: Profile, vwc: float, light: float = 1.0) -> float:
        m = measure(render_soil(vwc, clutter=0.1, light=light, seed=9).frame, profile)
        assert m.mean_gray is not None
        return m.mean_gray

    signal_none = gray(none, 5.0) - gray(none, 50.0)
    signal_lightness = abs(gray(lightness, 5.0) - gray(lightness, 50.0))
    light_effect = abs(gray(lightness, 25.0, 0.6) - gray(lightness, 25.0, 1.4))
    assert signal_none > 10.0
    # Holding HLS lightness constant removes the darkening, which is most of the signal ...
    assert signal_lightness < 0.1 * signal_none
    # ... and what is left is no bigger than what a change of light does to it.
    assert light_effect > 0.5 * signal_lightness


@pytest.mark.parametrize("vwc", [10.0, 20.0, 30.0, 40.0, 50.0])
def test_papers_profile_is_plausible_on_generated_soil(vwc: float) -> None:
    e = estimate(
        render_soil(vwc, clutter=0.15, shadows=0.1, seed=int(vwc)).frame, default_profile()
    )
    assert e.vwc_pct is not None
    assert e.vwc_pct == pytest.approx(vwc, abs=5.0)
