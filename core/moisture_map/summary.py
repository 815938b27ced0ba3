"""The map of a field and each subfield's summary: mean VWC, dry fraction, its uncertainty."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.checks import fraction, open_fraction, require
from core.grid import FieldMap
from core.moisture_map.model import (
    GPParams,
    MapSettings,
    MapState,
    Sample,
    condition,
    fit_params,
    posterior_cov,
    predict,
)


@dataclass(frozen=True)
class SubfieldSummary:
    """What the map says about one subfield."""

    id: str
    mean_vwc_pct: float
    """Posterior mean of the subfield's average VWC."""
    mean_sd_pct: float
    """Its standard deviation (from the joint draws)."""
    dry_fraction: float
    """Expected share of its area under the dry threshold: mean of P(VWC < threshold) per cell."""
    dry_fraction_sd: float
    """The share's standard deviation over joint posterior draws of its cells."""
    fraction_draws: np.ndarray
    """The draws of the share (sorted), for probabilities such as `p_dry_fraction_above`."""
    threshold_pct: float
    cells: int


@dataclass(frozen=True)
class MoistureMap:
    """A per-cell VWC map of the soil with its uncertainty, as of `t_s`."""

    vwc_pct: np.ndarray
    """(rows, cols) float posterior mean, NaN off the soil."""
    sd_pct: np.ndarray
    """(rows, cols) float posterior standard deviation, NaN off the soil."""
    cell_mm: float
    t_s: float
    subfields: dict[str, SubfieldSummary]
    params: GPParams
    state: MapState
    """The posterior itself: predictions elsewhere, viewpoint choice."""


def normal_cdf(z: np.ndarray) -> np.ndarray:
    """Φ(z), vectorised (Abramowitz & Stegun 7.1.26 for erf: error below 1.5e-7)."""
    x = np.abs(np.asarray(z, float)) / np.sqrt(2.0)
    t = 1.0 / (1.0 + 0.3275911 * x)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    erf = 1.0 - poly * np.exp(-x * x)
    return 0.5 * (1.0 + np.sign(z) * erf)


def build_map(
    fmap: FieldMap,
    samples: Sequence[Sample],
    t_s: float,
    settings: MapSettings | None = None,
    *,
    params: GPParams | None = None,
) -> MoistureMap:
    """Fuse the samples into the map of `fmap`'s soil at time `t_s` (params fitted if not given)."""
    settings = settings or MapSettings()
    params = params or fit_params(fmap, samples, t_s, settings)
    state = condition(fmap, samples, t_s, params, settings)
    vwc = np.full(state.labels.shape, np.nan)
    sd = np.full(state.labels.shape, np.nan)
    summaries = {}
    rng = np.random.default_rng(settings.seed)
    for label, sid in enumerate(state.ids, start=1):
        cells = state.cells_of(label)
        if cells.size == 0:
            continue
        mean, var = predict(state, label, state.centres_mm(cells))
        vwc[cells[:, 0], cells[:, 1]] = mean
        sd[cells[:, 0], cells[:, 1]] = np.sqrt(var)
        summaries[sid] = _summary(state, sid, label, cells, mean, var, settings, rng)
    return MoistureMap(vwc, sd, fmap.cell_mm, t_s, summaries, params, state)


def _summary(
    state: MapState,
    sid: str,
    label: int,
    cells: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    settings: MapSettings,
    rng: np.random.Generator,
) -> SubfieldSummary:
    thr = settings.dry_threshold_pct
    sd = np.sqrt(np.maximum(var, 1e-12))
    expected = float(normal_cdf((thr - mean) / sd).mean())
    # The share's spread needs the cells' joint covariance: drawn on an even subsample.
    pick = np.unique(
        np.linspace(0, len(cells) - 1, min(len(cells), settings.summary_cells)).astype(int)
    )
    xy = state.centres_mm(cells[pick])
    cov = posterior_cov(state, xy, np.full(len(pick), label))
    draws = mean[pick][None, :] + rng.standard_normal((settings.draws, len(pick))) @ _root(cov).T
    shares = np.sort((draws < thr).mean(1))
    return SubfieldSummary(
        id=sid,
        mean_vwc_pct=float(mean.mean()),
        mean_sd_pct=float(draws.mean(1).std()),
        dry_fraction=expected,
        dry_fraction_sd=float(shares.std()),
        fraction_draws=shares,
        threshold_pct=thr,
        cells=len(cells),
    )


def _root(cov: np.ndarray) -> np.ndarray:
    """A matrix square root of a covariance (eigen, so a nearly singular one is fine)."""
    w, v = np.linalg.eigh(cov)
    return v * np.sqrt(np.maximum(w, 0.0))


def p_dry_fraction_above(summary: SubfieldSummary, dry_fraction: float) -> float:
    """Posterior probability that more than `dry_fraction` of the subfield is dry."""
    return float((summary.fraction_draws > dry_fraction).mean())


def verdict_from_fraction(
    summary: SubfieldSummary, dry_fraction: float = 0.3, confidence: float = 0.8
) -> Literal["confirmed", "false-alarm"]:
    """`confirmed` when more than `dry_fraction` of the subfield is dry with `confidence`.

    The issue's rule: anything less sure is a false alarm. `p_dry_fraction_above` gives the
    probability for a caller that wants a third answer (send the robot again).
    """
    require("dry_fraction", dry_fraction, fraction)
    require("confidence", confidence, open_fraction)
    if p_dry_fraction_above(summary, dry_fraction) >= confidence:
        return "confirmed"
    return "false-alarm"
