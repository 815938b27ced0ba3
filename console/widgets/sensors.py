"""The sensors table: one row per subfield, with its pure row formatting and trend sparkline."""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from typing import ClassVar

import numpy as np
from rich.cells import set_cell_size
from rich.segment import Segment
from rich.style import Style
from textual.binding import Binding, BindingType
from textual.geometry import Region, Size
from textual.scroll_view import ScrollView
from textual.strip import Strip

from console.widgets.model import (
    HISTORY_STEP_S,
    HISTORY_WINDOW_S,
    ConsoleState,
    Inspection,
    SubfieldView,
)

BARS = "▁▂▃▄▅▆▇█"
STATE_STYLE = {
    "ok": "green",
    "dry": "bold red",
    "stale": "yellow",
    "fault": "bold magenta",
    "unknown": "dim",
}
VERDICT_STYLE = {"confirmed": "red", "false-alarm": "green", "incomplete": "yellow"}
# (key, label, width): fixed widths, so a row is drawn without measuring the others.
COLUMNS = (
    ("id", "Subfield", 8),
    ("vwc", "VWC %", 5),
    ("volts", "Volts", 5),
    ("state", "State", 7),
    ("age", "Age", 5),
    ("trend", "Trend", 10),
    ("insp", "Inspection", 18),
)
TREND_WIDTH = 10


def format_age(age_s: float | None) -> str:
    """A compact age: `4s`, `12m`, `3h`, `2d`; `—` when unknown."""
    if age_s is None:
        return "—"
    age_s = max(age_s, 0.0)
    if age_s < 60:
        return f"{age_s:.0f}s"
    if age_s < 3600:
        return f"{age_s // 60:.0f}m"
    if age_s < 86400:
        return f"{age_s // 3600:.0f}h"
    return f"{age_s // 86400:.0f}d"


def sparkline(
    points: Iterable[tuple[float, float]],
    now_s: float | None,
    width: int = TREND_WIDTH,
    window_s: float = HISTORY_WINDOW_S,
    min_span: float = 5.0,
    min_bucket_s: float = HISTORY_STEP_S,
) -> str:
    """The trend of (time, value) points over the last `window_s` as `width` bar characters.

    Time is split into equal buckets (so gaps show as gaps, blank); each bucket shows the
    mean of its points, scaled between the lowest and highest mean (at least `min_span`
    apart, so sensor noise does not look like a cliff).
    """
    data = np.asarray(list(points), dtype=float).reshape(-1, 2)
    if data.size == 0 or width <= 0:
        return " " * max(width, 0)
    end = now_s if now_s is not None else float(data[-1, 0])
    # A short history fills the right-hand end, one bucket per `min_bucket_s` at least, so
    # readings a minute apart never look like gaps.
    start = end - min(window_s, max(end - float(data[0, 0]), width * min_bucket_s))
    data = data[data[:, 0] >= start]
    if data.size == 0:
        return " " * width
    span_t = max(end - start, 1e-9)
    idx = np.clip(((data[:, 0] - start) / span_t * width).astype(int), 0, width - 1)
    counts = np.bincount(idx, minlength=width)
    sums = np.bincount(idx, weights=data[:, 1], minlength=width)
    have = counts > 0
    means = np.divide(sums, counts, out=np.zeros(width), where=have)
    lo, hi = float(means[have].min()), float(means[have].max())
    if hi - lo < min_span:
        mid = (hi + lo) / 2
        lo, hi = mid - min_span / 2, mid + min_span / 2
    level = np.clip(((means - lo) / (hi - lo) * (len(BARS) - 1)).round().astype(int), 0, 7)
    return "".join(BARS[v] if h else " " for v, h in zip(level, have, strict=True))


Cell = tuple[str, str]
"""(text, style) of one table cell."""


def format_inspection(result: Inspection | None) -> Cell:
    if result is None:
        return ("—", "dim")
    value = f" {result.mean_vwc_pct:.1f}%" if result.mean_vwc_pct is not None else ""
    return (f"{result.verdict}{value}", VERDICT_STYLE.get(result.verdict, ""))


