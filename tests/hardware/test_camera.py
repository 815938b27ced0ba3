"""hardware.camera on generated images and videos whose content is known, and sources that hang."""

from __future__ import annotations

import asyncio
import os
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from waiting import WAIT_S, wait_for

from core.errors import DeviceError, InputError
from hardware.camera import (
    AsyncCamera,
    FolderSource,
    FunctionCamera,
    ImageFileSource,
    VideoSource,
    grab_frame,
    open_camera,
)

LEVELS = (20, 80, 140, 200, 250)
"""Grey level of each generated video frame, in order: the ground truth."""


def make_image(seed: int, shape=(48, 64)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(*shape, 3), dtype=np.uint8)


@pytest.fixture
def video(tmp_path) -> Path:
    """An MJPG .avi whose k-th frame is flat grey LEVELS[k] with a white square at column 8k."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG .avi")
    for k, level in enumerate(LEVELS):
        frame = np.full((48, 64, 3), level, np.uint8)
        frame[10:20, 8 * k : 8 * k + 8] = 255
        writer.write(frame)
    writer.release()
    return path


def test_image_file_gives_its_pixels(tmp_path):
    image = make_image(1)
    path = tmp_path / "aerial.png"
    assert cv2.imwrite(str(path), image)
    source = open_camera(str(path))
    assert isinstance(source, ImageFileSource)
    np.testing.assert_array_equal(source.grab(1.0), image)
    np.testing.assert_array_equal(grab_frame(str(path)), image)


def test_grey_and_alpha_images_come_back_as_bgr(tmp_path):
    grey = make_image(2)[:, :, 0]
    assert cv2.imwrite(str(tmp_path / "g.png"), grey)
    frame = grab_frame(str(tmp_path / "g.png"))
    assert frame.shape == (*grey.shape, 3)
    np.testing.assert_array_equal(frame[:, :, 1], grey)


def test_folder_cycles_in_name_order(tmp_path):
    # Flat colours (JPEG keeps them nearly exact), written out of name order.
    colours = {"b.png": (10, 200, 30), "a.jpg": (200, 40, 90), "c.bmp": (60, 60, 250)}
    images = {name: np.full((48, 64, 3), c, np.uint8) for name, c in colours.items()}
    for name, image in images.items():
        assert cv2.imwrite(str(tmp_path / name), image)
    (tmp_path / "notes.txt").write_text("not an image")
    source = open_camera(str(tmp_path))
    assert isinstance(source, FolderSource)
    assert [p.name for p in source.files] == ["a.jpg", "b.png", "c.bmp"]
    order = ["a.jpg", "b.png", "c.bmp", "a.jpg"]
    for name in order:
        frame = source.grab(1.0)
        truth = images[name]
        if name.endswith(".jpg"):  # lossy: close, not equal
            assert np.abs(frame.astype(int) - truth).max() <= 6
        else:
            np.testing.assert_array_equal(frame, truth)


def test_folder_picks_up_new_images_on_the_next_pass(tmp_path):
    first = make_image(5)
    cv2.imwrite(str(tmp_path / "01.png"), first)
    source = FolderSource(tmp_path)
    np.testing.assert_array_equal(source.grab(1.0), first)
    second = make_image(6)
    cv2.imwrite(str(tmp_path / "02.png"), second)
    np.testing.assert_array_equal(source.grab(1.0), first)  # new pass: 01 again
    np.testing.assert_array_equal(source.grab(1.0), second)


def test_bad_sources_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such image"):
        open_camera(str(tmp_path / "missing.png"))
    with pytest.raises(InputError, match="no such camera device"):
        open_camera("/dev/video-that-does-not-exist")
    with pytest.raises(InputError, match="holds no images"):
        open_camera(str(tmp_path))
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable image"):
        grab_frame(str(tmp_path / "broken.png"))
    with pytest.raises(InputError):
        open_camera("")


def test_real_video_capture_on_a_generated_video(video):
    with open_camera(str(video)) as source:
        assert isinstance(source, VideoSource)
        for k, level in enumerate(LEVELS):
            frame = source.grab(5.0)
            assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
            assert abs(float(np.median(frame[30:, :])) - level) <= 4  # JPEG tolerance
            square = frame[10:20].mean(axis=(0, 2))
            assert int(np.argmax(square)) // 8 == k  # the square moved to column 8k
        # A video file loops at its end rather than going dark.
        again = source.grab(5.0)
        assert abs(float(np.median(again[30:, :])) - LEVELS[0]) <= 4


def test_unopenable_device_is_a_device_error():
    with (
        VideoSource(99, factory=lambda target: cv2.VideoCapture()) as source,
        pytest.raises(DeviceError, match="cannot open"),
    ):
        source.grab(2.0)


def test_a_source_that_never_yields_times_out_then_delivers_when_data_comes(tmp_path, video):
    """A FIFO with no writer: OpenCV's open() blocks inside the helper thread."""
    fifo = tmp_path / "stream"
    os.mkfifo(fifo)
    source = open_camera(str(fifo))
    try:
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=r"no frame within 0\.3 s"):
            source.grab(0.3)
        elapsed = time.monotonic() - t0
        assert 0.29 <= elapsed < 1.5
        # Still stuck: the second grab waits on the same read instead of starting another.
        with pytest.raises(DeviceError):
            source.grab(0.1)
        data = video.read_bytes()

        def feed() -> None:
            with open(fifo, "wb") as f:
                f.write(data)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        frame = source.grab(10.0)
        assert abs(float(np.median(frame[30:, :])) - LEVELS[0]) <= 4
        feeder.join(10)
    finally:
        source.close()


