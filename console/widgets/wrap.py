"""Word wrapping for the console's panels: numbers stay with their units.

Rich and Textual break lines at any whitespace, the no-break space included, so a panel
could show `battery 11.2` / `V` or `rotate` / `+124°`. The panels wrap their own lines
instead: text is broken at plain spaces only, never at GLUE, which is drawn as a space.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from rich.cells import cell_len
from rich.text import Text

GLUE = "\u00a0"
"""A space that never breaks a line (drawn as a plain space)."""

_UNIT = re.compile(r"(?<=\d) (?=(?:%|°|mm|V|legs?|cells?)(?!\w))")
"""The space between a number and its unit: `30.2 %`, `11.8 V`, `250 mm`, `4 legs`."""
_COMMAND = re.compile(r"(?:(?<=\brotate)|(?<=\bforward)) (?=[+-]?\d)")
"""The space between a robot command and its amount: `rotate +124°`, `forward 250 mm`."""
_WORD = re.compile(r"[^ ]+ *| +")


def glue(text: str) -> str:
    """`text` with every space joining words into one unit replaced by GLUE."""
    return text.replace(" ", GLUE)


def glue_units(text: Text) -> Text:
    """`text` (styles kept) with GLUE between each number and its unit, and each robot
    command and its amount."""
    plain = _COMMAND.sub(GLUE, _UNIT.sub(GLUE, text.plain))
    if plain == text.plain:
        return text
    return _with_plain(text, plain)


def _with_plain(text: Text, plain: str) -> Text:
    """`text` with its characters replaced one for one (same length, spans kept)."""
    return Text(plain, style=text.style, spans=list(text.spans), end="", no_wrap=True)


def unglue(text: Text) -> Text:
    """`text` with GLUE drawn as plain spaces."""
    return _with_plain(text, text.plain.replace(GLUE, " ")) if GLUE in text.plain else text


def _fit(text: str, width: int) -> int:
    """How many characters of `text` fit in `width` cells (at least one)."""
    used = 0
    for i, ch in enumerate(text):
        used += cell_len(ch)
        if used > width:
            return max(i, 1)
    return len(text)


def _breaks(plain: str, width: int, indent: int) -> list[tuple[int, int]]:
    """(start, end) of each wrapped line of one paragraph."""
    pieces: list[tuple[int, int]] = []
    start, col, room = 0, 0, width
    for m in _WORD.finditer(plain):
        ws, we = m.span()
        word = plain[ws:we].rstrip(" ")
        if col + cell_len(word) <= room:
            col += cell_len(plain[ws:we])
            continue
        if col > 0:
            # The word goes to the next line, whole.
            pieces.append((start, ws))
            start, col, room = ws, 0, width - indent
        # A word longer than a whole line is cut where the line ends.
        end = ws + len(word)
        while cell_len(plain[start:end]) > room:
            cut = start + _fit(plain[start:end], room)
            pieces.append((start, cut))
            start, room = cut, width - indent
        col = cell_len(plain[start:we])
    pieces.append((start, len(plain)))
    return pieces


def wrap(text: Text, width: int, indent: int = 0) -> list[Text]:
    """The lines of `text` at most `width` cells wide (styles kept, pure).

    Lines break at plain spaces only, never at GLUE; each continuation line starts with
    `indent` spaces. A word longer than a line is cut. GLUE comes out as plain spaces.
    """
    width = max(width, 1)
    indent = indent if indent < width // 2 else 0
    out: list[Text] = []
    for para in text.split("\n", allow_blank=True):
        for i, (a, b) in enumerate(_breaks(para.plain, width, indent)):
            line = para[a:b]
            line.rstrip()
            if i and indent:
                line = Text(" " * indent) + line
            out.append(unglue(line))
    return out


def join_lines(lines: Iterable[Text]) -> Text:
    """Lines as one Text that is never wrapped again (each already fits)."""
    out = Text("\n", no_wrap=True, overflow="crop", end="").join(lines)
    out.no_wrap = True
    out.overflow = "crop"
    return out
