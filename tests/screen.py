"""What a Textual app's terminal shows, read through the public API (the SVG screenshot)."""

from __future__ import annotations

import re
from html import unescape
from typing import Any

from rich.cells import cell_len

_TEXT = re.compile(
    r'<text [^>]*?x="([\d.]+)"[^>]*?textLength="([\d.]+)"'
    r'[^>]*?clip-path="url\(#[^)]*-line-(\d+)\)">(.*?)</text>',
    re.S,
)
"""A run of characters in Rich's SVG export: its x, its width, its row, its escaped text."""


def screen_lines(app: Any) -> list[str]:
    """The characters on the app's screen now, one string per terminal row.

    From `App.export_screenshot()`: every run of text sits at x = column x character width
    (textLength is that width times its length) on the row its clip path names; blanks are
    not written out. A wide character fills two columns and is kept once, as a terminal
    line's text has it.
    """
    width, height = app.size
    rows: list[list[str]] = [[" "] * width for _ in range(height)]
    for m in _TEXT.finditer(app.export_screenshot(simplify=True)):
        text = unescape(m[4]).replace("\xa0", " ")
        row = int(m[3])
        if not text or row >= height:
            continue
        col = round(float(m[1]) / (float(m[2]) / len(text)))
        for ch in text:
            if col >= width:
                break
            rows[row][col] = ch
            if cell_len(ch) == 2 and col + 1 < width:
                rows[row][col + 1] = ""
            col += cell_len(ch)
    return ["".join(r) for r in rows]


def screen_text(app: Any) -> str:
    """The screen as one string, rows separated by newlines."""
    return "\n".join(screen_lines(app))
