"""Where the path is too narrow for the robot: bottlenecks of the free-space distance map.

The navigable cells split into pieces where the path (with the tape the robot may
overhang) is narrower than the robot needs. Between two regions, the widest route
through free ground is a maximin (bottleneck) path on the distance layer
(`core.grid.Clearance`): its narrowest point is the pinch, and twice the distance there
is the width of the passage.

It is found in two steps. First the bottleneck level: the highest distance v at which
the two regions are still joined by pixels of distance >= v (OpenCV connected
components, a binary search over the distinct distances). Then the place: of the
pixels at exactly that level inside the joined component (every route between the
regions crosses one), the one on the shortest route, by BFS distances from both sides.

`narrowest_between` does this for one start region and one goal, to say why a goal
cannot be reached. `find_pinch_points` finds every place a user should widen:

- along the path's medial axis (a skeleton of the free ground inside the field), each
  stretch where the robot does not fit that joins two places where it does, when going
  round it through ground where the robot fits is much longer (or impossible): a
  narrowing on a loop leaves the map in one piece but still sends the robot the long way;
- between every two pieces of the map that meet (their nearest-piece regions of free
  ground touch), the narrowest point of the passage between them; this also finds the
  places where the path is wide enough but the cells are too coarse to follow it.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import cv2
import numpy as np

from core.grid import Cell, Clearance, Pinch

# Pieces of the map beyond this many (the largest first) are not looked at: a map in
# more pieces than that wants a better photo before its pinches mean anything.
MAX_PIECES = 16


def seed_mask(clear: Clearance, cells: Sequence[Cell] | np.ndarray, cell_mm: float) -> np.ndarray:
    """bool per fine pixel: the pixels holding the centres of `cells`."""
    mask = np.zeros(clear.mm.shape, bool)
    arr = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(arr) == 0:
        return mask
    i = np.floor((arr[:, 0] + 0.5) * cell_mm / clear.mm_per_px).astype(np.int64)
    j = np.floor((arr[:, 1] + 0.5) * cell_mm / clear.mm_per_px).astype(np.int64)
    ok = (i >= 0) & (i < mask.shape[0]) & (j >= 0) & (j < mask.shape[1])
    mask[i[ok], j[ok]] = True
    return mask & (clear.mm > 0)


def _components(free: np.ndarray) -> np.ndarray:
    _n, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    return labels


def _shared(labels: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The component labels holding a pixel of `a` and one of `b`."""
    return np.intersect1d(labels[a], labels[b])


