"""The map drawing as text, without an app: characters, shrinking, marks and styles."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from console.maprender import STATE_STYLES, heading_arrow, render_map
from core.grid import FieldMap, Pose, Subfield


def make_map() -> FieldMap:
    """4 x 6: row 1 and column 5 navigable, soil 1 top-left, soil 2 bottom-left."""
    nav = np.zeros((4, 6), bool)
    nav[1, :] = True
    nav[:, 5] = True
    soil = np.zeros((4, 6), np.int16)
    soil[0, 0:5] = 1
    soil[2:4, 0:4] = 2
    subs = (
        Subfield("S1", np.argwhere(soil == 1), (0.0, 2.0), ((1, 1),)),
        Subfield("S2", np.argwhere(soil == 2), (2.5, 1.5), ((1, 2),)),
    )
    return FieldMap(navigable=nav, cell_mm=50.0, field_mm=(300.0, 200.0), subfields=subs, soil=soil)


def grid_lines(text_plain: str, rows: int) -> list[str]:
    return text_plain.split("\n")[:rows]


def test_plain_characters() -> None:
    out = render_map(make_map(), legend=False).plain
    assert out.split("\n") == ["11111.", "......", "2222#.", "2222#."]


def test_path_and_robot_marks() -> None:
    fmap = make_map()
    robot = Pose(25.0, 75.0, 0.0)  # cell (1, 0)
    out = render_map(fmap, path=[(1, 1), (1, 2), (1, 3)], robot=robot, legend=False).plain
    assert out.split("\n")[1] == "R***.."
    arrows = render_map(fmap, robot=robot, arrows=True, legend=False).plain
    assert arrows.split("\n")[1] == "→....."


def test_map_robot_is_used_when_none_is_given() -> None:
    fmap = make_map()
    with_robot = FieldMap(**{**fmap.__dict__, "robot": Pose(275.0, 175.0, 90.0)})
    assert render_map(with_robot, legend=False).plain.split("\n")[3] == "2222#R"
    # Off the grid: no mark, no crash.
    off = FieldMap(**{**fmap.__dict__, "robot": Pose(900.0, 900.0, 0.0)})
    assert "R" not in render_map(off, legend=False).plain


def test_heading_arrows() -> None:
    expected = {0: "→", 45: "↗", 90: "↑", 135: "↖", 180: "←", -135: "↙", -90: "↓", -45: "↘"}
    for deg, arrow in expected.items():
        assert heading_arrow(deg) == arrow
    assert heading_arrow(80) == "↑" and heading_arrow(-170) == "←"


def test_shrinking_rule() -> None:
    # 2 x 2 blocks: '.' if any cell is navigable; else a soil label when it holds more than half.
    nav = np.zeros((4, 8), bool)
    nav[0:2, 0:2] = True  # block (0, 0) all navigable
    nav[0:2, 2:3] = True  # block (0, 1) half navigable -> '.'
    soil = np.zeros((4, 8), np.int16)
    soil[2:4, 0:2] = 1  # block (1, 0): all soil 1
    soil[2:4, 2] = 1
    soil[3, 3] = 1
    soil[2, 3] = 2  # block (1, 1): three cells of 1, one of 2
    soil[2:4, 4] = 2  # block (1, 2): half soil -> not soil
    subs = (
        Subfield("S1", np.argwhere(soil == 1), (2.5, 1.0), ()),
        Subfield("S2", np.argwhere(soil == 2), (2.5, 4.0), ()),
    )
    fmap = FieldMap(navigable=nav, cell_mm=10.0, field_mm=(80.0, 40.0), subfields=subs, soil=soil)
    out = render_map(fmap, max_size=(4, 2), legend=False, path=[(3, 7)]).plain
    assert out.split("\n") == ["..##", "11#*"]


def test_odd_sizes_shrink_to_fit() -> None:
    nav = np.ones((101, 257), bool)
    fmap = FieldMap(navigable=nav, cell_mm=10.0, field_mm=(2570.0, 1010.0))
    lines = render_map(fmap, max_size=(80, 24), legend=False).plain.split("\n")
    assert len(lines) <= 24 and max(len(x) for x in lines) <= 80
    # The partial last block holds only navigable cells, so it stays navigable.
    assert set("".join(lines)) == {"."}
    big = render_map(fmap, path=[(100, 256)], max_size=(80, 24), legend=False).plain.split("\n")
    assert big[-1][-1] == "*"


def test_styles_follow_subfield_states() -> None:
    fmap = make_map()
    text = render_map(fmap, states={"S1": "dry", "S2": "ok"}, legend=False)

    def style_at(offset: int) -> str:
        return " ".join(str(s.style) for s in text.spans if s.start <= offset < s.end)

    row = len("11111.") + 1
    assert style_at(0) == STATE_STYLES["dry"]  # soil of S1
    assert style_at(2 * row) == STATE_STYLES["ok"]  # soil of S2
    unknown = render_map(fmap, legend=False)
    assert any(str(s.style) == STATE_STYLES["unknown"] for s in unknown.spans)


def test_viewpoints_are_styled_and_driven_has_its_own_character() -> None:
    fmap = make_map()
    text = render_map(fmap, viewpoints=[(1, 4)], driven=[(1, 0)], path=[(1, 1)], legend=False)
    # The driven part of a path and the rest of it differ without colour too.
    assert text.plain.split("\n")[1] == "+*...."
    row = len("11111.") + 1

    def style_at(offset: int) -> str:
        return " ".join(str(s.style) for s in text.spans if s.start <= offset < s.end)

    assert style_at(row + 0) != style_at(row + 1)  # driven differs from path
    assert style_at(row + 4) != style_at(row + 3)  # the viewpoint stands out
    assert style_at(row + 3) == style_at(row + 5)


def test_legend_lines() -> None:
    out = render_map(make_map(), states={"S1": "stale"}).plain.split("\n")
    assert out[:4] == ["11111.", "......", "2222#.", "2222#."]
    assert "navigable" in out[4] and "path" in out[4] and "robot" in out[4]
    assert "S1 stale" in out[5] and "S2 unknown" in out[5]
    shrunk = render_map(make_map(), max_size=(3, 2)).plain
    assert "1 char = 2x2 cells of 50 mm" in shrunk


def test_empty_map_renders() -> None:
    fmap = FieldMap(navigable=np.zeros((2, 2), bool), cell_mm=50.0, field_mm=(100.0, 100.0))
    assert render_map(fmap, legend=False).plain == "##\n##"


def naive_block_char(fmap: FieldMap, r0: int, c0: int, f: int) -> str:
    """The documented shrinking rule, block by block, the slow obvious way."""
    rows, cols = fmap.shape
    cells = [(r, c) for r in range(r0, min(r0 + f, rows)) for c in range(c0, min(c0 + f, cols))]
    if any(fmap.navigable[r, c] for r, c in cells):
        return "."
    counts: dict[int, int] = {}
    for r, c in cells:
        k = int(fmap.soil[r, c])
        if k:
            counts[k] = counts.get(k, 0) + 1
    if counts:
        k, n = max(counts.items(), key=lambda kv: (kv[1], -kv[0]))
        if 2 * n > len(cells):
            return str(k)
    return "#"


@given(
    st.integers(1, 30),
    st.integers(1, 30),
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
)
def test_shrinking_matches_the_rule_cell_by_cell(rows: int, cols: int, f: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    nav = rng.random((rows, cols)) < 0.6
    soil = np.where(nav, 0, rng.integers(0, 4, (rows, cols))).astype(np.int16)
    subs = tuple(Subfield(f"S{k}", np.argwhere(soil == k), (0.0, 0.0), ()) for k in (1, 2, 3))
    fmap = FieldMap(
        navigable=nav, cell_mm=10.0, field_mm=(cols * 10.0, rows * 10.0), subfields=subs, soil=soil
    )
    max_size = (math.ceil(cols / f), math.ceil(rows / f))
    out = render_map(fmap, max_size=max_size, legend=False).plain.split("\n")
    got_f = max(math.ceil(cols / max_size[0]), math.ceil(rows / max_size[1]))
    assert len(out) == math.ceil(rows / got_f)
    for br, line in enumerate(out):
        assert len(line) == math.ceil(cols / got_f)
        for bc, ch in enumerate(line):
            assert ch == naive_block_char(fmap, br * got_f, bc * got_f, got_f), (br, bc)