class _NeverReads:
    """A capture whose read blocks until released: stands in for a stalled RTSP stream."""

    def __init__(self) -> None:
        self.release_read = threading.Event()

    def isOpened(self) -> bool:
        return True

    def read(self):
        self.release_read.wait(10)
        return False, None

    def release(self) -> None:
        pass


def test_stalled_read_times_out_and_close_does_not_hang():
    cap = _NeverReads()
    source = VideoSource("rtsp://camera.invalid/stream", factory=lambda target: cap)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match=r"no frame within 0\.2 s"):
        source.grab(0.2)
    assert time.monotonic() - t0 < 1.0
    t1 = time.monotonic()
    source.close()
    assert time.monotonic() - t1 < 1.5
    cap.release_read.set()
    with pytest.raises(DeviceError, match="closed"):
        source.grab(0.1)


def test_function_camera_checks_what_it_renders():
    image = make_image(9)
    np.testing.assert_array_equal(FunctionCamera(lambda: image).grab(1.0), image)
    grey = image[:, :, 0].copy()
    assert FunctionCamera(lambda: grey).grab(1.0).shape == (*grey.shape, 3)
    with pytest.raises(DeviceError, match="no image"):
        FunctionCamera(lambda: None).grab(1.0)  # type: ignore[arg-type, return-value]
    with pytest.raises(DeviceError, match="float"):
        FunctionCamera(lambda: image.astype(float)).grab(1.0)


async def test_async_camera_grabs_and_times_out(tmp_path):
    image = make_image(11)
    cv2.imwrite(str(tmp_path / "x.png"), image)
    camera = AsyncCamera(str(tmp_path / "x.png"))
    np.testing.assert_array_equal(await camera.grab(1.0), image)
    await camera.close()
    hanging = AsyncCamera(VideoSource("rtsp://camera.invalid/", factory=lambda t: _NeverReads()))
    t0 = time.monotonic()
    with pytest.raises(DeviceError):
        await hanging.grab(0.2)
    assert time.monotonic() - t0 < 1.5
    # The event loop stayed free while the grab waited.
    await asyncio.wait_for(asyncio.sleep(0), timeout=0.5)
    await hanging.close()