def _joined(dist: np.ndarray, level: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _shared(_components((dist >= level) | a | b), a, b)


def narrowest_passage(
    clear: Clearance,
    sources: np.ndarray,
    targets: np.ndarray,
    within: np.ndarray | None = None,
    field_mm: tuple[float, float] | None = None,
) -> Pinch | None:
    """The narrowest point of the widest route from `sources` to `targets` (bool pixel masks).

    Only pixels in `within` are used when given. None when no free ground joins them at
    all, or when nothing between them is narrower than the regions themselves. The width
    is measured straight across the passage there (`width_across`).
    """
    dist = clear.mm if within is None else np.where(within, clear.mm, 0.0)
    at = _bottleneck_pixel(dist, sources & (dist > 0), targets & (dist > 0))
    return None if at is None else _pinch_at(clear, at, field_mm)


def _bottleneck_pixel(
    dist: np.ndarray, sources: np.ndarray, targets: np.ndarray
) -> tuple[int, int] | None:
    if not (sources.any() and targets.any()):
        return None
    seeds = sources | targets
    levels = np.unique(dist[(dist > 0) & ~seeds])
    if len(levels) == 0 or len(_joined(dist, levels[0], sources, targets)) == 0:
        return None
    lo, hi = 0, len(levels) - 1
    if len(_joined(dist, levels[hi], sources, targets)):
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if len(_joined(dist, levels[mid], sources, targets)):
            lo = mid
        else:
            hi = mid
    labels = _components((dist >= levels[lo]) | seeds)
    joined = np.isin(labels, _shared(labels, sources, targets))
    bridge = joined & (dist < levels[hi]) & ~seeds
    above = _components(joined & ~bridge)
    return _middle_of_cut(bridge, above, sources & joined)


def _middle_of_cut(
    bridge: np.ndarray, above: np.ndarray, sources: np.ndarray
) -> tuple[int, int] | None:
    """The pinch: the middle of a stretch of bottleneck pixels (`bridge`) that a route from
    `sources` must cross, between two regions wider than it (`above`, labelled).

    Where the narrowest stretch is a single cross-section (two beds closing in) that is
    one pixel; where a wall runs beside the route at exactly the bottleneck distance (a
    straight tape edge), the stretch is long and its middle is the narrowest place.
    """
    from core.planner import multi_distance_field  # the planner explains with this module

    near = _neighbour_labels(above)
    home = np.unique(above[sources])
    home = home[home > 0]
    is_home = np.isin(near, home)
    at_home = bridge & is_home.any(axis=0)
    away = bridge & ((near > 0) & ~is_home).any(axis=0)
    _n, parts, stats, _ = cv2.connectedComponentsWithStats(bridge.astype(np.uint8), connectivity=4)
    best: tuple[int, int, int] | None = None
    for k in np.intersect1d(parts[at_home], parts[away]):
        x, y, w, h = (int(v) for v in stats[k, :4])
        part = parts[y : y + h, x : x + w] == k
        d1 = multi_distance_field(part, _cells(at_home[y : y + h, x : x + w] & part), 4)
        d2 = multi_distance_field(part, _cells(away[y : y + h, x : x + w] & part), 4)
        score = np.where(part, np.minimum(d1, d2), -1)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        here = (-int(score[i, j]), int(i) + y, int(j) + x)
        if best is None or here < best:
            best = here
    return None if best is None else (best[1], best[2])


def _cells(mask: np.ndarray) -> list[Cell]:
    return [(int(r), int(c)) for r, c in np.argwhere(mask)]


def _neighbour_labels(labels: np.ndarray) -> np.ndarray:
    """(4, H, W): the label of each pixel's up, down, left and right neighbour (0 beyond)."""
    padded = np.pad(labels, 1)
    h, w = labels.shape
    return np.stack(
        [
            padded[0:h, 1 : w + 1],
            padded[2 : h + 2, 1 : w + 1],
            padded[1 : h + 1, 0:w],
            padded[1 : h + 1, 2 : w + 2],
        ]
    )


# -- the width across a passage ------------------------------------------------------------

_MARCH_STEP_PX = 0.1


def _ground(clear: Clearance, field_mm: tuple[float, float] | None, pad: int) -> np.ndarray:
    """bool: free ground on the distance layer framed by `pad` pixels: beyond the layer,
    only the tape the robot may overhang (`edge_overhang_mm` round the field) is free."""
    h, w = clear.mm.shape
    out = np.zeros((h + 2 * pad, w + 2 * pad), bool)
    if field_mm is not None and clear.edge_overhang_mm > 0:
        mpp = clear.mm_per_px
        b = min(pad, int(np.floor(clear.edge_overhang_mm / mpp + 1e-6)))
        fh, fw = round(field_mm[1] / mpp), round(field_mm[0] / mpp)
        out[pad - b : pad + fh + b, pad - b : pad + fw + b] = True
    out[pad : pad + h, pad : pad + w] = clear.mm > 0
    return out


def width_across(
    clear: Clearance, at: tuple[int, int], field_mm: tuple[float, float] | None = None
) -> float:
    """The width of free ground (mm) straight across a passage through pixel `at`.

    Along the line from the nearest obstacle through the pixel's centre, from where it
    enters that obstacle's pixel to where it enters the first one on the far side: the
    edges of the path mask on both sides, to a fraction of a pixel, where twice the
    distance from one pixel centre would lose up to a pixel to the grid.
    """
    mpp = clear.mm_per_px
    reach = int(np.ceil(2.0 * float(clear.mm[at]) / mpp)) + 4
    ground = _ground(clear, field_mm, reach)
    i, j = at[0] + reach, at[1] + reach
    window = ground[i - reach : i + reach + 1, j - reach : j + reach + 1]
    blocked = np.argwhere(~window) - reach
    if len(blocked) == 0:
        return 2.0 * float(clear.mm[at])
    nearest = blocked[np.argmin((blocked**2).sum(axis=1))].astype(np.float64)
    u = nearest / np.linalg.norm(nearest)
    t = np.arange(0.0, 2.0 * reach, _MARCH_STEP_PX)
    total = 0.0
    for sign in (1.0, -1.0):
        r = np.rint(i + sign * t * u[0]).astype(np.int64)
        c = np.rint(j + sign * t * u[1]).astype(np.int64)
        inside = (r >= 0) & (r < ground.shape[0]) & (c >= 0) & (c < ground.shape[1])
        hit = (
            ~inside
            | ~ground[np.clip(r, 0, ground.shape[0] - 1), np.clip(c, 0, ground.shape[1] - 1)]
        )
        k = int(np.argmax(hit)) if hit.any() else len(t) - 1
        total += float(t[k]) - _MARCH_STEP_PX / 2.0
    return total * mpp


def _pinch_at(clear: Clearance, at: tuple[int, int], field_mm: tuple[float, float] | None) -> Pinch:
    mpp = clear.mm_per_px
    # Across a wide saddle (cells too coarse, not a narrow path) the line from the nearest
    # obstacle may run along the passage: no wider than the disc that fits there.
    width = min(width_across(clear, at, field_mm), 2.0 * (float(clear.mm[at]) + mpp))
    return Pinch((at[1] + 0.5) * mpp, (at[0] + 0.5) * mpp, width)


def pieces(navigable: np.ndarray, connectivity: int = 8) -> list[np.ndarray]:
    """The connected pieces of the navigable grid, as (N, 2) cell arrays, largest first."""
    from core.planner import distance_field

    grid = np.asarray(navigable, bool)
    left = grid.copy()
    out = []
    while left.any():
        r, c = np.argwhere(left)[0]
        reach = distance_field(grid, (int(r), int(c)), connectivity) >= 0
        out.append(np.argwhere(reach))
        left &= ~reach
    return sorted(out, key=len, reverse=True)


def _nearest_piece(clear: Clearance, seeds: list[np.ndarray]) -> np.ndarray:
    """int per fine pixel: the piece nearest through free ground (-1: none reaches it)."""
    from core.planner import multi_distance_field

    free = clear.mm > 0
    best = np.full(free.shape, np.iinfo(np.int32).max, np.int64)
    label = np.full(free.shape, -1, np.int64)
    for k, seed in enumerate(seeds):
        d = multi_distance_field(free, [tuple(p) for p in np.argwhere(seed).tolist()], 4)
        nearer = (d >= 0) & (d < best)
        best[nearer] = d[nearer]
        label[nearer] = k
    return label


def _meeting_pairs(label: np.ndarray) -> list[tuple[int, int]]:
    pairs = set()
    for a, b in ((label[:, :-1], label[:, 1:]), (label[:-1, :], label[1:, :])):
        meet = (a >= 0) & (b >= 0) & (a != b)
        lo, hi = np.minimum(a[meet], b[meet]), np.maximum(a[meet], b[meet])
        pairs.update(zip(lo.tolist(), hi.tolist(), strict=True))
    return sorted(pairs)


def _split_pinches(
    navigable: np.ndarray,
    clear: Clearance,
    cell_mm: float,
    field_mm: tuple[float, float] | None,
    connectivity: int,
) -> list[Pinch]:
    """The narrowest point between every two pieces of the map that meet.

    Two pieces meet where the free ground nearer to one touches the free ground nearer to
    the other; the pinch between them is looked for in those two regions only, so that
    it is a passage leading directly from one to the other.
    """
    parts = pieces(navigable, connectivity)[:MAX_PIECES]
    if len(parts) < 2:
        return []
    seeds = [seed_mask(clear, p, cell_mm) for p in parts]
    label = _nearest_piece(clear, seeds)
    found = []
    for a, b in _meeting_pairs(label):
        within = (label == a) | (label == b)
        pinch = narrowest_passage(clear, seeds[a], seeds[b], within, field_mm)
        if pinch is not None:
            found.append(pinch)
    return found


def find_pinch_points(
    navigable: np.ndarray,
    clear: Clearance,
    cell_mm: float,
    field_mm: tuple[float, float] | None = None,
    connectivity: int = 8,
) -> tuple[Pinch, ...]:
    """Where the path should be widened for the robot, narrowest first (module docstring).

    `field_mm` is the field's size: the medial axis is taken inside it, and the tape the
    robot may overhang round it counts in the widths.
    """
    found = _narrow_stretches(clear, field_mm) + _split_pinches(
        navigable, clear, cell_mm, field_mm, connectivity
    )
    # One narrow place may be found by both searches, or between several pieces (a robot
    # standing in it is a piece of its own): within a robot's width, the narrowest stands.
    apart = max(cell_mm, clear.needed_mm)
    kept: list[Pinch] = []
    for p in sorted(found, key=lambda p: (p.width_mm, p.y_mm, p.x_mm)):
        if all(np.hypot(p.x_mm - q.x_mm, p.y_mm - q.y_mm) > apart for q in kept):
            kept.append(p)
    return tuple(kept)


# -- the medial axis -----------------------------------------------------------------------


def _thinning_tables() -> tuple[np.ndarray, np.ndarray]:
    """Zhang-Suen's two sub-iterations as lookup tables over the 8 neighbours' bits.

    Bit k of the code is neighbour P(k+2): N, NE, E, SE, S, SW, W, NW.
    """
    codes = np.arange(256)
    bits = (codes[:, None] >> np.arange(8)) & 1
    count = bits.sum(axis=1)
    ring = np.concatenate([bits, bits[:, :1]], axis=1)
    rises = ((ring[:, :-1] == 0) & (ring[:, 1:] == 1)).sum(axis=1)
    n, _ne, e, _se, s_, _sw, w, _nw = bits.T
    base = (count >= 2) & (count <= 6) & (rises == 1)
    first = base & (n * e * s_ == 0) & (e * s_ * w == 0)
    second = base & (n * e * w == 0) & (n * s_ * w == 0)
    return first, second


_THIN = _thinning_tables()
_NEIGHBOURS = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


def skeleton(mask: np.ndarray) -> np.ndarray:
    """bool: the medial axis of `mask` by Zhang-Suen thinning (8-connected, one pixel wide,
    with the same components and holes as `mask`)."""
    h, w = mask.shape
    img = np.pad(mask.astype(np.uint8), 1)
    core = img[1:-1, 1:-1]
    changed = True
    while changed:
        changed = False
        for table in _THIN:
            code = np.zeros((h, w), np.uint8)
            for k, (dr, dc) in enumerate(_NEIGHBOURS):
                code |= img[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] << k
            kill = (core == 1) & table[code]
            if kill.any():
                core[kill] = 0
                changed = True
    return core.astype(bool)


def _topology(mask: np.ndarray) -> tuple[int, int]:
    """(components, holes) of a mask: a narrowing splits the first or opens the second."""
    n, _ = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    padded = np.pad(~mask, 1, constant_values=True)
    m, _ = cv2.connectedComponents(padded.astype(np.uint8), connectivity=4)
    return n - 1, m - 2


def _field_free(clear: Clearance, field_mm: tuple[float, float] | None) -> np.ndarray:
    free = clear.mm > 0
    if field_mm is not None:
        fh = round(field_mm[1] / clear.mm_per_px)
        fw = round(field_mm[0] / clear.mm_per_px)
        free[fh:, :] = False
        free[:, fw:] = False
    return free


def _narrow_stretches(clear: Clearance, field_mm: tuple[float, float] | None) -> list[Pinch]:
    """Pinches on the medial axis: stretches too narrow for the robot between two places
    where it fits, that the robot cannot get round nearby through ground where it fits."""
    free = _field_free(clear, field_mm)
    wide = clear.mm >= clear.needed_mm / 2.0
    if _topology(free) == _topology(free & wide):
        return []  # the robot's ground has the shape of the free ground: nothing narrows it
    axis = skeleton(free)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (axis & ~wide).astype(np.uint8), connectivity=8
    )
    found = []
    for k in range(1, n):
        found += _stretch_pinches(clear, field_mm, axis & wide, labels, stats[k], k, wide)
    return found


