"""Planner tests: BFS distances and paths against networkx and a reference BFS of the test's own."""

from __future__ import annotations

import itertools
from collections import deque

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from core import planner
from core.errors import PlanError
from core.planner import search

ORTH = [(-1, 0), (1, 0), (0, -1), (0, 1)]
DIAG = [(-1, -1), (-1, 1), (1, -1), (1, 1)]


def grid_graph(grid: np.ndarray, connectivity: int) -> nx.Graph:
    """The grid's move graph built independently: a diagonal needs both side cells free."""
    g = nx.Graph()
    free = {(int(r), int(c)) for r, c in np.argwhere(grid)}
    g.add_nodes_from(free)
    for r, c in free:
        for dr, dc in ORTH:
            if (r + dr, c + dc) in free:
                g.add_edge((r, c), (r + dr, c + dc))
        if connectivity == 8:
            for dr, dc in DIAG:
                if {(r + dr, c + dc), (r + dr, c), (r, c + dc)} <= free:
                    g.add_edge((r, c), (r + dr, c + dc))
    return g


def reference_bfs(grid: np.ndarray, start: tuple[int, int], connectivity: int) -> np.ndarray:
    """A plain queue BFS, cell by cell, for comparison."""
    rows, cols = grid.shape
    dist = np.full(grid.shape, -1, int)
    dist[start] = 0
    q = deque([start])
    steps = ORTH + (DIAG if connectivity == 8 else [])
    while q:
        r, c = q.popleft()
        for dr, dc in steps:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or not grid[nr, nc] or dist[nr, nc] >= 0:
                continue
            if dr and dc and not (grid[r + dr, c] and grid[r, c + dc]):
                continue
            dist[nr, nc] = dist[r, c] + 1
            q.append((nr, nc))
    return dist


def random_grid(rng: np.random.Generator, shape: tuple[int, int], p_free: float) -> np.ndarray:
    grid = rng.random(shape) < p_free
    grid[0, 0] = True
    return grid


def valid_step(grid: np.ndarray, a, b, connectivity: int) -> bool:
    dr, dc = b[0] - a[0], b[1] - a[1]
    if max(abs(dr), abs(dc)) != 1 or not grid[a] or not grid[b]:
        return False
    if dr and dc:
        return connectivity == 8 and bool(grid[a[0] + dr, a[1]] and grid[a[0], a[1] + dc])
    return True


def turns(path) -> int:
    dirs = [(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path)]
    return sum(1 for u, v in itertools.pairwise(dirs) if u != v)


