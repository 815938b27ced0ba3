"""How a process that drives the robot ends: the robot is stopped first, whatever ends it.

Every ending a process can catch (SIGHUP, which a dropped SSH session delivers; SIGTERM;
SIGINT; SIGQUIT; an unhandled exception; the console's `q`) first calls a synchronous
*halt* (`console.compose.System.halt_robot`: an e-stop written straight to the robot's wire
from any thread) and only then starts the orderly teardown (engine, adapters, store).

`Shutdown` installs the signal handlers. Each halt signal is seen twice:

- the C-level handler writes the signal's number to a wakeup pipe (`signal.set_wakeup_fd`)
  in whichever thread the kernel picked; a watcher thread reads it and halts at once, even
  while the main thread is blocked in a system call or busy in C code;
- the Python handler (`signal.signal`) runs in the main thread as soon as it executes
  Python again (a blocked `select` is interrupted and retried, so while asyncio waits
  too): it halts again (idempotent), then asks for the orderly shutdown (`request`).

Repeated signals only halt again. If the orderly teardown has not finished `deadline_s`
after the first signal, the robot is halted once more and the process exits at once
(status 128 + signal), so a wedged teardown never keeps a process alive.

`register` / `halt_all` keep the halts of the Systems that are running, so the command
line's last-resort exception handler (`console.cli.main`) can stop every robot of this
process before the interpreter unwinds.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

log = logging.getLogger("fieldwatch.lifecycle")

HALT_SIGNALS: tuple[signal.Signals, ...] = (
    signal.SIGHUP,
    signal.SIGTERM,
    signal.SIGINT,
    signal.SIGQUIT,
)
"""The signals after which the robot is stopped and the process shuts down."""

DEADLINE_S = 15.0
"""How long the orderly teardown may take after a signal before the process just exits."""

Halt = Callable[[], Any]

_live: dict[int, Halt] = {}
_live_lock = threading.Lock()


def register(halt: Halt) -> int:
    """Remember `halt` (a running System's `halt_robot`) for `halt_all`; returns a token."""
    token = id(halt)
    with _live_lock:
        _live[token] = halt
    return token


def unregister(token: int) -> None:
    with _live_lock:
        _live.pop(token, None)


def halt_all() -> int:
    """Halt every registered robot now; never raises. Returns how many halts were called."""
    with _live_lock:
        halts = list(_live.values())
    for halt in halts:
        _call_quietly(halt)
    return len(halts)


def _call_quietly(fn: Callable[..., Any], *args: Any) -> None:
    try:
        fn(*args)
    except BaseException:  # a halt or a request must never end the handler
        with contextlib.suppress(Exception):
            log.exception("%r failed", fn)


def release_dead_terminal() -> bool:
    """After a hang-up: put /dev/null in place of a terminal that has gone away.

    Every write to a hung-up terminal fails (EIO), and a TUI that cannot write cannot shut
    down in order; with /dev/null behind its file descriptors it can. A terminal still
    there (a SIGHUP sent by hand) is left alone. True when the terminal was replaced.
    """
    gone = [fd for fd in (0, 1, 2) if _hung_up(fd)]
    if not gone:
        return False
    null = os.open(os.devnull, os.O_RDWR)
    try:
        for fd in gone:
            os.dup2(null, fd)
    finally:
        os.close(null)
    return True


def _hung_up(fd: int) -> bool:
    """True when `fd` is a terminal that has been hung up (it no longer answers as a tty)."""
    try:
        os.fstat(fd)
    except OSError:
        return False
    if os.isatty(fd):
        return False
    # A hung-up tty refuses every terminal request; /dev/pts and /dev/tty* stay its name.
    try:
        name = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return False
    return name.startswith(("/dev/pts/", "/dev/tty", "/dev/console"))


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class Shutdown:
    """Halt signals -> `halt()` at once, then `request(signum)` for the orderly shutdown.

    Use as a context manager around the part of the program that drives the robot; only
    from the main thread (where `signal.signal` works). `signum` is the first signal seen.
    """

    def __init__(
        self,
        halt: Halt | None,
        request: Callable[[int], Any] | None = None,
        *,
        signals: tuple[int, ...] = HALT_SIGNALS,
        deadline_s: float | None = DEADLINE_S,
        on_hangup: Callable[[], Any] | None = None,
    ) -> None:
        """`on_hangup` runs (after the halt) when SIGHUP comes, e.g. `release_dead_terminal`."""
        self.halt = halt
        self.request = request
        self.on_hangup = on_hangup
        self.signals = tuple(int(s) for s in signals)
        self.deadline_s = deadline_s
        self.signum: int | None = None
        """The first halt signal received, None while none came."""
        self._old: dict[int, Any] = {}
        self._old_wakeup: int | None = None
        self._pipe: tuple[int, int] | None = None
        self._watcher: threading.Thread | None = None
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._logged = False

    # -- install / restore ---------------------------------------------------------------------

    def install(self) -> Shutdown:
        for sig in self.signals:
            self._old[sig] = signal.signal(sig, self._on_signal)
        r, w = os.pipe()
        os.set_blocking(w, False)
        try:
            self._old_wakeup = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except (ValueError, OSError):  # not the main thread, or no wakeup fd possible
            os.close(r)
            os.close(w)
            return self
        self._pipe = (r, w)
        self._watcher = threading.Thread(
            target=self._watch, args=(r,), name="fieldwatch-signals", daemon=True
        )
        self._watcher.start()
        return self

    def restore(self) -> None:
        """Put the previous handlers back; a deadline timer still running is cancelled."""
        self._done.set()
        for sig, old in self._old.items():
            with contextlib.suppress(ValueError, TypeError, OSError):
                signal.signal(sig, old if old is not None else signal.SIG_DFL)
        self._old.clear()
        if self._pipe is not None:
            r, w = self._pipe
            self._pipe = None
            with contextlib.suppress(ValueError, OSError):
                signal.set_wakeup_fd(self._old_wakeup if self._old_wakeup is not None else -1)
            with contextlib.suppress(OSError):
                os.write(w, b"\0")  # wakes the watcher: it ends
            if self._watcher is not None:
                self._watcher.join(timeout=1.0)
            for fd in (r, w):
                with contextlib.suppress(OSError):
                    os.close(fd)

    def __enter__(self) -> Shutdown:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.restore()

    # -- handlers ------------------------------------------------------------------------------

    def _watch(self, r: int) -> None:
        """The wakeup pipe: halt the moment any thread received a halt signal."""
        while not self._done.is_set():
            try:
                data = os.read(r, 64)
            except InterruptedError:
                continue
            except OSError:
                return
            if not data or 0 in data:
                return
            hits = [b for b in data if b in self.signals]
            if hits:
                self._first(hits[0])
                if self.halt is not None:
                    _call_quietly(self.halt)
                if signal.SIGHUP in hits and self.on_hangup is not None:
                    _call_quietly(self.on_hangup)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        """The Python-level handler, in the main thread: halt, then ask for the shutdown."""
        if self.halt is not None:
            _call_quietly(self.halt)
        if signum == signal.SIGHUP and self.on_hangup is not None:
            _call_quietly(self.on_hangup)
        self._first(signum)
        if not self._logged:
            self._logged = True
            with contextlib.suppress(Exception):
                log.warning("%s: robot stopped; shutting down", signal_name(signum))
        if self.request is not None:
            try:
                self.request(signum)
            except Exception:  # SystemExit and the like are the request's way to end
                with contextlib.suppress(Exception):
                    log.exception("shutdown request failed")

    def _first(self, signum: int) -> bool:
        with self._lock:
            if self.signum is not None:
                return False
            self.signum = signum
        if self.deadline_s is not None:
            threading.Thread(
                target=self._deadline, args=(signum,), name="fieldwatch-deadline", daemon=True
            ).start()
        return True

    def _deadline(self, signum: int) -> None:
        assert self.deadline_s is not None
        if self._done.wait(self.deadline_s):
            return
        if self.halt is not None:
            _call_quietly(self.halt)
        with contextlib.suppress(Exception):
            log.error(
                "%s: shutdown not finished after %g s; exiting now",
                signal_name(signum),
                self.deadline_s,
            )
        os._exit(128 + signum)