def _stretch_pinches(
    clear: Clearance,
    field_mm: tuple[float, float] | None,
    wide_axis: np.ndarray,
    labels: np.ndarray,
    box: np.ndarray,
    k: int,
    wide: np.ndarray,
) -> list[Pinch]:
    """The pinch of one narrow stretch of the medial axis, when it joins two places where
    the robot fits that it cannot otherwise get between nearby."""
    x, y, bw, bh = (int(v) for v in box[:4])
    y0, x0 = max(0, y - 3), max(0, x - 3)
    y1, x1 = min(labels.shape[0], y + bh + 3), min(labels.shape[1], x + bw + 3)
    stretch = labels[y0:y1, x0:x1] == k
    grow = np.ones((3, 3), np.uint8)
    ends = cv2.dilate(stretch.astype(np.uint8), grow).astype(bool) & wide_axis[y0:y1, x0:x1]
    m, groups = cv2.connectedComponents(ends.astype(np.uint8), connectivity=8)
    corridor = cv2.dilate((stretch | ends).astype(np.uint8), grow).astype(bool)
    dist = np.where(corridor, clear.mm[y0:y1, x0:x1], 0.0)
    out = []
    for g1, g2 in itertools.combinations(range(1, min(m, 5)), 2):
        a, b = groups == g1, groups == g2
        if _round_nearby(clear, wide, (y0, x0), a, b, int(stretch.sum())):
            continue
        at = _bottleneck_pixel(dist, a & (dist > 0), b & (dist > 0))
        if at is not None:
            out.append(_pinch_at(clear, (at[0] + y0, at[1] + x0), field_mm))
    return out


