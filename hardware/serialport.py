"""Serial ports: opening by path or pyserial URL, a reconnecting link, and port discovery."""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial
import serial.tools.list_ports

from core.errors import DeviceError, InputError

try:  # posix: pyserial's flush() lets termios.error (not an OSError) escape on a lost pty
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - Windows
    _TermiosError = OSError

# What a port raises when its device vanished, or when close() raced a blocked call.
_IO_ERRORS = (serial.SerialException, OSError, _TermiosError, TypeError, AttributeError, ValueError)

# USB vendor ids of the bridges XBee boards ship with: FTDI (Digi's XBIB-U, SparkFun
# Explorer, XBee USB adapters) and Silicon Labs CP210x (some XBee 3 boards).
_XBEE_BRIDGE_VIDS = frozenset({0x0403, 0x10C4})
_XBEE_WORDS = ("xbee", "digi", "ftdi", "ft231", "ft232", "cp210")

# How long a writer waiting for room in the output buffer sleeps between tries; the wire
# lock is never held while it waits.
_WRITE_POLL_S = 0.02


class PortError(InputError):
    """A serial port cannot be opened: missing, busy, not permitted, or a bad URL."""


class LinkDown(DeviceError):
    """The device behind a `SerialLink` is gone; the link keeps trying to reconnect."""


class WriteRefused(DeviceError):
    """A gated write was refused (an e-stop latched first); nothing more of it was written."""


def _fd_of(port: serial.SerialBase) -> int | None:
    """The descriptor of a posix port opened non-blocking (pyserial's default), else None."""
    fd = getattr(port, "fd", None)
    return fd if isinstance(fd, int) and type(port).__name__ == "Serial" else None


def _port_error(url: str, exc: BaseException) -> PortError:
    """One line for the operator, naming the port and what to do about it."""
    code = getattr(exc, "errno", None)
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
        return PortError(f"{url}: no such serial port (is it plugged in? try `fieldwatch ports`)")
    if code in (errno.EACCES, errno.EPERM):
        return PortError(
            f"{url}: permission denied; add your user to the 'dialout' group "
            "(sudo usermod -aG dialout $USER, then log in again)"
        )
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK):
        return PortError(f"{url}: port is busy (another program has it open)")
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return PortError(f"{url}: cannot open serial port: {text}")


def open_serial(url: str, baudrate: int = 9600, timeout_s: float = 0.2) -> serial.SerialBase:
    """An open port for a device path or pyserial URL, with read and write timeouts.

    Raises `PortError` with a one-line message when the port is missing, busy (another
    process holds it: ports are opened exclusively on posix), not permitted, or the
    URL is malformed.
    """
    if not url:
        raise PortError("no serial port given")
    kwargs: dict[str, object] = {
        "baudrate": baudrate,
        "timeout": timeout_s,
        # A write can only block on flow control or a full pty buffer; never forever.
        "write_timeout": max(1.0, timeout_s),
    }
    if os.name == "posix" and "://" not in url:
        kwargs["exclusive"] = True
    try:
        return serial.serial_for_url(url, **kwargs)
    except serial.SerialException as exc:
        # pyserial passes the OSError's errno on (exc.errno), which says what went wrong.
        raise _port_error(url, exc) from exc
    except (OSError, ValueError) as exc:
        raise _port_error(url, exc) from exc


@dataclass(frozen=True)
class PortInfo:
    """One serial port the operating system knows about."""

    device: str
    description: str
    hwid: str
    vid: int | None = None
    pid: int | None = None
    manufacturer: str | None = None
    serial_number: str | None = None
    likely_xbee: bool = False
    """A USB bridge XBee boards ship with (FTDI, CP210x) or a Digi/XBee name."""


def _looks_like_xbee(vid: int | None, text: str) -> bool:
    lowered = text.lower()
    return (vid in _XBEE_BRIDGE_VIDS) or any(word in lowered for word in _XBEE_WORDS)


def list_ports(
    comports: Callable[[], list] = serial.tools.list_ports.comports,
) -> list[PortInfo]:
    """Candidate serial ports, likely XBee/FTDI adapters first, then by device name."""
    infos = []
    for p in comports():
        description = p.description if p.description and p.description != "n/a" else ""
        hwid = p.hwid if p.hwid and p.hwid != "n/a" else ""
        text = " ".join(filter(None, (description, hwid, p.manufacturer, p.product)))
        infos.append(
            PortInfo(
                device=p.device,
                description=description,
                hwid=hwid,
                vid=p.vid,
                pid=p.pid,
                manufacturer=p.manufacturer,
                serial_number=p.serial_number,
                likely_xbee=_looks_like_xbee(p.vid, text),
            )
        )
    return sorted(infos, key=lambda i: (not i.likely_xbee, i.device))


