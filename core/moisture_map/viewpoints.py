"""Viewpoints where the robot learns most: greedy, by expected reduction of the map's variance."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from core.grid import Cell
from core.moisture_map.model import MapState, label_points, posterior_cov

Sees = Callable[[Cell], "tuple[float, float] | None"]
"""A viewpoint cell -> the field point (mm) its camera samples, None if it sees no soil."""


def nearest_soil_point(state: MapState, subfield_id: str) -> Sees:
    """The stated default camera: it samples the centre of the subfield's soil cell nearest
    to the viewpoint (the robot faces the subfield, `core.planner.face_heading`)."""
    centres = state.centres_mm(state.cells_of(state.label_of(subfield_id)))

    def sees(cell: Cell) -> tuple[float, float] | None:
        if len(centres) == 0:
            return None
        here = np.array([(cell[1] + 0.5) * state.cell_mm, (cell[0] + 0.5) * state.cell_mm])
        x, y = centres[int(((centres - here) ** 2).sum(1).argmin())]
        return (float(x), float(y))

    return sees


def choose_viewpoints_by_variance(
    state: MapState,
    subfield_id: str,
    candidates: Sequence[Cell],
    k: int = 3,
    *,
    sees: Sees | None = None,
    sd_pct: float = 1.5,
    max_cells: int = 400,
) -> tuple[Cell, ...]:
    """Up to `k` distinct candidates, each in turn the one whose sample (noise `sd_pct`)
    most reduces the posterior variance summed over the subfield's cells, given the ones
    chosen before it (exact rank-one updates of the joint covariance).

    `candidates` are the reachable cells next to the subfield; `sees` maps one to the
    soil it samples (default `nearest_soil_point`). Over `max_cells` cells, the sum runs
    over an even subsample of them. Ties go to the earlier candidate.
    """
    sees = sees or nearest_soil_point(state, subfield_id)
    label = state.label_of(subfield_id)
    seen = [(tuple(map(int, c)), sees(tuple(map(int, c)))) for c in candidates]
    usable = [(c, p) for c, p in seen if p is not None]
    cells = state.cells_of(label)
    if k <= 0 or not usable or cells.size == 0:
        return ()
    pick = np.unique(np.linspace(0, len(cells) - 1, min(len(cells), max_cells)).astype(int))
    targets = state.centres_mm(cells[pick])
    points = np.array([p for _, p in usable], float)
    m = len(targets)
    labels = np.concatenate([np.full(m, label), label_points(state.labels, state.cell_mm, points)])
    cov = posterior_cov(state, np.vstack([targets, points]), labels)
    noise = sd_pct * sd_pct
    chosen: list[int] = []
    for _ in range(min(k, len(usable))):
        col = cov[:m, m:]
        gain = (col * col).sum(0) / (np.diagonal(cov)[m:] + noise)
        gain[chosen] = -np.inf
        j = int(np.argmax(gain))
        chosen.append(j)
        v = cov[:, m + j].copy()
        cov -= np.outer(v, v) / (v[m + j] + noise)
    return tuple(usable[j][0] for j in chosen)