def _round_nearby(
    clear: Clearance,
    wide: np.ndarray,
    origin: tuple[int, int],
    a: np.ndarray,
    b: np.ndarray,
    length_px: int,
) -> bool:
    """True when ground where the robot fits joins end `a` to end `b` of a narrow stretch
    `length_px` long within a detour's reach of it: then it is a side-channel (beside a
    stone on the path, or the field's edge where the robot may overhang the tape), not a
    pinch. The reach is three times the stretch or four robot widths more than it."""
    mpp = clear.mm_per_px
    length_mm = length_px * mpp
    reach = int(np.ceil(max(3.0 * length_mm, length_mm + 4.0 * clear.needed_mm) / 2.0 / mpp))
    ra, ca = np.nonzero(a | b)
    r0, c0 = max(0, origin[0] + ra.min() - reach), max(0, origin[1] + ca.min() - reach)
    r1 = min(wide.shape[0], origin[0] + ra.max() + reach + 1)
    c1 = min(wide.shape[1], origin[1] + ca.max() + reach + 1)
    labels = _components(wide[r0:r1, c0:c1])
    shift = (origin[0] - r0, origin[1] - c0)

    def labels_of(mask: np.ndarray) -> np.ndarray:
        rr, cc = np.nonzero(mask)
        got = labels[rr + shift[0], cc + shift[1]]
        return got[got > 0]

    return len(np.intersect1d(labels_of(a), labels_of(b))) > 0


