"""Cameras: OpenCV capture devices and streams, image files and folders, all with frame timeouts."""

from __future__ import annotations

import asyncio
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from core.errors import DeviceError, InputError
from core.imageio import read_image

IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm"}
)
"""File name endings treated as still images (anything else that exists is opened as video)."""

_URL_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "rtmp://", "udp://", "tcp://")


def _as_bgr(frame: Any, what: str) -> np.ndarray:
    """A frame as a contiguous BGR uint8 image, or DeviceError naming the source."""
    if not isinstance(frame, np.ndarray) or frame.size == 0:
        raise DeviceError(f"{what}: gave no image")
    if frame.dtype != np.uint8:
        raise DeviceError(f"{what}: gave a {frame.dtype} image, expected uint8")
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.ndim == 3 and frame.shape[2] == 3:
        return np.ascontiguousarray(frame)
    raise DeviceError(f"{what}: gave an image of shape {frame.shape}, expected BGR")


class FrameSource:
    """Something that gives one BGR uint8 frame on request, within a timeout."""

    name: str = "camera"

    def grab(self, timeout_s: float) -> np.ndarray:
        """One frame; raises `core.errors.DeviceError` when none comes within `timeout_s`."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the device; idempotent."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class ImageFileSource(FrameSource):
    """A still image file, read again on every grab (another program may rewrite it)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = str(self.path)

    def grab(self, timeout_s: float) -> np.ndarray:
        return read_image(self.path)


class FolderSource(FrameSource):
    """The images of a folder in name order, cycling; the folder is listed again on each pass."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.name = str(self.folder)
        self._files = self._list()
        self._index = 0

    def _list(self) -> list[Path]:
        files = sorted(
            (
                p
                for p in self.folder.iterdir()
                if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
            ),
            key=lambda p: p.name,
        )
        if not files:
            raise InputError(f"{self.folder}: folder holds no images")
        return files

    @property
    def files(self) -> tuple[Path, ...]:
        """The images of the current pass, in the order they are given out."""
        return tuple(self._files)

    def grab(self, timeout_s: float) -> np.ndarray:
        if self._index >= len(self._files):
            self._files = self._list()
            self._index = 0
        path = self._files[self._index]
        self._index += 1
        return read_image(path)


class FunctionCamera(FrameSource):
    """Frames drawn by a function: the simulator's cameras render from the twin's true pose."""

    def __init__(self, render: Callable[[], np.ndarray], name: str = "simulated camera") -> None:
        self._render = render
        self.name = name

    def grab(self, timeout_s: float) -> np.ndarray:
        return _as_bgr(self._render(), self.name)


class VideoSource(FrameSource):
    """An OpenCV VideoCapture (device index, device path, stream URL or video file).

    Opening and reading can block inside OpenCV for as long as the device or network
    likes, so both run in one helper thread of this source; `grab` waits for it with
    a timeout.

    Live sources (`live=True`: cameras and streams) are read continuously and `grab`
    returns the first frame read after it was called: a device's or stream's buffer
    otherwise hands out frames seconds old, taken before the robot reached its
    viewpoint. A live source that fails is reopened every `retry_s`. Files are read
    one frame per grab; a read still stuck from an earlier grab is waited on, never
    doubled.
    """

    def __init__(
        self,
        target: int | str,
        *,
        factory: Callable[[int | str], Any] = cv2.VideoCapture,
        loop: bool = False,
        live: bool = False,
        retry_s: float = 1.0,
    ) -> None:
        """`loop`: rewind a video file at its end instead of reporting no frame."""
        self.target = target
        self.name = f"camera {target}"
        self.live = live
        self._factory = factory
        self._loop = loop
        self._retry_s = retry_s
        self._cond = threading.Condition()
        self._cap: Any = None
        self._want = 0  # number of grabs requested
        self._served = 0  # number of grabs the helper has finished
        self._result: np.ndarray | BaseException | None = None
        self._result_at = float("-inf")  # live: monotonic time the latest read finished
        self._closed = False
        run = self._run_live if live else self._run
        self._thread = threading.Thread(target=run, name=f"camera-{target}", daemon=True)
        self._thread.start()

    def _open(self) -> Any:
        cap = self._factory(self.target)
        if cap is None or not cap.isOpened():
            raise DeviceError(f"{self.name}: cannot open (no such device, stream or video)")
        return cap

    def _read(self) -> np.ndarray:
        if self._cap is None:
            self._cap = self._open()
        ok, frame = self._cap.read()
        if not ok and self._loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok or frame is None:
            raise DeviceError(f"{self.name}: no frame (device gone or end of video)")
        return _as_bgr(frame, self.name)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._closed or self._want > self._served)
                if self._closed:
                    break
            result = self._read_guarded()
            with self._cond:
                self._result = result
                self._served = self._want
                self._cond.notify_all()
        if self._cap is not None:
            self._cap.release()

    def _read_guarded(self) -> np.ndarray | BaseException:
        try:
            return self._read()
        except DeviceError as exc:
            return exc
        except Exception as exc:  # OpenCV raises cv2.error for broken streams
            return DeviceError(f"{self.name}: {exc}")

    def _run_live(self) -> None:
        while not self._closed:
            result = self._read_guarded()
            with self._cond:
                self._result = result
                self._result_at = time.monotonic()
                self._cond.notify_all()
            if isinstance(result, BaseException):
                # Unplugged camera or dropped stream: reopen after a pause.
                if self._cap is not None:
                    self._cap.release()
                    self._cap = None
                with self._cond:
                    self._cond.wait_for(lambda: self._closed, timeout=self._retry_s)
        if self._cap is not None:
            self._cap.release()

    def _grab_live(self, timeout_s: float) -> np.ndarray:
        asked = time.monotonic()
        with self._cond:
            fresh = self._cond.wait_for(
                lambda: self._closed or self._result_at > asked, timeout=timeout_s
            )
            if self._closed:
                raise DeviceError(f"{self.name}: closed")
            if not fresh:
                raise DeviceError(f"{self.name}: no frame within {timeout_s:g} s")
            result = self._result
        return _frame_or_raise(result)

    def grab(self, timeout_s: float) -> np.ndarray:
        if self.live:
            return self._grab_live(timeout_s)
        with self._cond:
            if self._closed:
                raise DeviceError(f"{self.name}: closed")
            if self._want == self._served:
                self._want += 1
                self._cond.notify_all()
            target = self._want
            if not self._cond.wait_for(lambda: self._served >= target, timeout=timeout_s):
                raise DeviceError(f"{self.name}: no frame within {timeout_s:g} s")
            result = self._result
        return _frame_or_raise(result)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        # The helper releases the capture itself; if it is stuck in OpenCV it is a
        # daemon thread and is left behind rather than blocking the caller.
        self._thread.join(timeout=0.5)


def _frame_or_raise(result: np.ndarray | BaseException | None) -> np.ndarray:
    """What a grab returns: the helper thread's frame, or its error raised in the caller."""
    if isinstance(result, BaseException):
        raise result
    assert result is not None
    return result


