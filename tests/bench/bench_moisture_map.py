"""Moisture-map benchmark: a map update for a 200 x 200-cell field from 500 samples.

Four beds (quadrants of a 10 x 10 m field at 50 mm cells, a path cross between them), 500
samples at random soil points. "update" is `condition` + `predict` of every soil cell's
mean and variance with the parameters given (what each new sample costs); "map" adds the
per-subfield summaries (`build_map` with the parameters given); "fit" is the parameter
fit alone (196 parameter sets; run when the samples have changed a lot). The reference
is the same system written plainly with numpy: one dense 500 x 500 covariance (the field
mean as a constant of large variance), `np.linalg.solve` for the weights and `inv` for the
variances, the 40,000 x 500 cross-covariance at once. Medians of interleaved repeats.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from core.grid import FieldMap, Subfield
from core.moisture_map import (
    GPParams,
    MapSettings,
    Sample,
    build_map,
    condition,
    fit_params,
    predict,
)

N = 200
CELL = 50.0
SAMPLES = 500
REPEATS = 7
TARGET_MS = 50.0
PARAMS = GPParams(range_mm=800.0, sill_pct2=9.0, between_pct2=16.0)


def field() -> FieldMap:
    soil = np.zeros((N, N), np.int16)
    soil[:98, :98], soil[:98, 102:], soil[102:, :98], soil[102:, 102:] = 1, 2, 3, 4
    subs = tuple(
        Subfield(f"S{k}", np.argwhere(soil == k), tuple(np.argwhere(soil == k).mean(0)), ())
        for k in range(1, 5)
    )
    return FieldMap(soil == 0, CELL, (N * CELL, N * CELL), subs, soil)


def samples(fmap: FieldMap) -> list[Sample]:
    rng = np.random.default_rng(1)
    cells = np.argwhere(fmap.soil > 0)
    pick = cells[rng.choice(len(cells), SAMPLES, replace=False)]
    return [
        Sample((c + 0.5) * CELL, (r + 0.5) * CELL, 20 + 3 * np.sin(c / 20) + rng.normal(), 1.0, 0.0)
        for r, c in pick
    ]


def update(fmap: FieldMap, ss: list[Sample]) -> np.ndarray:
    state = condition(fmap, ss, 0.0, PARAMS)
    out = np.full((N, N, 2), np.nan)
    for label in range(1, 5):
        cells = state.cells_of(label)
        mean, var = predict(state, label, state.centres_mm(cells))
        out[cells[:, 0], cells[:, 1], 0] = mean
        out[cells[:, 0], cells[:, 1], 1] = var
    return out


def reference(fmap: FieldMap, ss: list[Sample]) -> np.ndarray:
    """The same posterior, dense and plain."""
    xs = np.array([(s.x_mm, s.y_mm) for s in ss])
    ys = np.array([s.vwc_pct for s in ss])
    ls = fmap.soil[(xs[:, 1] // CELL).astype(int), (xs[:, 0] // CELL).astype(int)]
    cells = np.argwhere(fmap.soil > 0)
    xp = np.stack([(cells[:, 1] + 0.5) * CELL, (cells[:, 0] + 0.5) * CELL], 1)
    lp = fmap.soil[cells[:, 0], cells[:, 1]]
    flat = 1e6

    def cov(a: np.ndarray, la: np.ndarray, b: np.ndarray, lb: np.ndarray) -> np.ndarray:
        d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
        d = np.sqrt(np.maximum(d2, 0.0))
        r = np.sqrt(3.0) * d / PARAMS.range_mm
        within = PARAMS.sill_pct2 * (1 + r) * np.exp(-r) + PARAMS.between_pct2
        return flat + np.where(la[:, None] == lb[None, :], within, 0.0)

    k = cov(xs, ls, xs, ls) + np.eye(len(xs)) * np.array([s.sd_pct**2 for s in ss])
    cross = cov(xp, lp, xs, ls)
    alpha = np.linalg.solve(k, ys)
    k_inv = np.linalg.inv(k)
    out = np.full((N, N, 2), np.nan)
    out[cells[:, 0], cells[:, 1], 0] = cross @ alpha
    prior = flat + PARAMS.sill_pct2 + PARAMS.between_pct2
    out[cells[:, 0], cells[:, 1], 1] = prior - np.einsum("ij,ij->i", cross @ k_inv, cross)
    return out


def median_ms(fns: dict[str, Callable[[], object]]) -> dict[str, float]:
    times: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(REPEATS):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(ts) for name, ts in times.items()}


def test_moisture_map_update_speed() -> None:
    fmap = field()
    ss = samples(fmap)
    settings = MapSettings()
    ms = median_ms(
        {
            "update": lambda: update(fmap, ss),
            "map": lambda: build_map(fmap, ss, 0.0, settings, params=PARAMS),
            "fit": lambda: fit_params(fmap, ss, 0.0, settings),
            "reference": lambda: reference(fmap, ss),
        }
    )
    ours, ref = update(fmap, ss), reference(fmap, ss)
    soil = fmap.soil > 0
    d_mean = float(np.abs(ours[soil, 0] - ref[soil, 0]).max())
    d_sd = float(np.abs(np.sqrt(ours[soil, 1]) - np.sqrt(np.maximum(ref[soil, 1], 0))).max())
    print(
        f"\nmoisture map {N}x{N} cells ({int(soil.sum())} soil), {SAMPLES} samples:"
        f" update {ms['update']:.1f} ms (target < {TARGET_MS:g} ms)"
        f" | plain dense numpy solve {ms['reference']:.1f} ms"
        f" | with subfield summaries {ms['map']:.1f} ms | parameter fit {ms['fit']:.1f} ms"
        f" | max |difference| mean {d_mean:.1e} %, sd {d_sd:.1e} %"
        f" | load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    # The same answer (the reference's "flat" mean is a variance of 1e6: its variances lose
    # ~1e-2 % to cancellation in float64) ...
    assert d_mean < 1e-2 and d_sd < 5e-2
    # ... and several times faster than the plain solve. The 50 ms target is printed, not
    # asserted: under the shared machine's load every figure here grows ten-fold alike
    # (docs/moisture-map.md gives both), so the ratio is what a run can check.
    assert ms["update"] < 0.5 * ms["reference"]
