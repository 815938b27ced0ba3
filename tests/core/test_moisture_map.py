"""The moisture map against independent computations: the kriging posterior (a dense GP with
a near-flat mean, solved by scipy), aging, subfield means, the dry fraction (Monte Carlo from
the joint posterior) and the greedy viewpoint choice (brute force)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.distance import cdist
from scipy.stats import norm

from core.grid import FieldMap, Subfield
from core.moisture_map import (
    GPParams,
    MapSettings,
    Sample,
    build_map,
    choose_viewpoints_by_variance,
    fit_params,
    normal_cdf,
    p_dry_fraction_above,
    verdict_from_fraction,
)

CELL = 50.0
PARAMS = GPParams(range_mm=220.0, sill_pct2=5.0, between_pct2=12.0)
FLAT = 1e7  # the independent computation's "flat" prior variance of the field mean


def two_beds(rows: int = 10, cols: int = 15) -> FieldMap:
    """Two beds left and right of a path column (col 7), a third bed with no sample (row 0)."""
    soil = np.zeros((rows, cols), np.int16)
    soil[1:, :7] = 1
    soil[1:, 8:] = 2
    soil[0, :] = 3
    subs = tuple(
        Subfield(f"S{k}", np.argwhere(soil == k), tuple(np.argwhere(soil == k).mean(0)), ())
        for k in (1, 2, 3)
    )
    return FieldMap(
        navigable=soil == 0,
        cell_mm=CELL,
        field_mm=(cols * CELL, rows * CELL),
        subfields=subs,
        soil=soil,
    )


def samples_on(fmap: FieldMap, n: int, seed: int, t_s: float = 0.0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    cells = np.argwhere((fmap.soil == 1) | (fmap.soil == 2))
    pick = cells[rng.choice(len(cells), n, replace=False)]
    out = []
    for r, c in pick:
        base = 18.0 if fmap.soil[r, c] == 1 else 27.0
        x, y = (c + rng.uniform(0.1, 0.9)) * CELL, (r + rng.uniform(0.1, 0.9)) * CELL
        out.append(Sample(x, y, base + rng.normal(0, 2.0), float(rng.uniform(0.5, 2.0)), t_s))
    return out


def dense_posterior(
    fmap: FieldMap,
    samples: list[Sample],
    noise_var: np.ndarray,
    params: GPParams,
    points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The textbook GP posterior (mean, full covariance) at cell `points` ((n, 2) row, col):
    f = m + b_subfield + g, m ~ N(0, FLAT), b ~ N(0, between), g ~ GP(sill, Matérn 3/2)
    within a subfield; written from the formulas with scipy, not from the module."""
    xs = np.array([(s.x_mm, s.y_mm) for s in samples])
    ys = np.array([s.vwc_pct for s in samples])
    lab_s = np.array([fmap.soil[int(y // CELL), int(x // CELL)] for x, y in xs])
    xp = np.stack([(points[:, 1] + 0.5) * CELL, (points[:, 0] + 0.5) * CELL], 1)
    lab_p = fmap.soil[points[:, 0], points[:, 1]]

    def k(a, la, b, lb):
        d = cdist(a, b)
        r = np.sqrt(3.0) * d / params.range_mm
        within = params.sill_pct2 * (1 + r) * np.exp(-r) + params.between_pct2
        return FLAT + np.where(la[:, None] == lb[None, :], within, 0.0)

    kss = k(xs, lab_s, xs, lab_s) + np.diag(noise_var)
    kps = k(xp, lab_p, xs, lab_s)
    kpp = k(xp, lab_p, xp, lab_p)
    cho = scipy.linalg.cho_factor(kss)
    mean = kps @ scipy.linalg.cho_solve(cho, ys)
    cov = kpp - kps @ scipy.linalg.cho_solve(cho, kps.T)
    return mean, cov


def test_map_is_the_exact_kriging_posterior() -> None:
    fmap = two_beds()
    samples = samples_on(fmap, 14, seed=1)
    m = build_map(fmap, samples, 0.0, params=PARAMS)
    soil = np.argwhere(fmap.soil > 0)
    noise = np.array([s.sd_pct**2 for s in samples])
    mean, cov = dense_posterior(fmap, samples, noise, PARAMS, soil)
    np.testing.assert_allclose(m.vwc_pct[soil[:, 0], soil[:, 1]], mean, atol=2e-3)
    np.testing.assert_allclose(m.sd_pct[soil[:, 0], soil[:, 1]], np.sqrt(np.diag(cov)), atol=2e-3)
    # Off the soil: NaN; the bed with no sample falls back to the field mean, wide.
    assert np.isnan(m.vwc_pct[fmap.soil == 0]).all() and np.isnan(m.sd_pct[fmap.soil == 0]).all()
    assert m.sd_pct[0].min() > np.sqrt(PARAMS.sill_pct2 + PARAMS.between_pct2)
    # Beds keep their own means: the path between them is not a blend.
    assert m.vwc_pct[5, 6] < 21.0 < m.vwc_pct[5, 8]


def test_old_samples_count_less_at_the_stated_rate() -> None:
    fmap = two_beds()
    samples = samples_on(fmap, 10, seed=2, t_s=0.0)
    hours, rate = 5.0, 0.8
    settings = MapSettings(aging_pct2_per_h=rate)
    aged = build_map(fmap, samples, hours * 3600.0, settings, params=PARAMS)
    soil = np.argwhere(fmap.soil > 0)
    noise = np.array([s.sd_pct**2 + rate * hours for s in samples])
    mean, cov = dense_posterior(fmap, samples, noise, PARAMS, soil)
    np.testing.assert_allclose(aged.vwc_pct[soil[:, 0], soil[:, 1]], mean, atol=2e-3)
    np.testing.assert_allclose(
        aged.sd_pct[soil[:, 0], soil[:, 1]], np.sqrt(np.diag(cov)), atol=2e-3
    )
    fresh = build_map(fmap, samples, 0.0, settings, params=PARAMS)
    assert (aged.sd_pct[fmap.soil > 0] > fresh.sd_pct[fmap.soil > 0]).all()
    # An old reading and a new one that disagree, at one spot: the map follows the new one.
    old = Sample(100.0, 300.0, 10.0, 1.0, 0.0)
    new = Sample(100.0, 300.0, 30.0, 1.0, hours * 3600.0)
    both = build_map(fmap, [old, new], hours * 3600.0, settings, params=PARAMS)
    assert both.vwc_pct[6, 2] > 25.0
    # A sample from the future is not younger than now: it is never given less variance.
    ahead = build_map(fmap, [Sample(100.0, 300.0, 10.0, 1.0, 9e9)], 0.0, settings, params=PARAMS)
    assert ahead.sd_pct[6, 2] == pytest.approx(
        build_map(
            fmap, [Sample(100.0, 300.0, 10.0, 1.0, 0.0)], 0.0, settings, params=PARAMS
        ).sd_pct[6, 2]
    )


def test_subfield_means_follow_dense_samples() -> None:
    fmap = two_beds()
    rows, cols = np.nonzero((fmap.soil == 1) | (fmap.soil == 2))
    samples = [
        Sample((c + 0.5) * CELL, (r + 0.5) * CELL, 15.0 if fmap.soil[r, c] == 1 else 31.0, 0.3, 0.0)
        for r, c in zip(rows, cols, strict=True)
    ]
    m = build_map(fmap, samples, 0.0, params=PARAMS)
    assert m.subfields["S1"].mean_vwc_pct == pytest.approx(15.0, abs=0.05)
    assert m.subfields["S2"].mean_vwc_pct == pytest.approx(31.0, abs=0.05)
    assert m.subfields["S1"].mean_sd_pct < 0.2
    # The unsampled bed: the field's mean, and unsure of it.
    assert m.subfields["S3"].mean_vwc_pct == pytest.approx(np.mean([15.0, 31.0]), abs=3.0)
    assert m.subfields["S3"].mean_sd_pct > 2.0
    assert m.subfields["S1"].dry_fraction > 0.99 and m.subfields["S2"].dry_fraction < 0.01


def test_dry_fraction_and_its_spread_match_monte_carlo() -> None:
    fmap = two_beds()
    samples = samples_on(fmap, 6, seed=3)
    settings = MapSettings(dry_threshold_pct=19.0, summary_cells=1000, draws=4000, seed=5)
    m = build_map(fmap, samples, 0.0, settings, params=PARAMS)
    noise = np.array([s.sd_pct**2 for s in samples])
    rng = np.random.default_rng(11)
    for sid, label in (("S1", 1), ("S2", 2)):
        cells = np.argwhere(fmap.soil == label)
        mean, cov = dense_posterior(fmap, samples, noise, PARAMS, cells)
        draws = rng.multivariate_normal(mean, cov, size=20000, method="eigh")
        shares = (draws < 19.0).mean(1)
        got = m.subfields[sid]
        assert got.dry_fraction == pytest.approx(shares.mean(), abs=0.01)
        assert got.dry_fraction_sd == pytest.approx(shares.std(), rel=0.1, abs=0.01)
        assert got.mean_sd_pct == pytest.approx(draws.mean(1).std(), rel=0.1)
        for d in (0.2, 0.5):
            assert p_dry_fraction_above(got, d) == pytest.approx((shares > d).mean(), abs=0.03)
    assert 0.05 < m.subfields["S1"].dry_fraction < 0.95  # the case tests something


def test_normal_cdf_is_phi() -> None:
    z = np.linspace(-8, 8, 1601)
    np.testing.assert_allclose(normal_cdf(z), norm.cdf(z), atol=2e-7)


def test_verdict_from_the_fraction() -> None:
    fmap = two_beds()
    rows, cols = np.nonzero(fmap.soil == 1)
    half = [
        Sample((c + 0.5) * CELL, (r + 0.5) * CELL, 14.0 if c < 3 else 30.0, 0.5, 0.0)
        for r, c in zip(rows, cols, strict=True)
    ]
    m = build_map(fmap, half, 0.0, params=PARAMS)
    s1 = m.subfields["S1"]
    assert s1.dry_fraction == pytest.approx(3 / 7, abs=0.05)  # three of its seven columns
    assert verdict_from_fraction(s1, dry_fraction=0.3, confidence=0.9) == "confirmed"
    assert verdict_from_fraction(s1, dry_fraction=0.6, confidence=0.9) == "false-alarm"
    # Nothing known about S3 (one far sample elsewhere): not sure enough to confirm.
    assert verdict_from_fraction(m.subfields["S3"], 0.3, 0.9) == "false-alarm"
    with pytest.raises(ValueError, match="confidence"):
        verdict_from_fraction(s1, 0.3, 1.0)


def _total_variance(fmap: FieldMap, samples: list[Sample], label: int) -> float:
    cells = np.argwhere(fmap.soil == label)
    noise = np.array([s.sd_pct**2 for s in samples])
    return float(np.trace(dense_posterior(fmap, samples, noise, PARAMS, cells)[1]))


def test_greedy_viewpoints_are_the_brute_force_greedy_and_beat_a_bad_spread() -> None:
    fmap = two_beds()
    base = samples_on(fmap, 4, seed=4)
    m = build_map(fmap, base, 0.0, params=PARAMS)
    # Candidates on the path column and the top row, each seeing the soil cell beside it.
    cands = [(r, 7) for r in range(1, 10)] + [(9, c) for c in range(0, 7)]
    looks = {
        c: ((c[1] - 1 + 0.5) * CELL, (c[0] + 0.5) * CELL)
        if c[1] == 7
        else ((c[1] + 0.5) * CELL, (c[0] - 1 + 0.5) * CELL)
        for c in cands
    }
    sd = 1.2
    got = choose_viewpoints_by_variance(m.state, "S1", cands, 3, sees=looks.get, sd_pct=sd)
    # Brute force: at each step refit with every candidate's sample added, take the best.
    chosen: list = []
    for _ in range(3):
        best = min(
            (c for c in cands if c not in chosen),
            key=lambda c: _total_variance(
                fmap, base + [Sample(*looks[v], 0.0, sd, 0.0) for v in [*chosen, c]], 1
            ),
        )
        chosen.append(best)
    assert list(got) == chosen
    # Every subset of three: greedy is within 5 % of the best reduction here.
    import itertools

    before = _total_variance(fmap, base, 1)

    def reduction(vs) -> float:
        return before - _total_variance(
            fmap, base + [Sample(*looks[v], 0.0, sd, 0.0) for v in vs], 1
        )

    best3 = max(reduction(s) for s in itertools.combinations(cands, 3))
    assert reduction(got) >= 0.95 * best3
    assert reduction(got) > 1.2 * reduction(cands[:3])  # three neighbours teach less
    assert choose_viewpoints_by_variance(m.state, "S1", cands, 0) == ()
    assert len(set(choose_viewpoints_by_variance(m.state, "S1", cands[:2], 5, sees=looks.get))) == 2


def test_fit_finds_the_parameters_of_a_known_field() -> None:
    rows, cols = 40, 40
    soil = np.ones((rows, cols), np.int16)
    fmap = FieldMap(
        navigable=np.zeros((rows, cols), bool),
        cell_mm=CELL,
        field_mm=(cols * CELL, rows * CELL),
        subfields=(Subfield("S1", np.argwhere(soil == 1), (20.0, 20.0), ()),),
        soil=soil,
    )
    truth = GPParams(range_mm=400.0, sill_pct2=9.0, between_pct2=4.0)
    rng = np.random.default_rng(7)
    xy = rng.uniform(0, rows * CELL, (300, 2))
    d = cdist(xy, xy)
    r = np.sqrt(3.0) * d / truth.range_mm
    cov = truth.sill_pct2 * (1 + r) * np.exp(-r) + 0.25 * np.eye(len(xy))
    ys = 25.0 + np.linalg.cholesky(cov) @ rng.standard_normal(len(xy))
    samples = [Sample(x, y, v, 0.5, 0.0) for (x, y), v in zip(xy, ys, strict=True)]
    fit = fit_params(fmap, samples, 0.0)
    assert 0.5 * truth.range_mm <= fit.range_mm <= 2.0 * truth.range_mm
    assert 0.4 * truth.sill_pct2 <= fit.sill_pct2 <= 2.5 * truth.sill_pct2
    with pytest.raises(ValueError, match="sample"):
        fit_params(fmap, [], 0.0)
