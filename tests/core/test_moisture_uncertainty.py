"""Every camera estimate's uncertainty, and the estimator on two independent soil-photo generators.

The project's generator (`hardware.sim.soil_image`) and `tests/core/soil_photos_alt.py`, built
on other assumptions, each calibrated the paper's way and checked on other photos: RMSE, and
the coverage of the stated sd (share of true VWC within +/- 1.645 sd). `pytest -s` prints them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest
from soil_photos_alt import PLANT, SHADOW, STONE, STRAW, gray_for_vwc, render_alt

from core.calibration import default_profile, fit, profile_from_fit
from core.moisture import estimate, measure, uncertainty
from core.soil_profile import FitStats, Profile
from hardware.sim.soil_image import render_soil

CAL_VWC = np.linspace(10.0, 50.0, 10)
"""One calibration photo per step, over the moistures Table II covers."""
N_CHECK = 60
Z90 = 1.645
"""+/- 1.645 sd holds 90 % of a normal error."""
COVERAGE_BAND = (0.85, 0.97)
"""The target is 85..95 %; one frame of the 60 is 1.7 points, so the test allows one more."""


@dataclass(frozen=True)
class Figures:
    rmse: float
    worst: float
    coverage: float
    mean_sd: float
    loo_rmse: float


def _calibrate(render: Callable[[float, int], np.ndarray]) -> Profile:
    base = default_profile()
    grays = []
    for i, vwc in enumerate(CAL_VWC):
        m = measure(render(float(vwc), 100 + i), base)
        assert m.mean_gray is not None, m.detail
        grays.append(m.mean_gray)
    return profile_from_fit(
        fit(grays, CAL_VWC), soil="generated", fitted_at="", fitted_from="generated", base=base
    )


def _project_check() -> list[tuple[float, np.ndarray]]:
    rng = np.random.default_rng(2024)
    out = []
    for i in range(N_CHECK):
        vwc = float(rng.uniform(10.0, 50.0))
        im = render_soil(
            vwc,
            clutter=float(rng.uniform(0.0, 0.3)),
            shadows=float(rng.uniform(0.0, 0.2)),
            noise=float(rng.uniform(1.0, 4.0)),
            seed=5000 + i,
        )
        out.append((vwc, im.frame))
    return out


def _alt_check() -> list[tuple[float, np.ndarray]]:
    rng = np.random.default_rng(77)
    out = []
    for i in range(N_CHECK):
        vwc = float(rng.uniform(10.0, 50.0))
        im = render_alt(
            vwc,
            plants=float(rng.uniform(0.0, 0.2)),
            stones=float(rng.uniform(0.0, 0.1)),
            shadows=float(rng.uniform(0.0, 0.25)),
            noise=float(rng.uniform(1.0, 4.0)),
            jpeg_quality=int(rng.integers(60, 95)),
            seed=9000 + i,
        )
        out.append((vwc, im.frame))
    return out


def _figures(profile: Profile, frames: list[tuple[float, np.ndarray]]) -> Figures:
    errors, sds = [], []
    for vwc, frame in frames:
        e = estimate(frame, profile)
        assert e.vwc_pct is not None and e.sd_pct is not None, e.detail
        errors.append(e.vwc_pct - vwc)
        sds.append(e.sd_pct)
    err, sd = np.array(errors), np.array(sds)
    assert profile.stats is not None
    return Figures(
        rmse=float(np.sqrt(np.mean(err**2))),
        worst=float(np.abs(err).max()),
        coverage=float(np.mean(np.abs(err) <= Z90 * sd)),
        mean_sd=float(sd.mean()),
        loo_rmse=profile.stats.loo_rmse,
    )


def _show(name: str, f: Figures) -> None:
    print(
        f"\n{name}: RMSE {f.rmse:.2f} % VWC (worst {f.worst:.2f}), calibration LOO RMSE"
        f" {f.loo_rmse:.2f}, mean sd {f.mean_sd:.2f}, coverage of +/-1.645 sd {f.coverage:.0%}"
    )


@pytest.fixture(scope="module")
def project() -> Figures:
    profile = _calibrate(lambda v, s: render_soil(v, clutter=0.1, seed=s).frame)
    f = _figures(profile, _project_check())
    _show("project generator", f)
    return f


@pytest.fixture(scope="module")
def alt() -> Figures:
    profile = _calibrate(lambda v, s: render_alt(v, plants=0.05, stones=0.05, seed=s).frame)
    f = _figures(profile, _alt_check())
    _show("independent generator", f)
    return f


# -- accuracy and coverage on both generators ---------------------------------------------------


def test_error_on_the_independent_generator_is_near_its_calibrations_own(alt: Figures) -> None:
    # Before the outlier tests and the robust centre this was 13 % VWC: soft shadows and
    # straw got through the HSV boxes.
    assert alt.rmse <= 2.5
    assert alt.rmse <= 1.6 * alt.loo_rmse


def test_error_on_the_projects_generator_stays_small(project: Figures) -> None:
    assert project.rmse <= 0.8


def test_stated_sd_covers_the_independent_generators_errors_as_stated(alt: Figures) -> None:
    lo, hi = COVERAGE_BAND
    assert lo <= alt.coverage <= hi, alt


def test_stated_sd_is_never_too_small_nor_inflated(project: Figures, alt: Figures) -> None:
    # The project's generator over-covers: its texture fields are normalised to a mean of
    # exactly zero over each frame, so its frames vary less than real soil (and than the tile
    # scatter says). Over-covering there is allowed, by a bounded factor.
    for f in (project, alt):
        assert f.coverage >= COVERAGE_BAND[0], f
    assert project.mean_sd <= 2.5 * project.rmse, project
    assert alt.mean_sd <= 1.5 * alt.rmse, alt


# -- the mask against the independent generator's labels ---------------------------------------


@pytest.mark.parametrize(
    ("scene", "label", "most"),
    [
        ({"shadows": 0.25}, SHADOW, 0.05),
        ({"plants": 0.2}, STRAW, 0.06),
        ({"plants": 0.2}, PLANT, 0.12),
        ({"stones": 0.15}, STONE, 0.16),
    ],
    ids=["soft-shadow", "straw", "grass", "gravel"],
)
@pytest.mark.parametrize("seed", [1, 2])
def test_mask_rejects_what_is_not_lit_soil(scene: dict, label: int, most: float, seed: int) -> None:
    # The HSV boxes alone admitted 87..92 % of the soft shadows and 86..89 % of the straw.
    # Labelled edges are a pixel wider than drawn, so a few per cent of plant/stone remain.
    im = render_alt(30.0, seed=seed, **scene)
    m = measure(im.frame, default_profile())
    assert m.mask is not None
    mask = m.mask > 0
    admitted = (mask & (im.labels == label)).sum() / (im.labels == label).sum()
    assert admitted <= most
    assert (mask & im.soil_mask).sum() / im.soil_mask.sum() >= 0.8


def test_grey_level_is_the_soils_under_soft_shadows_and_clutter() -> None:
    clean = render_alt(30.0, seed=3)
    messy = render_alt(30.0, seed=3, plants=0.15, stones=0.1, shadows=0.25)
    g_clean = measure(clean.frame, default_profile()).mean_gray
    g_messy = measure(messy.frame, default_profile()).mean_gray
    assert g_clean is not None and g_messy is not None
    # One grey level is about 3.5 % VWC on the paper's curve.
    assert g_messy == pytest.approx(g_clean, abs=0.5)


# -- the robust centre -------------------------------------------------------------------------


def test_grey_centre_is_robust_to_contamination_the_mask_lets_through() -> None:
    # Scattered single pixels 3 sd darker than the soil, of the soil's own hue: they pass the
    # HSV boxes and the 3.5 sd pixel test. A mean moves by 10 % x 3 sd; a robust centre by
    # far less.
    frame = render_soil(30.0, noise=1.0, seed=21).frame
    base = measure(frame, default_profile())
    assert base.mean_gray is not None and base.gray_sd is not None and base.mask is not None
    rng = np.random.default_rng(5)
    spoilt = frame.copy()
    pick = rng.random(frame.shape[:2]) < 0.10
    dark = 1.0 - 3.0 * base.gray_sd / base.mean_gray
    spoilt[pick] = np.clip(spoilt[pick].astype(float) * dark, 0, 255).astype(np.uint8)
    m = measure(spoilt, default_profile())
    assert m.mean_gray is not None and m.mask is not None
    soil = m.mask > 0
    plain_mean = float(cv2.cvtColor(spoilt, cv2.COLOR_BGR2GRAY)[soil].mean())
    mean_shift = base.mean_gray - plain_mean
    assert mean_shift > 1.2
    assert base.mean_gray - m.mean_gray < 0.6 * mean_shift


def test_grey_centre_is_not_stuck_on_whole_grey_levels() -> None:
    # A median of whole levels moves in steps of 0.5: 1.8 % VWC on the paper's curve.
    grays = [
        measure(render_soil(v, seed=4).frame, default_profile()).mean_gray
        for v in np.linspace(30.0, 31.0, 6)
    ]
    assert all(g is not None for g in grays)
    steps = np.diff(np.array(grays, dtype=float))
    assert np.all(steps < 0)


# -- the sd of one estimate --------------------------------------------------------------------


def _with_loo(profile: Profile, loo_rmse: float) -> Profile:
    return replace(profile, stats=FitStats(order=2, n=9, mse=1.0, loo_mse=loo_rmse**2, r2=0.99))


def test_sd_is_the_loo_error_and_the_grey_error_through_the_slope() -> None:
    p = _with_loo(default_profile(), 1.2)
    g = 103.0
    slope = abs(2 * 0.0544 * g - 14.984)
    assert uncertainty(g, 0.0, p) == pytest.approx(1.2)
    assert uncertainty(g, 0.3, p) == pytest.approx(np.hypot(1.2, slope * 0.3))


def test_sd_grows_with_how_far_a_clamped_grey_lies_outside_the_range() -> None:
    p = _with_loo(default_profile(), 1.0)
    inside = uncertainty(109.0, 0.0, p)
    assert uncertainty(111.0, 0.0, p) > inside + 2.0
    assert uncertainty(115.0, 0.0, p) > uncertainty(111.0, 0.0, p)


def test_sd_of_the_papers_profile_is_its_table2_loo_error() -> None:
    # Table II's nine rows: leave-one-out MSE 1.3467 for the parabola.
    e = estimate(render_soil(30.0, seed=1).frame, default_profile())
    assert e.sd_pct is not None
    assert np.sqrt(1.3467) <= e.sd_pct <= np.sqrt(1.3467) + 0.5


def test_a_frame_with_little_soil_states_a_wider_sd() -> None:
    p = default_profile()
    open_soil = estimate(render_alt(30.0, seed=8).frame, p)
    crowded = estimate(render_alt(30.0, seed=8, plants=0.35, stones=0.2).frame, p)
    assert open_soil.sd_pct is not None and crowded.sd_pct is not None
    assert crowded.soil_fraction < open_soil.soil_fraction
    assert crowded.sd_pct > open_soil.sd_pct


def test_soil_in_a_single_strip_still_gets_a_value_and_an_sd() -> None:
    # Soil in two rows of tiles only: y and y^2 are collinear there, the quadratic light
    # surface is underdetermined, and the value and its sd must still be sound.
    frame = render_soil(30.0, seed=6).frame.copy()
    frame[:200] = (40, 160, 60)
    frame[280:] = (40, 160, 60)
    e = estimate(frame, replace(default_profile(), min_soil_fraction=0.1))
    assert e.vwc_pct is not None and e.sd_pct is not None
    assert e.vwc_pct == pytest.approx(30.0, abs=5.0)


def test_the_independent_generator_follows_table2() -> None:
    # Its soil's grey is set from the VWC by the paper's curve: 109 at 10 %, 98 at 51 %.
    assert gray_for_vwc(10.0) == pytest.approx(109.0, abs=0.3)
    assert gray_for_vwc(51.0) == pytest.approx(98.0, abs=0.3)
    # The middle of the frame, where the vignetting is slight, averaged over a few photos
    # (its clods are coarse).
    centres = [
        cv2.cvtColor(render_alt(30.0, seed=s).frame, cv2.COLOR_BGR2GRAY)[140:340, 220:420].mean()
        for s in range(6)
    ]
    assert float(np.mean(centres)) == pytest.approx(gray_for_vwc(30.0), abs=1.5)
