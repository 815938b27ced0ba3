"""The event log: one timestamped line per alarm, mission, inspection, link change or fault."""

from __future__ import annotations

from collections.abc import Iterable

from rich.text import Text
from textual.widgets import RichLog

from console.widgets.model import LogLine
from console.widgets.status import clock_text

LEVEL_STYLE = {"info": "", "warn": "yellow", "error": "bold red"}


def log_text(line: LogLine) -> Text:
    """`HH:MM:SS text`, coloured by level (pure)."""
    out = Text(clock_text(line.time_s) + " ", style="dim")
    out.append(line.text, style=LEVEL_STYLE.get(line.level, ""))
    return out


class EventLog(RichLog):
    """Keeps the newest lines at the bottom; older ones scroll away (bounded)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(max_lines=500, wrap=True, min_width=20, markup=False, **kwargs)  # type: ignore[arg-type]
        self.lines_shown: list[str] = []
        """Plain text of what was written, newest last (bounded like the widget)."""

    def add(self, lines: Iterable[LogLine]) -> None:
        for line in lines:
            text = log_text(line)
            self.write(text)
            self.lines_shown.append(text.plain)
        del self.lines_shown[:-500]