def _looks_like_device(text: str) -> bool:
    return text.isdigit() or text.startswith("/dev/") or text.lower().startswith(_URL_SCHEMES)


def open_camera(source: str | int) -> FrameSource:
    """A frame source for a camera index, device path, stream URL, video, image file or folder.

    Bad paths raise `InputError` at once; a device or stream that does not deliver is
    a `DeviceError` from `grab`, after its timeout, never a hang.
    """
    if isinstance(source, int):
        return VideoSource(source, live=True)
    text = str(source).strip()
    if not text:
        raise InputError("no camera given")
    if text.isdigit():
        return VideoSource(int(text), live=True)
    if text.lower().startswith(_URL_SCHEMES):
        return VideoSource(text, live=True)
    path = Path(text).expanduser()
    if path.is_dir():
        return FolderSource(path)
    if path.exists():
        if path.suffix.lower() in IMAGE_SUFFIXES:
            return ImageFileSource(path)
        # A camera device node (live), a video file, or a pipe a program writes video into.
        if stat.S_ISCHR(path.stat().st_mode):
            return VideoSource(str(path), live=True)
        return VideoSource(str(path), loop=path.is_file())
    if _looks_like_device(text):
        raise InputError(f"{text}: no such camera device")
    raise InputError(f"{text}: no such image, folder, video or camera")


def grab_frame(source: str, timeout_s: float = 5.0) -> np.ndarray:
    """One BGR frame from any camera source, for one-shot commands.

    `InputError` for a bad path, `DeviceError` when no frame comes within `timeout_s`.
    """
    camera = open_camera(source)
    try:
        return camera.grab(timeout_s)
    finally:
        camera.close()


class AsyncCamera:
    """`core.devices.Camera` over any frame source: grabs run in a worker thread."""

    def __init__(self, source: str | int | FrameSource) -> None:
        self.source = source if isinstance(source, FrameSource) else open_camera(source)

    async def grab(self, timeout_s: float) -> np.ndarray:
        """One BGR frame; `DeviceError` when none comes within `timeout_s`."""
        # The source bounds its own wait; the outer bound guards a slow render function.
        try:
            return await asyncio.wait_for(
                asyncio.to_thread(self.source.grab, timeout_s), timeout=timeout_s + 1.0
            )
        except TimeoutError as exc:
            raise DeviceError(f"{self.source.name}: no frame within {timeout_s:g} s") from exc

    async def close(self) -> None:
        await asyncio.to_thread(self.source.close)