def narrowest_between(
    navigable: np.ndarray,
    clear: Clearance,
    cell_mm: float,
    start_region: np.ndarray,
    goals: Sequence[Cell],
    connectivity: int = 8,
    field_mm: tuple[float, float] | None = None,
) -> Pinch | None:
    """The narrowest point on the widest way from the cells of `start_region` (bool grid)
    to the pieces of the map holding `goals`."""
    from core.planner import multi_distance_field

    grid = np.asarray(navigable, bool)
    free_goals = [g for g in goals if grid[g]]
    if not free_goals:
        return None
    goal_region = multi_distance_field(grid, free_goals, connectivity) >= 0
    a = seed_mask(clear, np.argwhere(start_region & ~goal_region), cell_mm)
    b = seed_mask(clear, np.argwhere(goal_region), cell_mm)
    return narrowest_passage(clear, a, b, field_mm=field_mm)


def unreachable_reason(
    pinch: Pinch | None,
    clear: Clearance,
    cell_mm: float,
    *,
    options: bool = False,
    field_mm: tuple[float, float] | None = None,
) -> str:
    """Why the way is shut, for an error message: where the path narrows, and by how much.

    With `options` the settings are named as the command line's options; with `field_mm`
    a pinch against the field's edge says how far the robot may overhang the tape.
    """
    robot, margin, cell = (
        ("--robot-mm ", "--clearance-mm ", "--cell-mm")
        if options
        else ("robot ", "clearance ", "the cell size")
    )
    unit = "" if options else " mm"
    if pinch is None:
        return "no path leads there"
    where = f"at ({pinch.x_mm:.0f}, {pinch.y_mm:.0f}) mm"
    need = clear.needed_mm
    if pinch.width_mm < need:
        return (
            f"the path narrows to {pinch.width_mm:.0f} mm {where}; the robot needs "
            f"{need:.0f} mm ({robot}{clear.robot_mm:g}{unit} + 2 x "
            f"{margin}{clear.clearance_mm:g}{unit})" + _edge_note(pinch, clear, field_mm, options)
        )
    return (
        f"the path is {pinch.width_mm:.0f} mm wide at its narrowest, {where}, enough for "
        f"the robot's {need:.0f} mm, but no chain of {cell_mm:g} mm cells fits through it "
        f"(try a smaller {cell})"
    )


def _edge_note(
    pinch: Pinch, clear: Clearance, field_mm: tuple[float, float] | None, options: bool
) -> str:
    """`; it lies against the field's edge, ...` when the tape bounds the pinch."""
    if field_mm is None:
        return ""
    w, h = field_mm
    edge = min(pinch.x_mm, w - pinch.x_mm, pinch.y_mm, h - pinch.y_mm)
    if edge > pinch.width_mm / 2.0 + clear.mm_per_px:
        return ""
    name = "--edge-overhang-mm" if options else "the edge overhang"
    return (
        f"; it lies against the field's edge, where the robot may reach "
        f"{clear.edge_overhang_mm:g} mm onto the tape ({name})"
    )