def trend_key(view: SubfieldView, now_s: float | None) -> tuple[object, ...]:
    """Changes when the trend of `view` may look different: a new point, or time moved a bucket."""
    first = view.history[0][0] if view.history else None
    bucket = int(now_s // (HISTORY_WINDOW_S / TREND_WIDTH)) if now_s is not None else None
    return (len(view.history), first, bucket)


def sensor_cells(
    view: SubfieldView, now_s: float | None, trend: str | None = None
) -> tuple[Cell, ...]:
    """The table cells of one subfield, in COLUMNS order, as (text, style).

    VWC and volts show only for a current reading (ok or dry): a stale, faulty or unknown
    sensor shows `—`, never its last value; its age says how old that reading is.
    `trend` is the row's sparkline when the caller has it already.
    """
    style = STATE_STYLE.get(view.state, "")
    age_s = now_s - view.reading_s if now_s is not None and view.reading_s is not None else None
    return (
        (view.id, "bold"),
        (f"{view.vwc_pct:5.1f}" if view.vwc_pct is not None else "    —", style),
        (f"{view.sensor_v:5.2f}" if view.sensor_v is not None else "    —", ""),
        (view.state, style),
        (format_age(age_s), "yellow" if view.state == "stale" else ""),
        (sparkline(view.history, now_s) if trend is None else trend, "cyan"),
        format_inspection(view.last_inspection),
    )


def header_line() -> str:
    """The column titles, aligned with the rows."""
    return "".join(f" {set_cell_size(label, width)} " for _, label, width in COLUMNS)


def row_line(cells: tuple[Cell, ...]) -> str:
    """The plain text of one row, aligned with `header_line` (pure)."""
    return "".join(
        f" {set_cell_size(text, width)} "
        for (text, _), (_, _, width) in zip(cells, COLUMNS, strict=True)
    )


@lru_cache(maxsize=64)
def _style(spec: str) -> Style:
    return Style.parse(spec) if spec else Style()


class SensorsTable(ScrollView, can_focus=True):
    """A row per subfield; the cursor selects the subfield that `inspect` sends the robot to.

    Drawn with the line API: only visible rows are rendered, each row's strip is cached
    until that subfield changes, so hundreds of subfields reporting fast cost little.
    """

    DEFAULT_CSS = """
    SensorsTable { height: auto; overflow-x: hidden; }
    SensorsTable > .sensors-table--cursor {
        background: $block-cursor-blurred-background; text-style: bold;
    }
    SensorsTable:focus > .sensors-table--cursor {
        background: $block-cursor-background; color: $block-cursor-foreground;
    }
    """
    COMPONENT_CLASSES: ClassVar[set[str]] = {"sensors-table--cursor"}
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("up,k", "cursor(-1)", "Up", show=False),
        Binding("down,j", "cursor(1)", "Down", show=False),
        Binding("pageup", "page(-1)", "Page up", show=False),
        Binding("pagedown", "page(1)", "Page down", show=False),
        Binding("home", "cursor_to(0)", "First", show=False),
        Binding("end", "cursor_to(-1)", "Last", show=False),
    ]

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._keys: list[str] = []
        self._cells: dict[str, tuple[Cell, ...]] = {}
        self._strips: dict[str, Strip] = {}
        self._trends: dict[str, tuple[tuple[object, ...], str]] = {}
        self.cursor_row = 0
        """Index of the highlighted row."""

    @property
    def selected(self) -> str | None:
        """Id of the subfield under the cursor."""
        if not 0 <= self.cursor_row < len(self._keys):
            return None
        return self._keys[self.cursor_row]

    @property
    def row_count(self) -> int:
        return len(self._keys)

    def row_text(self, sid: str) -> str:
        """The plain text of a subfield's row, as drawn."""
        return row_line(self._cells[sid])

    # -- data ------------------------------------------------------------------------------

    def rebuild(self, state: ConsoleState) -> None:
        """All rows anew (after a snapshot), keeping the cursor on the same subfield."""
        keep = self.selected
        self._keys = list(state.subfields)
        self._trends.clear()
        self._cells = {sid: self._row(v, state.display_now) for sid, v in state.subfields.items()}
        self._strips.clear()
        self.virtual_size = Size(self._line_width(), len(self._keys))
        self.cursor_row = self._keys.index(keep) if keep in self._keys else 0
        self.refresh(layout=True)

    def update_rows(self, state: ConsoleState, ids: Iterable[str]) -> None:
        """Redraw the given rows (only those on screen cost anything to draw)."""
        for sid in ids:
            view = state.subfields.get(sid)
            if view is None or sid not in self._cells:
                continue
            self._cells[sid] = self._row(view, state.display_now)
            self._strips.pop(sid, None)
        self.refresh()

    def _row(self, view: SubfieldView, now_s: float | None) -> tuple[Cell, ...]:
        # The sparkline is the costly cell: redrawn only when it can look different.
        key = trend_key(view, now_s)
        cached = self._trends.get(view.id)
        if cached is None or cached[0] != key:
            cached = self._trends[view.id] = (key, sparkline(view.history, now_s))
        return sensor_cells(view, now_s, cached[1])

    def refresh_ages(self, state: ConsoleState) -> None:
        """Ages (and trends) move with engine time even when a sensor is silent."""
        self.update_rows(state, self._keys)

    # -- drawing ---------------------------------------------------------------------------

    @staticmethod
    def _line_width() -> int:
        return sum(width + 2 for _, _, width in COLUMNS)

    def render_line(self, y: int) -> Strip:
        index = y + self.scroll_offset.y
        width = self.size.width
        base = self.rich_style
        if not 0 <= index < len(self._keys):
            return Strip.blank(width, base)
        sid = self._keys[index]
        cursor = index == self.cursor_row
        strip = None if cursor else self._strips.get(sid)
        if strip is None:
            if cursor:
                base = base + self.get_component_rich_style("sensors-table--cursor")
            segments = [
                Segment(f" {set_cell_size(text, w)} ", base + _style(spec))
                for (text, spec), (_, _, w) in zip(self._cells[sid], COLUMNS, strict=True)
            ]
            strip = Strip(segments, self._line_width())
            strip = strip.extend_cell_length(width, base).crop(0, width)
            if not cursor:
                self._strips[sid] = strip
        return strip

    def on_resize(self) -> None:
        self._strips.clear()

    # -- cursor ----------------------------------------------------------------------------

    def _move_to(self, row: int) -> None:
        if not self._keys:
            return
        row = max(0, min(row, len(self._keys) - 1))
        self.cursor_row = row
        self.scroll_to_region(Region(0, row, 1, 1), animate=False, force=True)
        self.refresh()

    def action_cursor(self, delta: int) -> None:
        self._move_to(self.cursor_row + delta)

    def action_page(self, direction: int) -> None:
        self._move_to(self.cursor_row + direction * max(self.size.height - 1, 1))

    def action_cursor_to(self, row: int) -> None:
        self._move_to(row if row >= 0 else len(self._keys) - 1)
