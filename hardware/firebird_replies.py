"""What the Firebird V says back: a reader thread queues its replies and spots the stop's answer.

The driver (hardware/firebird.py) waits on `ReplyReader.get`; the stop's own path
(hardware/firebird_stop.py) is told here, as soon as a byte or line arrives, that the
robot answered a stop, so a stop is acknowledged even while no move is waiting.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass

from hardware.firebird_stop import StopSender
from hardware.firebird_wire import KEY_STOP
from hardware.serialport import LinkDown, SerialLink

STOP_KEY = KEY_STOP.decode()
"""The stop key as a keypad reply's `value`."""

_MAX_PARTIAL_LINE = 256
"""Bytes of a line without a newline kept at most: noise must never grow the buffer unbounded."""


@dataclass(frozen=True)
class Reply:
    """Something from the reader thread, or a wake-up from stop()/estop()."""

    kind: str  # "byte", "line", "halt", "down"
    value: str
    at: float  # driver clock time of arrival


class ReplyReader:
    """The robot's replies, read in a thread of its own from `link` until `closed` is set.

    Keypad replies are single bytes, position replies are lines (`#` comments and blank
    lines dropped). `awaiting_ok` is the driver's: while a move line waits for its `OK`,
    the next `OK`/`ERR` is the move's, not the stop's. `responsive` goes False when the
    link is down (or the driver says the robot stopped answering) and True on any byte.
    """

    def __init__(
        self,
        link: SerialLink,
        *,
        keypad: bool,
        stopper: StopSender,
        clock: Callable[[], float],
        time_scale: float,
        closed: threading.Event,
        on_link: Callable[[str], None] | None = None,
    ) -> None:
        self._link = link
        self._keypad = keypad
        self._stopper = stopper
        self._clock = clock
        self._scale = float(time_scale)
        self._closed = closed
        self._on_link = on_link
        self._rx: queue.Queue[Reply] = queue.Queue()
        self._linebuf = bytearray()
        self._down_seen = False
        self._responsive = True
        self.awaiting_ok = False
        """Position: a move line's OK has not come yet."""
        self.last_rx = clock()
        """Driver-clock time the robot was last heard."""
        self._thread = threading.Thread(target=self._run, name="firebird-rx", daemon=True)
        self._thread.start()

    @property
    def responsive(self) -> bool:
        return self._responsive

    def set_responsive(self, value: bool) -> None:
        """Record whether the robot answers; a change is reported through `on_link`."""
        if value == self._responsive:
            return
        self._responsive = value
        if self._on_link is not None:
            with contextlib.suppress(Exception):
                self._on_link("up" if value else "down")

    def halt(self, reason: str) -> None:
        """Wake a waiting move: a stop (`abort`) or an e-stop (`estop`) came."""
        self._rx.put(Reply("halt", reason, self._clock()))

    def next_waiting(self) -> Reply | None:
        """The next reply already queued, or None; never waits."""
        try:
            return self._rx.get_nowait()
        except queue.Empty:
            return None

    def get(self, until: float) -> Reply | None:
        """The next reply, or None once the driver's clock passes `until`."""
        left = until - self._clock()
        try:
            if left <= 0:
                return self._rx.get_nowait()
            return self._rx.get(timeout=left / self._scale)
        except queue.Empty:
            return None

    def join(self, timeout_s: float) -> None:
        """Wait for the thread to end (after `closed` is set and the link closed)."""
        self._thread.join(timeout=timeout_s)

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._link.read_available()
            except LinkDown:
                return
            if not data:
                self._check_down()
                continue
            at = self._clock()
            self.last_rx = at
            self._down_seen = False
            self.set_responsive(True)
            if self._keypad:
                for b in data:
                    self._on_byte(chr(b), at)
                continue
            self._linebuf.extend(data)
            while b"\n" in self._linebuf:
                raw, _, rest = self._linebuf.partition(b"\n")
                self._linebuf = bytearray(rest)
                text = raw.decode("ascii", errors="replace").strip()
                if text and not text.startswith("#"):
                    self._on_line(text, at)
            if len(self._linebuf) > _MAX_PARTIAL_LINE:
                self._linebuf.clear()

    def _check_down(self) -> None:
        if not self._link.is_up and not self._down_seen and not self._closed.is_set():
            self._down_seen = True
            self._rx.put(Reply("down", "down", self._clock()))

    def _on_byte(self, key: str, at: float) -> None:
        if key == STOP_KEY and self._stopper.pending:
            self._stopper.acknowledged(at)
        self._rx.put(Reply("byte", key, at))

    def _on_line(self, text: str, at: float) -> None:
        if text == "OK" or text.startswith("ERR"):
            if self.awaiting_ok:
                # In order: the first answer after a move line is the move's, not the stop's.
                self.awaiting_ok = False
            elif text == "OK" and self._stopper.pending:
                self._stopper.acknowledged(at)
        elif self._stopper.pending and text.startswith("DONE") and text.endswith("STOPPED"):
            self._stopper.acknowledged(at)
        self._rx.put(Reply("line", text, at))
