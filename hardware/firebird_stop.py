"""The robot's stop on a path of its own: written at once, repeated until the robot answers.

`StopSender.send()` writes the stop from the calling thread through
`SerialLink.write_urgent` (no move, thread pool or other writer can hold it up) and a thread
of its own repeats it every `period_s` until the driver's reader reports the robot's
acknowledgement (`acknowledged`). After `down_after` unanswered repeats the link is declared
down (`on_down`); the repeats go on, so a link that comes back carries the stop at once.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable

from core.errors import DeviceError
from hardware.serialport import SerialLink


class StopSender:
    """One robot's stop: `send()`, then repeats until `acknowledged()`, `cancel()` or `close()`."""

    def __init__(
        self,
        link: SerialLink,
        frame: bytes,
        *,
        period_s: float,
        down_after: int = 4,
        on_down: Callable[[], None] | None = None,
    ) -> None:
        self._link = link
        self.frame = frame
        self._period = max(0.005, float(period_s))
        self._down_after = down_after
        self._on_down = on_down
        self._cond = threading.Condition()
        self._pending = False
        self._sends = 0
        self._closed = False
        self.acked_at: float | None = None
        """Driver-clock time of the last acknowledgement."""
        self.writes = 0
        """Stop frames written so far (first writes and repeats)."""
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._repeat, name="firebird-stop", daemon=True)
        self._thread.start()

    @property
    def pending(self) -> bool:
        """A stop was sent and the robot has not acknowledged it yet."""
        return self._pending

    def send(self) -> bool:
        """Write the stop now and repeat it until acknowledged; False if this write failed."""
        with self._cond:
            self._pending = True
            self._sends += 1
            self._cond.notify_all()
        return self._write()

    def acknowledged(self, at: float) -> None:
        """The robot answered a stop (its echo, `OK`, or `DONE ... STOPPED`) at `at`."""
        with self._cond:
            if self._pending:
                self._pending = False
                self.acked_at = at
                self._cond.notify_all()

    def wait(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` real seconds; True when no stop is left unacknowledged."""
        with self._cond:
            self._cond.wait_for(lambda: not self._pending or self._closed, max(0.0, timeout_s))
            return not self._pending

    def cancel(self) -> None:
        """Stop repeating (a reset: the operator takes responsibility for the robot)."""
        with self._cond:
            self._pending = False
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)

    def _write(self) -> bool:
        try:
            self._link.write_urgent(self.frame)
        except DeviceError as exc:  # down or closed: the repeats keep trying
            self.last_error = str(exc)
            return False
        self.writes += 1
        return True

    def _settled(self, sends: int) -> bool:
        return not self._pending or self._closed or self._sends != sends

    def _repeat(self) -> None:
        unanswered = 0
        while True:
            with self._cond:
                if not self._pending:
                    unanswered = 0
                self._cond.wait_for(lambda: self._pending or self._closed)
                if self._closed:
                    return
                sends = self._sends
                # A full period after the last write, unless acknowledged or sent afresh.
                self._cond.wait_for(lambda s=sends: self._settled(s), self._period)
                if self._closed:
                    return
                if not self._pending or self._sends != sends:
                    continue
            self._write()
            unanswered += 1
            if unanswered == self._down_after and self._on_down is not None:
                with contextlib.suppress(Exception):
                    self._on_down()
