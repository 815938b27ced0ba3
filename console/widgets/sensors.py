"""The sensors table: one row per subfield, with its pure row formatting and trend sparkline."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from rich.text import Text
from textual.widgets import DataTable

from console.widgets.model import HISTORY_WINDOW_S, ConsoleState, Inspection, SubfieldView

BARS = "▁▂▃▄▅▆▇█"
STATE_STYLE = {
    "ok": "green",
    "dry": "bold red",
    "stale": "yellow",
    "fault": "bold magenta",
    "unknown": "dim",
}
VERDICT_STYLE = {"confirmed": "red", "false-alarm": "green", "incomplete": "yellow"}
# (key, label, width): widths are fixed so a row update never re-measures the table.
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
    start = max(end - window_s, float(data[0, 0]))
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


def format_inspection(result: Inspection | None) -> Text:
    if result is None:
        return Text("—", style="dim")
    value = f" {result.mean_vwc_pct:.1f}%" if result.mean_vwc_pct is not None else ""
    return Text(f"{result.verdict}{value}", style=VERDICT_STYLE.get(result.verdict, ""))


def sensor_cells(view: SubfieldView, now_s: float | None) -> tuple[Text, ...]:
    """The table cells of one subfield, in COLUMNS order.

    VWC and volts show only for a current reading (ok or dry): a stale, faulty or unknown
    sensor shows `—`, never its last value; its age says how old that reading is.
    """
    style = STATE_STYLE.get(view.state, "")
    vwc = Text(f"{view.vwc_pct:5.1f}" if view.vwc_pct is not None else "    —", style=style)
    volts = Text(f"{view.sensor_v:5.2f}" if view.sensor_v is not None else "    —")
    age_s = now_s - view.reading_s if now_s is not None and view.reading_s is not None else None
    return (
        Text(view.id, style="bold"),
        vwc,
        volts,
        Text(view.state, style=style),
        Text(format_age(age_s), style="yellow" if view.state == "stale" else ""),
        Text(sparkline(view.history, now_s), style="cyan"),
        format_inspection(view.last_inspection),
    )


class SensorsTable(DataTable):
    """A row per subfield; the cursor selects the subfield that `inspect` sends the robot to."""

    DEFAULT_CSS = """
    SensorsTable { height: auto; max-height: 100%; }
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__(cursor_type="row", zebra_stripes=False, **kwargs)  # type: ignore[arg-type]
        self._keys: list[str] = []

    def on_mount(self) -> None:
        for key, label, width in COLUMNS:
            self.add_column(label, key=key, width=width)

    @property
    def selected(self) -> str | None:
        """Id of the subfield under the cursor."""
        if not self._keys or not 0 <= self.cursor_row < len(self._keys):
            return None
        return self._keys[self.cursor_row]

    def rebuild(self, state: ConsoleState) -> None:
        """All rows anew (after a snapshot), keeping the cursor on the same subfield."""
        keep = self.selected
        self.clear()
        self._keys = list(state.subfields)
        for sid, view in state.subfields.items():
            self.add_row(*sensor_cells(view, state.now_s), key=sid)
        if keep in self._keys:
            self.move_cursor(row=self._keys.index(keep), animate=False)

    def update_rows(self, state: ConsoleState, ids: Sequence[str] | set[str]) -> None:
        """Redraw the given rows in place."""
        for sid in ids:
            view = state.subfields.get(sid)
            if view is None or sid not in self._keys:
                continue
            for (key, _, _), cell in zip(COLUMNS, sensor_cells(view, state.now_s), strict=True):
                self.update_cell(sid, key, cell)

    def refresh_ages(self, state: ConsoleState) -> None:
        """Ages (and trends) move with engine time even when a sensor is silent."""
        for sid in self._keys:
            view = state.subfields.get(sid)
            if view is None:
                continue
            cells = sensor_cells(view, state.now_s)
            self.update_cell(sid, "age", cells[4])
            self.update_cell(sid, "trend", cells[5])