def test_http_stream_that_never_answers_times_out():
    """A real HTTP camera URL whose server accepts the connection and then says nothing."""
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    host, port = server.getsockname()
    source = open_camera(f"http://{host}:{port}/video.mjpg")
    try:
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match="no frame within"):
            source.grab(0.5)
        assert time.monotonic() - t0 < 2.0
    finally:
        server.close()  # the stalled FFmpeg open fails now and the helper thread ends
        source.close()


class _MjpegServer:
    """A real HTTP MJPEG camera (multipart/x-mixed-replace): frame n is flat grey n."""

    def __init__(self, period_s: float = 0.02) -> None:
        import socket

        self.sent = 0
        self._period = period_s
        self._stop = threading.Event()
        self._server = socket.socket()
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(4)
        host, port = self._server.getsockname()
        self.url = f"http://{host}:{port}/video.mjpg"
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        try:
            conn, _ = self._server.accept()
        except OSError:
            return
        with conn:
            conn.recv(4096)
            conn.sendall(
                b"HTTP/1.0 200 OK\r\n"
                b"Content-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n"
            )
            while not self._stop.is_set():
                level = min(self.sent, 255)
                _, jpg = cv2.imencode(".jpg", np.full((48, 64, 3), level, np.uint8))
                part = b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                try:
                    conn.sendall(part % len(jpg) + jpg.tobytes() + b"\r\n")
                except OSError:
                    return
                self.sent += 1
                self._stop.wait(self._period)

    def close(self) -> None:
        self._stop.set()
        self._server.close()
        self._thread.join(5)


def test_live_stream_gives_fresh_frames_not_buffered_ones():
    """A real MJPEG-over-HTTP camera read by OpenCV/FFmpeg: each grab is a current frame."""
    # 20 frames a second: five frames of slack are a quarter second of the reader's delay.
    server = _MjpegServer(period_s=0.05)
    source = open_camera(server.url)
    try:
        assert isinstance(source, VideoSource) and source.live
        # The waits are the tests' generous bound (FFmpeg opening the stream, and the server's
        # and the reader's threads, are slow on a loaded machine): freshness is judged by
        # the frame's number, not by how long it took.
        source.grab(WAIT_S)
        for _ in range(3):
            # Let the camera run on without anybody grabbing, as between two viewpoints.
            mark = server.sent
            wait_for(lambda m=mark: server.sent >= m + 15, WAIT_S)
            asked_at = server.sent
            level = float(np.median(source.grab(WAIT_S)))
            # A buffered read would hand out the frame after the previous grab (~15 old); a
            # reader that keeps up is behind by the few frames a busy machine delays it.
            assert level >= min(asked_at, 255) - 5, (level, asked_at)
    finally:
        source.close()
        server.close()


class _FlakyCapture:
    """A capture that stops delivering after `good` frames, like an unplugged webcam."""

    opened = 0

    def __init__(self, good: int) -> None:
        type(self).opened += 1
        self.left = good

    def isOpened(self) -> bool:
        return True

    def read(self):
        time.sleep(0.005)  # a 200 fps camera
        if self.left <= 0:
            return False, None
        self.left -= 1
        return True, np.full((8, 8, 3), 100, np.uint8)

    def release(self) -> None:
        pass


def test_live_source_reopens_after_the_device_goes_away():
    _FlakyCapture.opened = 0
    plan = iter([3, 0, 1000])  # frames per opening: works, fails, works again
    source = VideoSource(0, factory=lambda t: _FlakyCapture(next(plan)), live=True, retry_s=0.05)
    try:
        assert source.grab(2.0).shape == (8, 8, 3)
        wait_for(lambda: _FlakyCapture.opened >= 3, 5.0)
        assert float(source.grab(2.0).mean()) == 100.0
    finally:
        source.close()
