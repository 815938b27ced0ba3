"""The inspection history screen: every result with its per-viewpoint values."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Static

from console.widgets.sensors import VERDICT_STYLE
from console.widgets.status import clock_text
from core.protocol import InspectionResult

Loader = Callable[[], Awaitable[list[InspectionResult] | None]]
# Widths add up to 78 with the cell padding: the table fits 80 columns without scrolling.
COLUMNS = (
    ("time", "Time", 8),
    ("mission", "#", 4),
    ("subfield", "Field", 5),
    ("verdict", "Verdict", 11),
    ("mean", "Mean", 5),
    ("range", "Min–max", 9),
    ("sensor", "Sensor", 6),
    ("viewpoints", "Viewpoints", 14),
)


def _pct(v: float | None) -> str:
    return f"{v:.1f}" if v is not None else "—"


def viewpoint_values(result: InspectionResult) -> str:
    """Each viewpoint's VWC in order, e.g. `14.0 15.2 13.9`."""
    return " ".join(_pct(v.vwc_pct) for v in result.viewpoints) or "—"


def viewpoint_detail(result: InspectionResult) -> str:
    """One line per viewpoint: cell, VWC and mean grey level."""
    if not result.viewpoints:
        return f"{result.subfield}: no viewpoint values"
    lines = [f"{result.subfield}, mission #{result.mission or '?'} — viewpoints:"]
    for i, v in enumerate(result.viewpoints, 1):
        cell = f"({v.cell[0]},{v.cell[1]})" if v.cell else "(?)"
        gray = f"  grey {v.mean_gray:.1f}" if v.mean_gray is not None else ""
        lines.append(f"  {i}. cell {cell}  VWC {_pct(v.vwc_pct)} %{gray}")
    return "\n".join(lines)


def history_row(result: InspectionResult) -> tuple[Text, ...]:
    """The table cells of one result, in COLUMNS order (pure)."""
    rng = (
        f"{_pct(result.min_vwc_pct)}–{_pct(result.max_vwc_pct)}"
        if result.min_vwc_pct is not None or result.max_vwc_pct is not None
        else "—"
    )
    return (
        Text(clock_text(result.time_s)),
        Text(f"#{result.mission}" if result.mission is not None else "—"),
        Text(result.subfield, style="bold"),
        Text(result.verdict, style=VERDICT_STYLE.get(result.verdict, "")),
        Text(_pct(result.mean_vwc_pct)),
        Text(rng),
        Text(_pct(result.sensor_vwc_pct)),
        Text(viewpoint_values(result)),
    )


class HistoryScreen(Screen[None]):
    """Newest result first; the highlighted row's viewpoints are listed below the table."""

    DEFAULT_CSS = """
    HistoryScreen #title { height: 1; background: $primary-background; text-style: bold; }
    HistoryScreen DataTable { height: 1fr; }
    HistoryScreen #detail { height: auto; max-height: 8; border-top: solid $primary; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape,h", "app.pop_screen", "Back"),
        Binding("g", "reload", "Reload"),
    ]

    def __init__(self, loader: Loader) -> None:
        super().__init__()
        self._loader = loader
        self.results: list[InspectionResult] = []
        """What the table shows, newest first."""

    def compose(self) -> ComposeResult:
        yield Static(" Inspection history — moisture in VWC %, newest first", id="title")
        table: DataTable[Text] = DataTable(cursor_type="row", id="history")
        for key, label, width in COLUMNS:
            table.add_column(label, key=key, width=width)
        yield table
        yield Static("loading…", id="detail", markup=False)
        yield Footer(compact=True)

    def on_mount(self) -> None:
        self.action_reload()

    def action_reload(self) -> None:
        self.run_worker(self._load(), exclusive=True, group="history")

    async def _load(self) -> None:
        results = await self._loader()
        detail = self.query_one("#detail", Static)
        if results is None:
            detail.update("history unavailable (not connected?)")
            return
        self.show(results)

    def show(self, results: Sequence[InspectionResult]) -> None:
        self.results = sorted(results, key=lambda r: r.time_s or 0.0, reverse=True)
        table = self.query_one("#history", DataTable)
        table.clear()
        for i, result in enumerate(self.results):
            table.add_row(*history_row(result), key=str(i))
        detail = self.query_one("#detail", Static)
        if not self.results:
            detail.update("no inspections yet")
        else:
            detail.update(viewpoint_detail(self.results[0]))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        row = event.cursor_row
        if 0 <= row < len(self.results):
            self.query_one("#detail", Static).update(viewpoint_detail(self.results[row]))