class SerialLink:
    """A serial port that survives the device disappearing and coming back.

    `read`/`write` notice the device going away (SerialException / OSError), report
    'down' through `on_state`, and later calls reconnect with exponential backoff
    (from `backoff[0]` doubling up to `backoff[1]` seconds), reporting 'up' again.
    Writes are serialised, never interleaved, and each chunk goes out under a wire lock
    that is held only for one non-blocking system call, never while waiting for room:
    `write_urgent` (the stop) takes only that lock, so no writer, however stuck, delays
    it, and a gated `write` (a move) checks its gate under the same lock, so nothing of it
    goes out after an urgent write that latched the gate first. Reads never block longer
    than about `timeout_s`.
    """

    def __init__(
        self,
        url: str,
        baudrate: int = 9600,
        timeout_s: float = 0.2,
        on_state: Callable[[str], None] | None = None,
        backoff: tuple[float, float] = (0.2, 5.0),
        *,
        connect: bool = True,
        clock: Callable[[], float] = time.monotonic,
        opener: Callable[[str, int, float], serial.SerialBase] = open_serial,
    ) -> None:
        """Open the port now (raising `PortError`) unless `connect` is False.

        With `connect=False` the link starts down and connects on first use, so a
        service can start before the device is plugged in.
        """
        self.url = url
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self._on_state = on_state
        self._backoff = (float(backoff[0]), float(backoff[1]))
        self._clock = clock
        self._opener = opener
        self._write_lock = threading.Lock()
        # Held only around one non-blocking write (or the urgent flush + write): never waits.
        self._wire_lock = threading.Lock()
        # Guards _port and the reconnect bookkeeping; never held while blocked in I/O.
        self._state_lock = threading.Lock()
        self._port: serial.SerialBase | None = None
        self._delay = self._backoff[0]
        self._next_try = 0.0
        self._closed = False
        self._state = "down"
        self.last_error: str | None = None
        """The last reason the link went down or failed to reconnect."""
        if connect:
            self._port = self._opener(url, baudrate, timeout_s)
            self._set_state("up")

    # -- state -------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """'up' or 'down' ('closed' after `close`)."""
        return self._state

    @property
    def is_up(self) -> bool:
        return self._state == "up"

    def _set_state(self, state: str) -> None:
        if state == self._state:
            return
        self._state = state
        if self._on_state is not None:
            # A callback that raises must not take the link down with it.
            with contextlib.suppress(Exception):
                self._on_state(state)

    def _lost(self, port: serial.SerialBase, exc: BaseException) -> None:
        """Forget a port that failed; schedule the first reconnect attempt."""
        with self._state_lock:
            if self._port is not port:
                return  # somebody else already noticed
            self._port = None
            self.last_error = str(exc) or type(exc).__name__
            self._delay = self._backoff[0]
            self._next_try = self._clock() + self._delay
        with contextlib.suppress(Exception):
            port.close()
        if not self._closed:
            self._set_state("down")

    def _down(self, port: serial.SerialBase, exc: BaseException) -> LinkDown:
        """Forget `port`, which failed with `exc`; the `LinkDown` to raise for it."""
        self._lost(port, exc)
        return LinkDown(f"{self.url}: link down ({exc})")

    def _current(self) -> serial.SerialBase | None:
        """The open port, reconnecting first when the link is down and a retry is due."""
        with self._state_lock:
            if self._closed:
                raise LinkDown(f"{self.url}: link closed")
            if self._port is not None:
                return self._port
            now = self._clock()
            if now < self._next_try:
                return None
            try:
                self._port = self._opener(self.url, self.baudrate, self.timeout_s)
            except (InputError, serial.SerialException, OSError) as exc:
                self.last_error = str(exc)
                self._next_try = now + self._delay
                self._delay = min(self._delay * 2.0, self._backoff[1])
                return None
            self._delay = self._backoff[0]
            port = self._port
        self._set_state("up")
        return port

    def reconnect_due_in(self) -> float:
        """Seconds until the next reconnect attempt (0 when up or due now)."""
        if self._port is not None:
            return 0.0
        return max(0.0, self._next_try - self._clock())

    # -- I/O ---------------------------------------------------------------------------
    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes, waiting at most about `timeout_s`; b'' on timeout or when down."""
        port = self._current()
        if port is None:
            # Down: wait as a read would, so reader loops do not spin.
            time.sleep(min(self.timeout_s, max(0.005, self.reconnect_due_in())))
            return b""
        try:
            return port.read(size)
        except _IO_ERRORS as exc:
            # Type/Attribute/ValueError: pyserial racing a close() from another thread.
            self._lost(port, exc)
            return b""

    def read_available(self) -> bytes:
        """Wait up to `timeout_s` for one byte, then return it with all that is buffered."""
        first = self.read(1)
        if not first:
            return b""
        port = self._port
        if port is None:
            return first
        try:
            waiting = port.in_waiting
            return first + (port.read(waiting) if waiting else b"")
        except _IO_ERRORS as exc:
            self._lost(port, exc)
            return first

    def write(self, data: bytes, *, allowed: Callable[[], bool] | None = None) -> None:
        """Write all of `data`; raises `LinkDown` when the device is gone.

        Thread-safe: concurrent writers are serialised, never interleaved. `allowed` (a
        gate) is asked under the wire lock before each chunk: when it says no, the rest is
        dropped and `WriteRefused` raised. A write that finds no room for `write_timeout`
        raises `DeviceError` ("write timed out").
        """
        with self._write_lock:
            port = self._current()
            if port is None:
                raise LinkDown(f"{self.url}: link down ({self.last_error or 'not connected'})")
            fd = _fd_of(port)
            if fd is None:
                self._write_whole(port, data, allowed)
            else:
                self._write_chunks(port, fd, data, allowed)

    def _gate(self, allowed: Callable[[], bool] | None) -> None:
        """Under the wire lock, before each chunk: refuse the rest when the gate says no."""
        if allowed is not None and not allowed():
            raise WriteRefused(f"{self.url}: write refused (e-stop latched)")

    def _write_chunks(
        self, port: serial.SerialBase, fd: int, data: bytes, allowed: Callable[[], bool] | None
    ) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + float(port.write_timeout or 1.0)
        while view:
            with self._wire_lock:
                self._gate(allowed)
                try:
                    n = os.write(fd, view)
                except (BlockingIOError, InterruptedError):
                    n = 0
                except OSError as exc:
                    raise self._down(port, exc) from exc
            view = view[n:]
            if not view:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceError(f"{self.url}: write timed out")
            try:
                select.select([], [fd], [], min(left, _WRITE_POLL_S))
            except (OSError, ValueError) as exc:
                raise self._down(port, exc) from exc

    def _write_whole(
        self, port: serial.SerialBase, data: bytes, allowed: Callable[[], bool] | None
    ) -> None:
        # A URL port (socket://, rfc2217://, loop://) has no descriptor to poll: one blocking
        # write under the wire lock, the best such a port allows.
        with self._wire_lock:
            self._gate(allowed)
            try:
                port.write(data)
                port.flush()
            except serial.SerialTimeoutException as exc:
                raise DeviceError(f"{self.url}: write timed out") from exc
            except _IO_ERRORS as exc:
                raise self._down(port, exc) from exc

    def write_urgent(self, data: bytes) -> None:
        """Write `data` now, ahead of every other writer: output still queued is discarded.

        Never waits for the write lock another writer holds; the wire lock it takes is
        only ever held for one non-blocking call. Raises `LinkDown` when the device is gone.
        """
        port = self._current()
        if port is None:
            raise LinkDown(f"{self.url}: link down ({self.last_error or 'not connected'})")
        fd = _fd_of(port)
        with self._wire_lock:
            try:
                # Bytes not yet sent (a move line stuck behind a flood) must not follow a stop.
                port.reset_output_buffer()
                if fd is None:
                    port.write(data)
                    return
                sent = os.write(fd, data)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except _IO_ERRORS as exc:
                raise self._down(port, exc) from exc
        if sent < len(data):
            raise DeviceError(f"{self.url}: no room for an urgent write")

    def close(self) -> None:
        """Close the port for good; later reads and writes raise `LinkDown`."""
        with self._state_lock:
            self._closed = True
            port, self._port = self._port, None
        if port is not None:
            # Wake a reader blocked in select() before the descriptor goes away.
            with contextlib.suppress(Exception):
                port.cancel_read()
            with contextlib.suppress(Exception):
                port.close()
        self._set_state("closed")

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
