"""Calibration: the Table II fit, order choice by leave-one-out, profiles in TOML, sample CSVs."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from core.calibration import (
    default_profile,
    fit,
    load_profile,
    profile_from_dict,
    profile_from_fit,
    profile_to_toml,
    read_samples,
)
from core.errors import CalibrationError, InputError
from core.soil_profile import FitStats, HsvBox, MaskRanges, Profile
from hardware.sim.soil_image import render_soil

TABLE2_SHARED = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "table2-gray-vs-moisture.csv"
)
TABLE2 = Path(__file__).resolve().parents[2] / "data" / "table2-gray-vs-moisture.csv"
# Table II of the paper, typed in from the paper itself (not read from the CSV above).
PAPER_GRAY = [98, 105.78, 104.8466, 104.4055, 103.6988, 102.4501, 102.13877, 100.2818, 109]
PAPER_VWC = [51, 20.67, 23.23, 25.25, 30.43, 31.38, 33.78, 41.6, 10]
PAPER_CURVE = (0.0544, -14.984, 996.78)


def _lstsq(x: np.ndarray, y: np.ndarray, order: int) -> np.ndarray:
    """Least squares through the Vandermonde matrix: independent of numpy.polyfit."""
    a = np.vander(x, order + 1)
    return np.linalg.lstsq(a, y, rcond=None)[0]


def _loo_closed_form(x: np.ndarray, y: np.ndarray, order: int) -> float:
    """Leave-one-out MSE from the hat matrix: e_i / (1 - h_ii), no refitting."""
    a = np.vander(x, order + 1)
    hat = a @ np.linalg.pinv(a)
    residuals = y - hat @ y
    return float(np.mean((residuals / (1 - np.diag(hat))) ** 2))


# -- the paper's table ------------------------------------------------------------------------


def test_table2_fit_chooses_order_2_and_reproduces_the_papers_coefficients() -> None:
    f = fit(PAPER_GRAY, PAPER_VWC)
    assert f.order == 2
    assert round(f.coefficients[0], 4) == PAPER_CURVE[0]
    assert round(f.coefficients[1], 3) == PAPER_CURVE[1]
    assert round(f.coefficients[2], 2) == PAPER_CURVE[2]
    assert f.gray_range == (98.0, 109.0)
    assert f.n == 9


def test_table2_statistics_match_an_independent_computation() -> None:
    x, y = np.array(PAPER_GRAY), np.array(PAPER_VWC)
    f = fit(x, y)
    ref = _lstsq(x, y, 2)
    np.testing.assert_allclose(f.coefficients, ref, rtol=1e-7)
    residuals = y - np.vander(x, 3) @ ref
    assert f.mse == pytest.approx(float(np.mean(residuals**2)), rel=1e-6)
    assert f.r2 == pytest.approx(1 - np.sum(residuals**2) / np.sum((y - y.mean()) ** 2), rel=1e-6)
    assert f.loo_mse == pytest.approx(_loo_closed_form(x, y, 2), rel=1e-6)
    loo = dict(f.candidates)
    assert loo[1] == pytest.approx(_loo_closed_form(x, y, 1), rel=1e-6)
    assert loo[2] < loo[1]


def test_table2_csv_is_read_as_the_papers_rows() -> None:
    samples = read_samples(TABLE2)
    assert [g for g, _ in samples] == pytest.approx(PAPER_GRAY)
    assert [v for _, v in samples] == pytest.approx(PAPER_VWC)


def test_the_repository_copy_of_table2_is_the_shared_one() -> None:
    if not TABLE2_SHARED.is_file():
        pytest.skip(f"{TABLE2_SHARED} is not beside this checkout")
    assert TABLE2.read_bytes() == TABLE2_SHARED.read_bytes()


def test_order_1_r2_matches_scipy_linregress() -> None:
    f = fit(PAPER_GRAY, PAPER_VWC, order=1)
    lr = stats.linregress(PAPER_GRAY, PAPER_VWC)
    assert f.order == 1
    assert f.coefficients == pytest.approx((lr.slope, lr.intercept), rel=1e-9)
    assert f.r2 == pytest.approx(lr.rvalue**2, rel=1e-9)


def test_default_profile_is_the_papers_curve() -> None:
    p = default_profile()
    assert p.coefficients == PAPER_CURVE
    assert p.gray_range == (98.0, 109.0)
    assert p.normalization == "none"
    assert p.card_gray == 118.0


# -- order choice -----------------------------------------------------------------------------


def test_loo_chooses_order_1_for_a_line_although_order_2_always_fits_better_in_sample() -> None:
    chosen = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        g = np.sort(rng.uniform(95, 115, 10))
        v = 400.0 - 3.5 * g + rng.normal(0, 1.0, g.size)
        chosen.append(fit(g, v).order)
        # In-sample error can only fall with the higher order: it cannot be the criterion.
        assert fit(g, v, order=2).mse <= fit(g, v, order=1).mse + 1e-12
    assert chosen.count(1) >= 16, chosen


def test_loo_chooses_order_2_for_a_parabola() -> None:
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        g = np.sort(rng.uniform(95, 115, 10))
        # Monotonic over 95..115 (vertex at 120), clearly curved.
        v = 0.2 * (g - 120.0) ** 2 + rng.normal(0, 1.0, g.size)
        f = fit(g, v)
        assert f.order == 2, (seed, f.candidates)


def test_curve_turning_inside_its_range_is_refused() -> None:
    g = np.linspace(90, 110, 9)
    v = 0.3 * (g - 100.0) ** 2 + 10.0  # vertex at 100, inside 90..110
    with pytest.raises(CalibrationError, match="turns at grey 100"):
        fit(g, v, order=2)
    # auto never picks the turning curve; a line is what is left.
    f = fit(g, v)
    assert f.order == 1
    assert any("order 2" in why for why in f.rejected)


@pytest.mark.parametrize(
    ("grays", "order", "needed"),
    [
        ([100, 101, 102], 2, "at least 4"),
        ([100, 101], 1, "at least 3"),
        ([100, 101], "auto", "at least 3"),
        ([100, 100, 100, 100, 100], 1, "got 1"),
    ],
)
def test_too_few_points_are_refused(grays: list[float], order: int | str, needed: str) -> None:
    with pytest.raises(CalibrationError, match=needed):
        fit(grays, np.linspace(10, 40, len(grays)), order)  # type: ignore[arg-type]


def test_bad_order_and_mismatched_lengths_are_refused() -> None:
    with pytest.raises(CalibrationError, match="order"):
        fit([1, 2, 3, 4], [1, 2, 3, 4], order=3)  # type: ignore[arg-type]
    with pytest.raises(CalibrationError, match="as many"):
        fit([1, 2, 3, 4], [1, 2, 3])


# -- profiles ---------------------------------------------------------------------------------


def test_profile_round_trips_through_toml(tmp_path: Path) -> None:
    f = fit(PAPER_GRAY, PAPER_VWC)
    card = replace(default_profile(), normalization="card", card_rect=(0.8, 0.0, 0.2, 0.1))
    p = profile_from_fit(
        f, soil="red loam", fitted_at="2026-01-02T03:04:05+00:00", fitted_from="x.csv", base=card
    )
    path = tmp_path / "p.toml"
    path.write_text(profile_to_toml(p), encoding="utf-8")
    back = load_profile(path)
    assert back == p
    assert back.stats == FitStats(order=2, n=9, mse=f.mse, loo_mse=f.loo_mse, r2=f.r2)
    # The text is plain TOML that any reader understands.
    assert tomllib.loads(path.read_text())["coefficients"] == list(f.coefficients)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


GOOD = 'soil = "s"\ncoefficients = [-3.7, 415.3]\ngray_range = [98.0, 109.0]\n'


@pytest.mark.parametrize(
    ("text", "names"),
    [
        (GOOD + "colour = 3\n", "colour"),
        ('soil = "s"\ngray_range = [98.0, 109.0]\n', "coefficients"),
        (GOOD.replace("[-3.7, 415.3]", '"steep"'), "coefficients"),
        (GOOD.replace("[98.0, 109.0]", "[109.0, 98.0]"), "gray_range"),
        (GOOD.replace("[98.0, 109.0]", "[98.0]"), "gray_range"),
        (GOOD + 'normalization = "gamma"\n', "normalization"),
        (GOOD + "card_rect = [0.9, 0.9, 0.5, 0.5]\n", "card_rect"),
        (GOOD + "card_gray = 300\n", "card_gray"),
        (GOOD + "[mask.soil]\nh = [0, 20]\ns = [200, 100]\nv = [0, 255]\n", "mask.soil.s"),
        (GOOD + "[mask.plants]\nh = [0, 20]\n", "mask.plants.s"),
        (GOOD + "[mask]\nfoo = 1\n", "mask.foo"),
        (GOOD + "[stats]\norder = 2\n", "stats.n"),
        (
            'soil = "s"\ncoefficients = [0.3, -60.0, 3010.0]\ngray_range = [90.0, 110.0]\n',
            "coefficients",
        ),
        ("soil = \n", "not valid TOML"),
    ],
)
def test_invalid_profile_names_the_key(tmp_path: Path, text: str, names: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(CalibrationError, match=names) as info:
        load_profile(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_profile_is_a_calibration_error(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no such profile"):
        load_profile(tmp_path / "none.toml")


def test_minimal_profile_takes_the_defaults(tmp_path: Path) -> None:
    p = load_profile(_write(tmp_path, GOOD))
    assert p.mask == MaskRanges()
    assert p.normalization == "none"
    assert p.stats is None


def test_profile_rejects_an_unprintable_soil_name() -> None:
    with pytest.raises(CalibrationError, match="soil"):
        Profile(soil="a\nb", coefficients=(-3.0, 400.0), gray_range=(98.0, 109.0))


def test_mask_box_with_wrapping_hue_is_accepted() -> None:
    p = Profile(
        soil="red",
        coefficients=(-3.0, 400.0),
        gray_range=(98.0, 109.0),
        mask=MaskRanges(soil=HsvBox(h=(170, 15), s=(40, 255), v=(30, 250))),
    )
    assert p.mask.soil.h == (170, 15)


# -- sample files -----------------------------------------------------------------------------


def test_gray_csv_skips_comments_and_blank_lines(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("# dry soil first\nmean_gray,vwc_pct\n\n110.5,5\n 105 , 20 \n", "utf-8")
    assert read_samples(path) == [(110.5, 5.0), (105.0, 20.0)]


@pytest.mark.parametrize(
    ("body", "line", "what"),
    [
        ("mean_gray,vwc_pct\n100,20\nabc,30\n", 3, "not a number"),
        ("mean_gray,vwc_pct\n100,20\n\n101,30,4\n", 4, "2 fields"),
        ("mean_gray,vwc_pct\n100,120\n", 2, "outside 0..100"),
        ("mean_gray,vwc_pct\n300,20\n", 2, "outside 0..255"),
        ("grey,moisture\n100,20\n", 1, "header"),
        ("image,vwc_pct\nnothere.png,20\n", 2, "no such image"),
    ],
)
def test_bad_row_names_its_line(tmp_path: Path, body: str, line: int, what: str) -> None:
    path = tmp_path / "s.csv"
    path.write_text(body, encoding="utf-8")
    with pytest.raises(CalibrationError, match=what) as info:
        read_samples(path)
    assert f"line {line}" in str(info.value)
    assert isinstance(info.value, InputError)


def test_empty_or_missing_samples_file(tmp_path: Path) -> None:
    (tmp_path / "e.csv").write_text("", encoding="utf-8")
    with pytest.raises(CalibrationError, match="no samples"):
        read_samples(tmp_path / "e.csv")
    with pytest.raises(CalibrationError, match="no such samples file"):
        read_samples(tmp_path / "missing.csv")


def test_image_csv_measures_each_image_relative_to_the_csv(tmp_path: Path) -> None:
    (tmp_path / "photos").mkdir()
    lines = ["image,vwc_pct"]
    truth = []
    for i, vwc in enumerate((10.0, 25.0, 40.0)):
        im = render_soil(vwc, clutter=0.1, seed=i)
        name = f"photos/soil-{i}.png"
        assert cv2.imwrite(str(tmp_path / name), im.frame)
        lines.append(f"{name},{vwc}")
        # The grey level of the true soil pixels, straight from the generator's ground truth.
        gray = cv2.cvtColor(im.frame, cv2.COLOR_BGR2GRAY)
        truth.append(float(gray[im.soil_mask].mean()))
    (tmp_path / "samples.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    samples = read_samples(tmp_path / "samples.csv", default_profile())
    assert [v for _, v in samples] == [10.0, 25.0, 40.0]
    assert [g for g, _ in samples] == pytest.approx(truth, abs=0.6)


def test_image_without_soil_is_a_bad_row(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "black.png"), np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "s.csv").write_text("image,vwc_pct\nblack.png,10\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match=r"line 2: black\.png: no grey level"):
        read_samples(tmp_path / "s.csv")


@settings(max_examples=60)
@given(
    soil=st.text(st.characters(categories=("L", "N", "Zs", "P")), min_size=1, max_size=30).filter(
        str.strip
    ),
    slope=st.floats(-20.0, -0.1),
    intercept=st.floats(-1000.0, 3000.0),
    lo=st.floats(10.0, 200.0),
    width=st.floats(1.0, 50.0),
    normalization=st.sampled_from(["none", "lightness", "card"]),
)
def test_any_valid_profile_round_trips(
    soil: str, slope: float, intercept: float, lo: float, width: float, normalization: str
) -> None:
    p = Profile(
        soil=soil,
        coefficients=(slope, intercept),
        gray_range=(lo, lo + width),
        normalization=normalization,  # type: ignore[arg-type]
        fitted_from='a "quoted" file.csv',
    )
    assert profile_from_dict(tomllib.loads(profile_to_toml(p))) == p


@settings(max_examples=60)
@given(a=st.floats(-10.0, -0.2), b=st.floats(100.0, 2000.0))
def test_exact_line_is_recovered(a: float, b: float) -> None:
    g = np.linspace(90.0, 115.0, 8)
    f = fit(g, a * g + b)
    assert f.order == 1 or abs(f.coefficients[0]) < 1e-6
    np.testing.assert_allclose(np.polyval(f.coefficients, g), a * g + b, atol=1e-6)
