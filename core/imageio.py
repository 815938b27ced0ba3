"""Reading images from files, with one clear error for anything unreadable.

The image libraries inside OpenCV report problems on their own: libjpeg prints
`Corrupt JPEG data: ...` and libpng `libpng error: ...` straight to file descriptor 2,
and OpenCV logs `[ERROR:0@...]` lines there, none of which Python can catch. `read_image`
decodes with descriptor 2 pointed at a temporary file, so what the decoder says becomes
part of the one error it raises instead of a stray line before it; whatever else reached
the descriptor in that window (another thread's log line) is written back to it.
"""

from __future__ import annotations

import _thread  # a lock only: core starts no thread (`threading` is kept out of core)
import contextlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.files import read_user_file

_DECODER_LINE = re.compile(
    r"(Corrupt JPEG data|Premature end of JPEG|Invalid JPEG|Not a JPEG|Bogus |Unsupported "
    r"|Improper |Inconsistent |Huffman |Quantization |Warning: |Application transferred"
    r"|libpng |\[ ?(?:WARN|ERROR|INFO|FATAL)[: ])"
)
"""The start of a line written by libjpeg, libpng or OpenCV's log while decoding."""

_stderr_lock = _thread.allocate_lock()
"""One redirection of descriptor 2 at a time: two nested ones could leave it pointed astray."""


class _Captured:
    text = ""


@contextlib.contextmanager
def _decoder_messages() -> Iterator[_Captured]:
    """Point descriptor 2 at a temporary file for the block; `.text` is what the decoder wrote."""
    captured = _Captured()
    with _stderr_lock:
        try:
            saved = os.dup(2)
        except OSError:  # no descriptor 2 at all: nothing can be printed anyway
            yield captured
            return
        try:
            with tempfile.TemporaryFile() as sink:
                os.dup2(sink.fileno(), 2)
                try:
                    yield captured
                finally:
                    os.dup2(saved, 2)
                sink.seek(0)
                text = sink.read().decode("utf-8", errors="replace")
        finally:
            os.close(saved)
    ours: list[str] = []
    theirs: list[str] = []
    for line in text.splitlines(keepends=True):
        (ours if _DECODER_LINE.match(line.strip()) else theirs).append(line)
    captured.text = "; ".join(line.strip() for line in ours)
    if theirs:
        with contextlib.suppress(OSError):
            os.write(2, "".join(theirs).encode("utf-8", errors="replace"))


def decode_image(data: bytes, name: str) -> np.ndarray:
    """A BGR uint8 image from an image file's bytes; `InputError` naming `name` when they
    are not an image or the decoder found them corrupt (a part of the picture made up)."""
    array = np.frombuffer(data, dtype=np.uint8)
    with _decoder_messages() as said:
        image = cv2.imdecode(array, cv2.IMREAD_COLOR) if array.size else None
    if image is None:
        detail = f" ({said.text})" if said.text else ""
        raise InputError(f"{name}: not a readable image{detail}")
    if said.text:
        raise InputError(f"{name}: corrupt image data ({said.text})")
    return image


def read_image(path: str | Path) -> np.ndarray:
    """A BGR uint8 image from a file; `InputError` naming the file when it cannot be read."""
    p = Path(path)
    return decode_image(read_user_file(p, "image file"), str(p))
