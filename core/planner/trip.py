"""Trip order: which viewpoint of each subfield to visit, and in which order (Held-Karp, 2-opt)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import numpy as np

from core.errors import PlanError
from core.grid import Cell
from core.planner.cells import as_grid, check_cell, check_connectivity, check_free, fmt_cell
from core.planner.search import bfs, pad


def order_trip(
    navigable: np.ndarray,
    start: Cell,
    targets: Mapping[str, Sequence[Cell]],
    connectivity: int = 8,
    *,
    return_to: Cell | None = None,
) -> list[tuple[str, Cell]]:
    """An order of the subfields, and one viewpoint of each, minimising the total moves.

    `targets` maps a subfield id to its candidate viewpoints. Exact (Held-Karp over
    subsets, every candidate) for up to 8 subfields; beyond, nearest neighbour then 2-opt
    with the best viewpoint per subfield for the order. One BFS per candidate gives
    all the distances. With `return_to` the way back there counts too. Deterministic:
    ties go to the earlier subfield (mapping order) and the earlier viewpoint.
    Raises PlanError naming a subfield none of whose viewpoints can be reached.
    """
    grid = as_grid(navigable)
    check_connectivity(connectivity)
    start = check_free(grid, start, "start")
    ids = list(targets)
    if not ids:
        return []
    padded = pad(grid, connectivity)
    from_start = padded.unpad(bfs(padded, np.array([padded.flat(start)])))
    cand: list[Cell] = []
    group: list[int] = []
    for g, sid in enumerate(ids):
        found = False
        for v in targets[sid]:
            v = check_cell(grid, v, f"viewpoint of {sid}")
            if from_start[v] >= 0:
                cand.append(v)
                group.append(g)
                found = True
        if not found:
            raise PlanError(f"subfield {sid} cannot be reached from start {fmt_cell(start)}")
    unique = list(dict.fromkeys(cand))
    fields = {c: padded.unpad(bfs(padded, np.array([padded.flat(c)]))) for c in unique}
    rr = np.array([c[0] for c in cand])
    cc = np.array([c[1] for c in cand])
    dm = np.stack([fields[c][rr, cc] for c in cand]).astype(np.int64)  # dm[i, j]: i -> j
    start_d = from_start[rr, cc].astype(np.int64)
    end_d = None
    if return_to is not None:
        home = check_free(grid, return_to, "return cell")
        if from_start[home] < 0:
            raise PlanError(
                f"return cell {fmt_cell(home)} cannot be reached from {fmt_cell(start)}"
            )
        end_d = np.array([fields[c][home] for c in cand], np.int64)
    groups = np.array(group)
    if len(ids) <= 8:
        order = _held_karp(len(ids), groups, start_d, dm, end_d)
    else:
        order = _two_opt_trip(len(ids), groups, start_d, dm, end_d)
    return [(ids[group[i]], cand[i]) for i in order]


def _held_karp(
    m: int, groups: np.ndarray, start_d: np.ndarray, dm: np.ndarray, end_d: np.ndarray | None
) -> list[int]:
    """Exact: best[mask][i] = cheapest walk from start covering subfields `mask`, ending at i."""
    n = len(groups)
    inf = np.int64(1) << 50
    best = np.full((1 << m, n), inf, np.int64)
    back = np.full((1 << m, n), -1, np.int64)
    bits = np.int64(1) << groups
    first = bits
    best[first, np.arange(n)] = start_d
    members = [np.flatnonzero(groups == g) for g in range(m)]
    for mask in range(1, 1 << m):
        row = best[mask]
        if row.min() >= inf:
            continue
        for g in range(m):
            if mask >> g & 1:
                continue
            nxt = mask | (1 << g)
            js = members[g]
            # total[i, j] = best[mask, i] + dm[i, j]; argmin over i keeps the earliest.
            total = row[:, None] + dm[:, js]
            arg = total.argmin(axis=0)
            val = total[arg, np.arange(len(js))]
            better = val < best[nxt, js]
            best[nxt, js[better]] = val[better]
            back[nxt, js[better]] = arg[better]
    full = (1 << m) - 1
    final = best[full] + (end_d if end_d is not None else 0)
    i = int(np.argmin(final))
    order = [i]
    mask = full
    while True:
        j = int(back[mask, i])
        if j < 0:
            break
        mask &= ~(1 << int(groups[i]))
        order.append(j)
        i = j
    order.reverse()
    return order


def _best_viewpoints(
    seq: Sequence[int],
    members: list[np.ndarray],
    start_d: np.ndarray,
    dm: np.ndarray,
    end_d: np.ndarray | None,
) -> tuple[int, list[int]]:
    """For a fixed order of subfields, the best viewpoint of each (a layered shortest path)."""
    cost = start_d[members[seq[0]]].copy()
    backs = []
    for a, b in itertools.pairwise(seq):
        total = cost[:, None] + dm[np.ix_(members[a], members[b])]
        arg = total.argmin(axis=0)
        backs.append(arg)
        cost = total[arg, np.arange(total.shape[1])]
    if end_d is not None:
        cost = cost + end_d[members[seq[-1]]]
    k = int(np.argmin(cost))
    picks = [k]
    for arg in reversed(backs):
        k = int(arg[k])
        picks.append(k)
    picks.reverse()
    return int(cost.min()), [int(members[g][p]) for g, p in zip(seq, picks, strict=True)]


def _two_opt_trip(
    m: int, groups: np.ndarray, start_d: np.ndarray, dm: np.ndarray, end_d: np.ndarray | None
) -> list[int]:
    members = [np.flatnonzero(groups == g) for g in range(m)]
    # Nearest neighbour over candidates, one subfield at a time.
    seq: list[int] = []
    done = np.zeros(m, bool)
    here_d = start_d
    while len(seq) < m:
        masked = np.where(done[groups], np.int64(1) << 50, here_d)
        i = int(np.argmin(masked))
        seq.append(int(groups[i]))
        done[groups[i]] = True
        here_d = dm[i]
    best_cost, best_pick = _best_viewpoints(seq, members, start_d, dm, end_d)
    improved = True
    while improved:
        improved = False
        for i in range(m - 1):
            for j in range(i + 1, m):
                trial = seq[:i] + seq[i : j + 1][::-1] + seq[j + 1 :]
                cost, pick = _best_viewpoints(trial, members, start_d, dm, end_d)
                if cost < best_cost:
                    seq, best_cost, best_pick = trial, cost, pick
                    improved = True
    return best_pick
