"""core.imageio: image files read with one error for anything unreadable, decoders kept quiet."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from core import imageio
from core.errors import InputError
from core.imageio import decode_image, read_image


def jpeg() -> bytes:
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), (9, 9), 3)
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return data.tobytes()


def test_a_good_image_reads_and_says_nothing(tmp_path: Path, capfd) -> None:
    path = tmp_path / "ok.jpg"
    path.write_bytes(jpeg())
    image = read_image(path)
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert capfd.readouterr().err == ""


def test_the_decoders_own_lines_become_our_error(capfd) -> None:
    data = jpeg()
    k = len(data) // 2
    with pytest.raises(InputError) as info:
        decode_image(data[:k] + b"\xff\xd9" + data[k + 2 :], "cut.jpg")
    assert str(info.value).startswith("cut.jpg: corrupt image data (Corrupt JPEG data")
    assert capfd.readouterr().err == ""  # nothing reached descriptor 2 itself
    os.write(2, b"after\n")  # and descriptor 2 is the real one again
    assert capfd.readouterr().err == "after\n"


def test_another_threads_line_in_the_window_is_passed_on(monkeypatch, capfd) -> None:
    real = cv2.imdecode

    def noisy(buf: np.ndarray, flags: int) -> np.ndarray:
        # What a service's log and libjpeg write to fd 2 while this decodes.
        os.write(2, b"2026-12-14 10:00:00 fieldwatch.engine INFO reading S1\n")
        os.write(2, b"Corrupt JPEG data: 3 extraneous bytes before marker 0xd9\n")
        return real(buf, flags)

    monkeypatch.setattr(imageio.cv2, "imdecode", noisy)
    with pytest.raises(InputError, match="3 extraneous bytes"):
        decode_image(jpeg(), "x.jpg")
    assert capfd.readouterr().err == "2026-12-14 10:00:00 fieldwatch.engine INFO reading S1\n"


def test_files_that_are_not_images(tmp_path: Path) -> None:
    (tmp_path / "dir.jpg").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        read_image(tmp_path / "dir.jpg")
    with pytest.raises(InputError, match="no such image file"):
        read_image(tmp_path / "none.jpg")
    os.mkfifo(tmp_path / "pipe.jpg")
    with pytest.raises(InputError, match="not a regular file"):
        read_image(tmp_path / "pipe.jpg")  # never blocks on the pipe
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match="not a readable image"):
        read_image(tmp_path / "empty.png")


def test_a_permission_error_at_the_read_is_one_input_error(tmp_path: Path, monkeypatch) -> None:
    # The real case (another user's 0600 file) is in tests/console/test_cli.py; this is the
    # seam, for any machine.
    path = tmp_path / "f.jpg"
    path.write_bytes(jpeg())

    def refuse(self: Path) -> bytes:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", refuse)
    expected = r"f\.jpg: cannot read the image file \(permission denied\)"
    with pytest.raises(InputError, match=expected):
        read_image(path)
