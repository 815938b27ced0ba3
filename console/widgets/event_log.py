"""The event log: one timestamped line per alarm, mission, inspection, link change or fault."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

from rich.segment import Segment
from rich.text import Text
from textual.events import Resize
from textual.geometry import Size
from textual.scroll_view import ScrollView
from textual.strip import Strip

from console.state import LOG_LINES, LogLine
from console.widgets.status import clock_text
from console.widgets.wrap import glue_units, wrap

LEVEL_STYLE = {"info": "", "warn": "yellow", "error": "bold red"}
INDENT = 9
"""Continuation lines start under the text, past `HH:MM:SS `."""


def log_text(line: LogLine) -> Text:
    """`HH:MM:SS text`, coloured by level (pure)."""
    out = Text(clock_text(line.time_s) + " ", style="dim")
    out.append(line.text, style=LEVEL_STYLE.get(line.level, ""))
    return out


def log_rows(line: LogLine, width: int) -> list[Text]:
    """The rows one log line takes at `width` (pure): wrapped between words, a number
    never apart from its unit, continuation rows indented under the text."""
    return wrap(glue_units(log_text(line)), width, INDENT)


class EventLog(ScrollView, can_focus=False):
    """The newest lines at the bottom, followed as they come; older ones scroll away (bounded).

    Lines are kept as text and wrapped to the panel's width whenever it changes, so the
    log reads the same after any resize as it would have at that width from the start.
    """

    DEFAULT_CSS = """
    EventLog {
        overflow-x: hidden; overflow-y: auto;
        scrollbar-size-vertical: 1; scrollbar-gutter: stable;
    }
    """

    def __init__(self, max_lines: int = LOG_LINES, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._max = max_lines
        self._lines: deque[LogLine] = deque(maxlen=max_lines)
        self._counts: deque[int] = deque()
        """How many rows each of `_lines` takes at `_width`."""
        self._rows: list[Strip] = []
        self._width = 0
        self.lines_shown: list[str] = []
        """Plain text of what was written, newest last (bounded like the widget)."""

    def on_mount(self) -> None:
        # Stay scrolled to the newest line (until the operator scrolls up with the mouse).
        self.anchor()

    def add(self, lines: Iterable[LogLine]) -> None:
        for line in lines:
            if len(self._lines) == self._max and self._counts:
                del self._rows[: self._counts.popleft()]
            self._lines.append(line)
            self.lines_shown.append(log_text(line).plain)
            if self._width:
                rows = self._strips(line)
                self._counts.append(len(rows))
                self._rows.extend(rows)
        del self.lines_shown[: -self._max]
        self._resized()

    def _strips(self, line: LogLine) -> list[Strip]:
        console = self.app.console
        return [
            Strip(list(Segment.filter_control(row.render(console, end=""))), row.cell_len)
            for row in log_rows(line, self._width)
        ]

    def _rewrap(self) -> None:
        self._rows, self._counts = [], deque()
        for line in self._lines:
            rows = self._strips(line)
            self._counts.append(len(rows))
            self._rows.extend(rows)

    def _resized(self) -> None:
        self.virtual_size = Size(self._width, len(self._rows))
        if self.is_anchored:
            self.scroll_end(animate=False, immediate=True, x_axis=False)
        self.refresh()

    def on_resize(self, event: Resize) -> None:
        width = self.scrollable_content_region.width
        if width != self._width:
            self._width = width
            self._rewrap()
        self._resized()

    def render_line(self, y: int) -> Strip:
        index = y + self.scroll_offset.y
        width = self.scrollable_content_region.width
        style = self.rich_style
        if not 0 <= index < len(self._rows):
            return Strip.blank(width, style)
        return self._rows[index].extend_cell_length(width).crop(0, width).apply_style(style)