# -- distance_field ---------------------------------------------------------------------


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("p_free", [0.55, 0.75, 0.95])
def test_distance_field_matches_networkx(connectivity: int, p_free: float) -> None:
    rng = np.random.default_rng(int(p_free * 100) + connectivity)
    grid = random_grid(rng, (37, 53), p_free)
    dist = planner.distance_field(grid, (0, 0), connectivity)
    expected = np.full(grid.shape, -1)
    for cell, d in nx.single_source_shortest_path_length(
        grid_graph(grid, connectivity), (0, 0)
    ).items():
        expected[cell] = d
    assert dist.dtype == np.int32
    assert dist.shape == grid.shape
    np.testing.assert_array_equal(dist, expected)


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("small_frontier", [0, 1 << 30])
def test_both_frontier_strategies_match_reference(
    connectivity: int, small_frontier: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The BFS steps small frontiers in one batch and large ones a direction at a time;
    # force each strategy throughout.
    monkeypatch.setattr(search, "_SMALL_FRONTIER", small_frontier)
    rng = np.random.default_rng(7)
    grid = random_grid(rng, (120, 150), 0.8)
    start = (60, 75)
    grid[start] = True
    np.testing.assert_array_equal(
        planner.distance_field(grid, start, connectivity), reference_bfs(grid, start, connectivity)
    )


def test_large_grid_matches_reference() -> None:
    rng = np.random.default_rng(8)
    grid = random_grid(rng, (300, 400), 0.85)
    grid[150, 200] = True
    np.testing.assert_array_equal(
        planner.distance_field(grid, (150, 200)), reference_bfs(grid, (150, 200), 8)
    )


@given(
    st.integers(1, 12),
    st.integers(1, 12),
    st.integers(0, 2**32 - 1),
    st.sampled_from([4, 8]),
)
def test_distance_field_property(rows: int, cols: int, seed: int, connectivity: int) -> None:
    rng = np.random.default_rng(seed)
    grid = random_grid(rng, (rows, cols), rng.uniform(0.3, 1.0))
    free = np.argwhere(grid)
    start = tuple(int(v) for v in free[rng.integers(len(free))])
    np.testing.assert_array_equal(
        planner.distance_field(grid, start, connectivity), reference_bfs(grid, start, connectivity)
    )


def test_no_corner_cutting() -> None:
    # Two free cells touching only at a corner are not neighbours with 8-connectivity.
    grid = np.array([[1, 0], [0, 1]], bool)
    assert planner.distance_field(grid, (0, 0), 8)[1, 1] == -1
    # One side cell blocked is enough to forbid the diagonal.
    grid = np.array([[1, 1], [0, 1]], bool)
    assert planner.distance_field(grid, (0, 0), 8)[1, 1] == 2
    grid = np.ones((2, 2), bool)
    assert planner.distance_field(grid, (0, 0), 8)[1, 1] == 1
    assert planner.distance_field(grid, (0, 0), 4)[1, 1] == 2


def test_open_grid_is_chebyshev_and_manhattan() -> None:
    grid = np.ones((40, 60), bool)
    rr, cc = np.indices(grid.shape)
    s = (13, 21)
    np.testing.assert_array_equal(
        planner.distance_field(grid, s, 8), np.maximum(abs(rr - s[0]), abs(cc - s[1]))
    )
    np.testing.assert_array_equal(
        planner.distance_field(grid, s, 4), abs(rr - s[0]) + abs(cc - s[1])
    )


def test_distance_field_errors() -> None:
    grid = np.ones((3, 4), bool)
    grid[1, 1] = False
    with pytest.raises(PlanError, match=r"start \(5, 0\) is off the grid \(3 rows x 4 cols\)"):
        planner.distance_field(grid, (5, 0))
    with pytest.raises(PlanError, match=r"start \(1, 1\) is not navigable"):
        planner.distance_field(grid, (1, 1))
    with pytest.raises(PlanError, match="connectivity must be 4 or 8"):
        planner.distance_field(grid, (0, 0), 6)
    with pytest.raises(PlanError, match="2-D"):
        planner.distance_field(np.ones(5, bool), (0, 0))


def test_multi_source_is_min_of_single_sources() -> None:
    rng = np.random.default_rng(3)
    grid = random_grid(rng, (30, 30), 0.8)
    grid[29, 29] = True
    both = planner.multi_distance_field(grid, [(0, 0), (29, 29)])
    a = planner.distance_field(grid, (0, 0)).astype(float)
    b = planner.distance_field(grid, (29, 29)).astype(float)
    a[a < 0] = np.inf
    b[b < 0] = np.inf
    expected = np.minimum(a, b)
    expected[np.isinf(expected)] = -1
    np.testing.assert_array_equal(both, expected)


# -- shortest_path ----------------------------------------------------------------------


@pytest.mark.parametrize("connectivity", [4, 8])
def test_shortest_path_valid_and_minimal(connectivity: int) -> None:
    rng = np.random.default_rng(11 + connectivity)
    checked = 0
    for _ in range(30):
        grid = random_grid(rng, (25, 31), 0.72)
        graph = grid_graph(grid, connectivity)
        free = [tuple(int(v) for v in x) for x in np.argwhere(grid)]
        a, b = (free[i] for i in rng.choice(len(free), 2, replace=False))
        if not nx.has_path(graph, a, b):
            with pytest.raises(PlanError, match="cannot be reached"):
                planner.shortest_path(grid, a, b, connectivity)
            continue
        path = planner.shortest_path(grid, a, b, connectivity)
        assert path[0] == a and path[-1] == b
        assert all(valid_step(grid, p, q, connectivity) for p, q in itertools.pairwise(path))
        assert len(path) - 1 == nx.shortest_path_length(graph, a, b)
        checked += 1
    assert checked >= 15


def all_shortest_paths(grid: np.ndarray, a, b, connectivity: int):
    return nx.all_shortest_paths(grid_graph(grid, connectivity), a, b)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_shortest_path_has_fewest_turns(connectivity: int) -> None:
    rng = np.random.default_rng(5 + connectivity)
    compared = 0
    for _ in range(40):
        grid = random_grid(rng, (9, 10), 0.8)
        free = [tuple(int(v) for v in x) for x in np.argwhere(grid)]
        a, b = (free[i] for i in rng.choice(len(free), 2, replace=False))
        if not nx.has_path(grid_graph(grid, connectivity), a, b):
            continue
        best = min(turns(p) for p in all_shortest_paths(grid, a, b, connectivity))
        assert turns(planner.shortest_path(grid, a, b, connectivity)) == best
        compared += 1
    assert compared >= 20


def test_tie_break_fewer_turns_constructed() -> None:
    # 4-connected from a corner of an open 5x5 square to the far corner: 8 moves whatever
    # the order; a staircase has 7 turns, an L has one.
    grid = np.ones((5, 5), bool)
    path = planner.shortest_path(grid, (0, 0), (4, 4), 4)
    assert len(path) == 9
    assert turns(path) == 1
    # Facing south, the L goes south first (no turn before the first step).
    south = planner.shortest_path(grid, (0, 0), (4, 4), 4, heading_deg=-90.0)
    assert south[1] == (1, 0) and turns(south) == 1
    east = planner.shortest_path(grid, (0, 0), (4, 4), 4, heading_deg=0.0)
    assert east[1] == (0, 1) and turns(east) == 1


def test_tie_break_with_obstacle_prefers_straight_corridor() -> None:
    # 8-connected: a knight-like offset has many shortest paths; the planner takes
    # one diagonal and one straight run (one turn), never a zig-zag.
    grid = np.ones((7, 12), bool)
    path = planner.shortest_path(grid, (0, 0), (3, 10), 8)
    assert len(path) - 1 == 10
    assert turns(path) == 1


def test_shortest_path_deterministic() -> None:
    rng = np.random.default_rng(2)
    grid = random_grid(rng, (60, 80), 0.8)
    grid[59, 79] = True
    first = planner.shortest_path(grid, (0, 0), (59, 79))
    for _ in range(3):
        assert planner.shortest_path(grid.copy(), (0, 0), (59, 79)) == first


def test_shortest_path_trivial() -> None:
    grid = np.ones((3, 3), bool)
    assert planner.shortest_path(grid, (1, 1), (1, 1)) == [(1, 1)]
    assert planner.shortest_path(grid, (1, 1), (1, 2)) == [(1, 1), (1, 2)]


def test_shortest_path_errors_say_which() -> None:
    grid = np.ones((4, 6), bool)
    grid[:, 3] = False
    grid[0, 0] = False
    cases = [
        (((-1, 2), (1, 1)), r"start \(-1, 2\) is off the grid"),
        (((1, 1), (1, 6)), r"goal \(1, 6\) is off the grid"),
        (((0, 0), (1, 1)), r"start \(0, 0\) is not navigable"),
        (((1, 1), (2, 3)), r"goal \(2, 3\) is not navigable"),
        (((1, 1), (1, 5)), r"goal \(1, 5\) cannot be reached from start \(1, 1\)"),
    ]
    for (a, b), message in cases:
        with pytest.raises(PlanError, match=message):
            planner.shortest_path(grid, a, b)


# -- line of sight and smoothing --------------------------------------------------------


def segment_touches_square(a, b, r: int, c: int) -> bool:
    """Whether the segment between cell centres meets the closed square of cell (r, c)."""
    (y0, x0), (y1, x1) = (a[0] + 0.5, a[1] + 0.5), (b[0] + 0.5, b[1] + 0.5)
    t0, t1 = 0.0, 1.0
    # Liang-Barsky clipping against [c, c+1] x [r, r+1].
    for p, q in (
        (-(x1 - x0), x0 - c),
        (x1 - x0, c + 1 - x0),
        (-(y1 - y0), y0 - r),
        (y1 - y0, r + 1 - y0),
    ):
        if p == 0:
            if q < 0:
                return False
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
    return t0 <= t1 + 1e-12


@given(st.integers(-6, 6), st.integers(-6, 6), st.integers(-6, 6), st.integers(-6, 6))
def test_line_cells_is_the_supercover(r0: int, c0: int, r1: int, c1: int) -> None:
    cells = {tuple(x) for x in planner.line_cells((r0, c0), (r1, c1)).tolist()}
    box = itertools.product(
        range(min(r0, r1) - 1, max(r0, r1) + 2), range(min(c0, c1) - 1, max(c0, c1) + 2)
    )
    expected = {(r, c) for r, c in box if segment_touches_square((r0, c0), (r1, c1), r, c)}
    assert cells == expected
    assert len(cells) == len(planner.line_cells((r0, c0), (r1, c1)))


def dense_cells(a, b, n: int = 4000) -> set[tuple[int, int]]:
    t = np.linspace(0.0, 1.0, n)
    y = a[0] + 0.5 + t * (b[0] - a[0])
    x = a[1] + 0.5 + t * (b[1] - a[1])
    return set(zip(np.floor(y).astype(int).tolist(), np.floor(x).astype(int).tolist(), strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_smooth_path_never_crosses_obstacles(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    grid = random_grid(rng, (40, 50), 0.85)
    free = [tuple(int(v) for v in x) for x in np.argwhere(grid)]
    smoothed_any = False
    for _ in range(8):
        a, b = (free[i] for i in rng.choice(len(free), 2, replace=False))
        try:
            path = planner.shortest_path(grid, a, b)
        except PlanError:
            continue
        smooth = planner.smooth_path(path, grid)
        assert smooth[0] == a and smooth[-1] == b
        # Waypoints are cells of the original path, in its order.
        idx = [path.index(p) for p in smooth]
        assert idx == sorted(idx)
        for p, q in itertools.pairwise(smooth):
            for cell in dense_cells(p, q):
                assert grid[cell], (p, q, cell)
        assert planner.path_length_cells(smooth) <= planner.path_length_cells(path) + 1e-9
        smoothed_any |= len(smooth) < len(path)
    assert smoothed_any


def test_smooth_path_open_ground_is_one_leg() -> None:
    grid = np.ones((20, 30), bool)
    path = planner.shortest_path(grid, (2, 1), (17, 26))
    assert planner.smooth_path(path, grid) == [(2, 1), (17, 26)]


def test_smooth_path_keeps_corner_around_obstacle() -> None:
    grid = np.ones((10, 10), bool)
    grid[2:10, 4] = False  # a wall with a gap at the top
    path = planner.shortest_path(grid, (9, 0), (9, 9))
    smooth = planner.smooth_path(path, grid)
    assert len(smooth) >= 3
    for p, q in itertools.pairwise(smooth):
        assert planner.line_of_sight(grid, p, q)


def test_trace_is_contiguous() -> None:
    cells = planner.trace([(0, 0), (3, 7), (9, 2)])
    assert cells[0] == (0, 0) and cells[-1] == (9, 2)
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in itertools.pairwise(cells))


# -- order_trip -------------------------------------------------------------------------


def brute_force_trip(graph: nx.Graph, start, targets: dict, return_to=None) -> int:
    dist = dict(nx.all_pairs_shortest_path_length(graph))
    best = None
    for order in itertools.permutations(targets):
        for picks in itertools.product(*(targets[s] for s in order)):
            cost = dist[start][picks[0]] + sum(dist[p][q] for p, q in itertools.pairwise(picks))
            if return_to is not None:
                cost += dist[picks[-1]][return_to]
            best = cost if best is None else min(best, cost)
    return best


def trip_cost(graph: nx.Graph, start, trip, return_to=None) -> int:
    cells = [start] + [c for _, c in trip] + ([return_to] if return_to is not None else [])
    return sum(nx.shortest_path_length(graph, p, q) for p, q in itertools.pairwise(cells))


def connected_cells(grid: np.ndarray, start, connectivity: int = 8):
    dist = planner.distance_field(grid, start, connectivity)
    return [tuple(int(v) for v in x) for x in np.argwhere(dist >= 0)]


@pytest.mark.parametrize("seed", range(8))
def test_order_trip_exact_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    grid = random_grid(rng, (18, 22), 0.8)
    grid[:2, :] = True  # keep the start connected to most of the grid
    start = (0, 0)
    cells = connected_cells(grid, start)
    n_sub = int(rng.integers(2, 6))
    picks = rng.choice(len(cells), size=n_sub * 2, replace=False)
    targets = {f"S{i + 1}": [cells[picks[2 * i]], cells[picks[2 * i + 1]]] for i in range(n_sub)}
    graph = grid_graph(grid, 8)
    trip = planner.order_trip(grid, start, targets)
    assert sorted(s for s, _ in trip) == sorted(targets)
    assert all(c in targets[s] for s, c in trip)
    assert trip_cost(graph, start, trip) == brute_force_trip(graph, start, targets)
    home = cells[int(rng.integers(len(cells)))]
    back = planner.order_trip(grid, start, targets, return_to=home)
    assert trip_cost(graph, start, back, home) == brute_force_trip(graph, start, targets, home)
    assert planner.order_trip(grid, start, targets) == trip


def test_order_trip_eight_subfields_exact() -> None:
    # A corridor: the optimal trip sweeps it end to end, whatever the mapping order.
    grid = np.ones((3, 40), bool)
    targets = {f"S{i}": [(1, 4 * i + 3)] for i in (5, 2, 7, 0, 3, 6, 1, 4)}
    trip = planner.order_trip(grid, (1, 0), targets)
    assert [s for s, _ in trip] == [f"S{i}" for i in range(8)]


def test_order_trip_heuristic_beyond_eight() -> None:
    rng = np.random.default_rng(42)
    grid = random_grid(rng, (40, 40), 0.85)
    grid[:2, :] = True
    cells = connected_cells(grid, (0, 0))
    picks = rng.choice(len(cells), size=24, replace=False)
    targets = {f"S{i + 1}": [cells[picks[2 * i]], cells[picks[2 * i + 1]]] for i in range(12)}
    graph = grid_graph(grid, 8)
    trip = planner.order_trip(grid, (0, 0), targets)
    assert sorted(s for s, _ in trip) == sorted(targets)
    # Never worse than the greedy nearest-neighbour tour it starts from.
    here, left, greedy = (0, 0), dict(targets), 0
    while left:
        d = nx.single_source_shortest_path_length(graph, here)
        sid, cell = min(((s, c) for s, cs in left.items() for c in cs), key=lambda sc: d[sc[1]])
        greedy += d[cell]
        here = cell
        del left[sid]
    assert trip_cost(graph, (0, 0), trip) <= greedy
    assert planner.order_trip(grid, (0, 0), targets) == trip


def test_order_trip_unreachable_subfield_named() -> None:
    grid = np.ones((5, 9), bool)
    grid[:, 4] = False
    with pytest.raises(PlanError, match="subfield S2 cannot be reached"):
        planner.order_trip(grid, (0, 0), {"S1": [(0, 2)], "S2": [(3, 7), (4, 8)]})
    assert planner.order_trip(grid, (0, 0), {}) == []


# -- straight corridors (the BFS skips their layers in one step) ------------------------


def switchback(rows: int, cols: int, lane: int, wall: int) -> np.ndarray:
    g = np.ones((rows, cols), bool)
    for i, r in enumerate(range(lane, rows, lane + wall)):
        g[r : r + wall, :] = False
        if i % 2 == 0:
            g[r : r + wall, cols - lane :] = True
        else:
            g[r : r + wall, :lane] = True
    return g


def diagonal_corridor(n: int, width: int) -> np.ndarray:
    r, c = np.indices((n, n))
    return abs(r - c) <= width


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize(
    "grid",
    [
        switchback(120, 300, 6, 2),
        switchback(120, 300, 1, 1),
        switchback(90, 200, 12, 4).T.copy(),
        diagonal_corridor(150, 1),
        diagonal_corridor(150, 3),
    ],
    ids=["lanes-6", "lanes-1", "columns-12", "diagonal-1", "diagonal-3"],
)
def test_corridors_match_reference(grid: np.ndarray, connectivity: int) -> None:
    for start in [(0, 0), tuple(int(v) for v in np.argwhere(grid)[len(np.argwhere(grid)) // 2])]:
        np.testing.assert_array_equal(
            planner.distance_field(grid, start, connectivity),
            reference_bfs(grid, start, connectivity),
        )


def test_lanes_are_skipped_not_stepped(monkeypatch: pytest.MonkeyPatch) -> None:
    skipped: list[int] = []
    jump = search._Corridor.jump

    def counting(self, *args):
        layers = jump(self, *args)
        skipped.append(layers)
        return layers

    monkeypatch.setattr(search._Corridor, "jump", counting)
    grid = switchback(120, 300, 6, 2)
    dist = planner.distance_field(grid, (0, 0))
    np.testing.assert_array_equal(dist, reference_bfs(grid, (0, 0), 8))
    # Most of the ~4000 layers were written by corridor skips, one per lane at least.
    assert sum(skipped) > 0.8 * dist.max()
    assert sum(1 for s in skipped if s) >= 15


def test_corridor_with_side_openings_and_a_visited_end() -> None:
    # A long lane with pockets on its sides, a loop that reaches its far end first, and
    # a start in the middle: every case where a straight front must stop translating.
    g = np.zeros((40, 400), bool)
    g[10:14, 5:395] = True  # the lane
    g[14:20, 100:103] = True  # a pocket below
    g[4:10, 250] = True  # a one-cell chimney above
    g[2:4, 5:395] = True  # a parallel lane...
    g[2:14, 5:8] = True  # ...joined at the near end
    g[2:14, 392:395] = True  # ...and the far end
    rng = np.random.default_rng(4)
    g[10:14, rng.integers(20, 380, 6)] = False  # a few posts in the lane
    for start in [(11, 6), (12, 200), (3, 390)]:
        for connectivity in (4, 8):
            np.testing.assert_array_equal(
                planner.distance_field(g, start, connectivity),
                reference_bfs(g, start, connectivity),
            )


@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 6),
    st.integers(1, 3),
    st.sampled_from([4, 8]),
    st.booleans(),
)
def test_corridor_grids_property(
    seed: int, lane: int, wall: int, connectivity: int, transpose: bool
) -> None:
    # Lanes with random posts, random side openings and random breaches in the walls:
    # straight stretches where the skip applies, and every way for one to end.
    rng = np.random.default_rng(seed)
    grid = switchback(40, 90, lane, wall)
    holes = rng.integers(0, grid.size, int(rng.integers(0, 25)))
    grid.ravel()[holes] = ~grid.ravel()[holes]
    if transpose:
        grid = grid.T.copy()
    free = np.argwhere(grid)
    if len(free) == 0:
        return
    start = tuple(int(v) for v in free[rng.integers(len(free))])
    np.testing.assert_array_equal(
        planner.distance_field(grid, start, connectivity), reference_bfs(grid, start, connectivity)
    )
