"""The status line: what the console is connected to, the engine's clock, or that it is lost."""

from __future__ import annotations

from datetime import UTC, datetime

from rich.text import Text
from textual.widgets import Static


def clock_text(now_s: float | None) -> str:
    """Engine time as `HH:MM:SS` UTC, `--:--:--` before the first message."""
    if now_s is None:
        return "--:--:--"
    return datetime.fromtimestamp(now_s, UTC).strftime("%H:%M:%S")


def status_text(connected: bool, target: str, now_s: float | None, attempt: int = 0) -> Text:
    """The line's text: `fieldwatch · engine HH:MM:SS UTC · <target>`, or the loss banner."""
    # One line, cropped at the end: what matters most comes first.
    if not connected:
        tries = f" (attempt {attempt})" if attempt > 1 else ""
        text = f" service unavailable — reconnecting{tries} · {target}"
        return Text(text, style="bold", no_wrap=True, overflow="ellipsis")
    text = f" fieldwatch · engine {clock_text(now_s)} UTC · {target}"
    return Text(text, no_wrap=True, overflow="ellipsis")


class StatusLine(Static):
    """One line at the top; turns red with the loss banner while disconnected."""

    DEFAULT_CSS = """
    StatusLine {
        height: 1; background: $primary-background; color: $text;
        text-wrap: nowrap; text-overflow: ellipsis;
    }
    StatusLine.lost { background: red; color: white; text-style: bold; }
    """

    def show(self, connected: bool, target: str, now_s: float | None, attempt: int = 0) -> None:
        self.set_class(not connected, "lost")
        self.update(status_text(connected, target, now_s, attempt))
