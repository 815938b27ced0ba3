"""Reading images from files, with one clear error for anything unreadable."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError


def read_image(path: str | Path) -> np.ndarray:
    """A BGR uint8 image from a file; `InputError` naming the file when it cannot be read."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such image file")
    data = np.fromfile(str(p), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise InputError(f"{p}: not a readable image")
    return image
