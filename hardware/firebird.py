"""The Firebird V driver: acknowledged, deadline-bounded moves over the keypad or position protocol.

Wire formats are specified in docs/robot.md. `FirebirdDriver` is synchronous and
thread-safe: one move at a time, while `stop`/`estop` write straight to the wire
from any thread. `AsyncFirebird` wraps it as a `core.devices.RobotLink`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from core.devices import MoveOutcome
from core.errors import DeviceError, InputError
from core.grid import Pose
from core.motion import Command, Forward, Rotate, apply
from core.robot import RobotSpec
from hardware.serialport import LinkDown, SerialLink

KEY_FORWARD, KEY_BACK, KEY_LEFT, KEY_RIGHT, KEY_STOP = b"8", b"2", b"4", b"6", b"5"
KEY_BUZZ_ON, KEY_BUZZ_OFF = b"7", b"9"

MAX_MM = 10_000.0
MAX_DEG = 3_600.0
"""The largest single amounts the position protocol accepts."""


class LinkFault(DeviceError):
    """The robot did not acknowledge a command after one retry; a stop was sent."""


@dataclass(frozen=True)
class _Item:
    """Something from the reader thread (or an abort from another thread)."""

    kind: str  # "byte", "line", "abort"
    value: str
    at: float  # driver clock time of arrival


@dataclass(frozen=True)
class DoneReport:
    """A parsed `DONE <op> <amount> [reason]` line."""

    op: str
    amount: float
    reason: str | None = None


def parse_done(line: str) -> DoneReport | None:
    """`DONE F 250.9` -> DoneReport('F', 250.9); None for anything else."""
    parts = line.split()
    if len(parts) not in (3, 4) or parts[0] != "DONE" or parts[1] not in ("F", "B", "L", "R"):
        return None
    try:
        amount = float(parts[2])
    except ValueError:
        return None
    if not math.isfinite(amount) or amount < 0:
        return None
    return DoneReport(parts[1], amount, parts[3].lower() if len(parts) == 4 else None)


def _signed(op: str, amount: float) -> float:
    return -amount if op in ("B", "R") else amount


def _command_for(op: str, signed: float) -> Command:
    return Forward(signed) if op in ("F", "B") else Rotate(signed)


def format_position(cmd: Command) -> str:
    """The position-protocol line for a command, without the newline: `F 250`, `R 90.5`."""
    if isinstance(cmd, Forward):
        op, amount = ("F" if cmd.mm >= 0 else "B"), abs(cmd.mm)
        limit = MAX_MM
    else:
        op, amount = ("L" if cmd.deg >= 0 else "R"), abs(cmd.deg)
        limit = MAX_DEG
    if not math.isfinite(amount) or amount > limit:
        raise InputError(f"move of {amount:g} is out of range (at most {limit:g} per command)")
    text = f"{amount:.1f}".rstrip("0").rstrip(".")
    return f"{op} {text}"


class FirebirdDriver:
    """A Firebird V over a `SerialLink`, with safety rules on every move.

    - Every move waits for its acknowledgement (keypad: the echo; position: `OK`) within
      `spec.ack_timeout_s`; none: stop, one retry, then `LinkFault` (after a stop).
    - Every move has a deadline: expected duration x `deadline_margin` + `ack_timeout_s`.
    - `estop()` writes stop at once from any thread, ends a running move with
      reason `estop`, and makes further moves return reason `estopped` until `reset()`.
    - `pose` is dead-reckoned from what was executed: keypad from the measured time
      between the start and stop echoes, position from the amounts in `DONE` lines.

    Times are in the units of `clock`; when the clock runs `time_scale` times faster
    than the wall (a sped-up simulator), waits are shortened by the same factor.
    """

    def __init__(
        self,
        link: SerialLink,
        spec: RobotSpec,
        *,
        clock: Callable[[], float] = time.monotonic,
        start_pose: Pose,
        time_scale: float = 1.0,
        on_link: Callable[[str], None] | None = None,
    ) -> None:
        if spec.protocol not in ("keypad", "position"):
            raise InputError(f"unknown robot protocol {spec.protocol!r}: keypad or position")
        self.link = link
        self.spec = spec
        self._clock = clock
        self._scale = float(time_scale)
        self._on_link = on_link
        self._pose = start_pose
        self._pose_lock = threading.Lock()
        self._move_lock = threading.Lock()
        self._rx: queue.Queue[_Item] = queue.Queue()
        self._estopped = False
        self._pose_uncertain = False
        self._moving = False
        self._responsive = True
        self._last_rx = clock()
        self._closed = threading.Event()
        self._linebuf = bytearray()
        self._reader = threading.Thread(target=self._read_loop, name="firebird-rx", daemon=True)
        self._reader.start()
        self._heart: threading.Thread | None = None

    # -- public state ------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        """Dead-reckoned pose from what the robot executed (partial moves included)."""
        with self._pose_lock:
            return self._pose

    def set_pose(self, pose: Pose) -> None:
        """Replace the dead-reckoned pose (e.g. after the aerial camera located the robot)."""
        with self._pose_lock:
            self._pose = pose
            self._pose_uncertain = False

    @property
    def pose_uncertain(self) -> bool:
        """True after a link fault during a move: the robot may have moved unseen.

        Cleared by `set_pose` once the robot has been located again.
        """
        return self._pose_uncertain

    @property
    def estopped(self) -> bool:
        return self._estopped

    @property
    def moving(self) -> bool:
        return self._moving

    @property
    def link_state(self) -> str:
        """'up' when the port is open and the robot answers, else 'down'."""
        return "up" if self.link.is_up and self._responsive else "down"

    # -- time --------------------------------------------------------------------------
    def _get(self, until: float) -> _Item | None:
        """The next item, or None once the clock passes `until`."""
        left = until - self._clock()
        if left <= 0:
            try:
                return self._rx.get_nowait()
            except queue.Empty:
                return None
        try:
            return self._rx.get(timeout=left / self._scale)
        except queue.Empty:
            return None

    def _drain(self) -> None:
        """Drop stale input before a new exchange; a late DONE still counts in the pose."""
        while True:
            try:
                item = self._rx.get_nowait()
            except queue.Empty:
                return
            report = parse_done(item.value) if item.kind == "line" else None
            if report is not None:
                self._account_report(report)

    # -- reader ------------------------------------------------------------------------
    def _read_loop(self) -> None:
        keypad = self.spec.protocol == "keypad"
        while not self._closed.is_set():
            try:
                data = self.link.read_available()
            except LinkDown:
                return
            if not data:
                continue
            at = self._clock()
            self._last_rx = at
            self._set_responsive(True)
            if keypad:
                for b in data:
                    self._rx.put(_Item("byte", chr(b), at))
                continue
            self._linebuf.extend(data)
            while b"\n" in self._linebuf:
                raw, _, rest = self._linebuf.partition(b"\n")
                self._linebuf = bytearray(rest)
                text = raw.decode("ascii", errors="replace").strip()
                if text and not text.startswith("#"):
                    self._rx.put(_Item("line", text, at))
            if len(self._linebuf) > 256:
                self._linebuf.clear()  # noise without newlines: never grow unbounded

    def _set_responsive(self, value: bool) -> None:
        if value == self._responsive:
            return
        self._responsive = value
        if self._on_link is not None:
            with contextlib.suppress(Exception):
                self._on_link("up" if value else "down")

    # -- wire --------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            self.link.write(data)
        except LinkDown as exc:
            raise LinkFault(f"robot link down: {exc}") from exc

    def _stop_bytes(self) -> bytes:
        return KEY_STOP if self.spec.protocol == "keypad" else b"S\n"

    def _send_stop_quietly(self) -> None:
        with contextlib.suppress(DeviceError):
            self._write(self._stop_bytes())

    # -- stop / estop ------------------------------------------------------------------
    def stop(self) -> None:
        """Stop now; a running move returns with completed=False, reason `abort`."""
        # The abort is queued before the stop is written, so the running move sees it
        # ahead of the stop's echo or DONE, whatever the reader thread's timing.
        if self._moving:
            self._rx.put(_Item("abort", "abort", self._clock()))
        self._write(self._stop_bytes())

    def estop(self) -> None:
        """Stop at once, ahead of anything queued, and refuse moves until `reset()`.

        The stop goes straight to the wire under the link's write lock, never behind a
        move. Raises `DeviceError` if it could not be written (the flag is set anyway).
        """
        self._estopped = True
        if self._moving:
            self._rx.put(_Item("abort", "estop", self._clock()))
        self._write(self._stop_bytes())

    def reset(self) -> None:
        """Clear an e-stop."""
        self._estopped = False

    # -- moves -------------------------------------------------------------------------
    def move(self, cmd: Command) -> MoveOutcome:
        """Execute one command; returns when it completed, was stopped, or ran out of time.

        Raises `LinkFault` (a `DeviceError`) when the robot does not acknowledge after one
        retry, having sent a stop; `InputError` for an amount out of range.
        """
        amount = cmd.mm if isinstance(cmd, Forward) else cmd.deg
        if not math.isfinite(amount):
            raise InputError(f"move amount {amount} is not a number")
        if self.spec.protocol == "position":
            format_position(cmd)  # validates the range before touching the wire
        with self._move_lock:
            # `moving` is set before `estopped` is read and estop() does the reverse, so
            # an e-stop racing with the start of a move is never missed.
            self._moving = True
            try:
                if self._estopped:
                    return MoveOutcome(cmd, 0.0, False, "estopped")
                if abs(amount) < 1e-9:
                    return MoveOutcome(cmd, 0.0, True)
                if self.spec.protocol == "keypad":
                    outcome = self._move_keypad(cmd, amount)
                else:
                    outcome = self._move_position(cmd)
            except LinkFault:
                self._pose_uncertain = True
                raise
            finally:
                self._moving = False
            return outcome

    def _account(self, cmd: Command, done: float) -> None:
        """Add what was executed to the dead-reckoned pose."""
        executed = Forward(done) if isinstance(cmd, Forward) else Rotate(done)
        with self._pose_lock:
            self._pose = apply(self._pose, executed)

    # keypad ---------------------------------------------------------------------------
    def _key_for(self, cmd: Command, amount: float) -> bytes:
        if isinstance(cmd, Forward):
            return KEY_FORWARD if amount > 0 else KEY_BACK
        return KEY_LEFT if amount > 0 else KEY_RIGHT

    def _rate(self, cmd: Command) -> float:
        return self.spec.speed_mm_s if isinstance(cmd, Forward) else self.spec.spin_deg_s

    def _await_byte(self, want: str, until: float) -> tuple[float | None, str | None]:
        """Wait for the echo of `want`; returns (arrival time or None, abort reason or None)."""
        abort = None
        while True:
            item = self._get(until)
            if item is None:
                return None, abort
            if item.kind == "abort":
                abort = abort or item.value
                # A stop was written by stop()/estop(); its echo ends the wait as well.
                if want != KEY_STOP.decode():
                    return None, abort
            elif item.kind == "byte" and item.value == want:
                return item.at, abort

    def _keypad_stop(self) -> float | None:
        """Send stop until echoed (one retry); the echo's arrival time, or None."""
        for _attempt in range(2):
            try:
                self._write(KEY_STOP)
            except LinkFault:
                return None  # the caller accounts the time driven and reports the fault
            at = self._await_stop_echo(self._clock() + self.spec.ack_timeout_s)
            if at is not None:
                return at
        return None

    def _await_stop_echo(self, until: float) -> float | None:
        while True:
            item = self._get(until)
            if item is None:
                return None
            if item.kind == "byte" and item.value == KEY_STOP.decode():
                return item.at

    def _move_keypad(self, cmd: Command, amount: float) -> MoveOutcome:
        key = self._key_for(cmd, amount)
        sign = 1.0 if amount > 0 else -1.0
        rate = self._rate(cmd)
        duration = abs(amount) / rate
        self._drain()
        started: float | None = None
        abort: str | None = None
        for attempt in range(2):
            self._write(key)
            started, abort = self._await_byte(key.decode(), self._clock() + self.spec.ack_timeout_s)
            if started is not None or abort is not None:
                break
            # No echo: the robot may be moving deaf or not at all. Stop it, then retry once.
            self._send_stop_quietly()
            if attempt == 0:
                self._await_stop_echo(self._clock() + self.spec.ack_timeout_s)
                self._drain()
        if started is None and abort is None:
            raise LinkFault(
                f"robot did not echo {key.decode()!r} after a retry; stop sent (link fault)"
            )
        if started is None:
            # Aborted before it was seen to start: it may still have started; the stop
            # written by stop()/estop() is echoed after the key's echo if it did.
            started = self._started_before_stop()
            if started is None:
                return MoveOutcome(cmd, 0.0, False, abort)
            stopped = self._await_stop_echo(self._clock() + self.spec.ack_timeout_s)
            return self._keypad_outcome(cmd, sign, rate, started, stopped, abort)
        # Moving: wait out the timed duration unless aborted.
        end = started + duration
        reason = abort
        stopped: float | None = None
        while reason is None:
            item = self._get(end)
            if item is None:
                break
            if item.kind == "abort":
                reason = item.value
            elif item.kind == "byte" and item.value == KEY_STOP.decode():
                # Somebody else stopped it (another program on the port, a human).
                stopped, reason = item.at, "abort"
        if stopped is not None:
            pass
        elif reason is None:
            stopped = self._keypad_stop()
        else:
            # stop()/estop() already wrote the stop; wait for its echo, retry once.
            stopped = self._await_stop_echo(self._clock() + self.spec.ack_timeout_s)
            if stopped is None:
                stopped = self._keypad_stop()
        return self._keypad_outcome(cmd, sign, rate, started, stopped, reason)

    def _started_before_stop(self) -> float | None:
        """After an early abort: the key's echo time if it arrives before the stop's echo."""
        until = self._clock() + self.spec.ack_timeout_s
        while True:
            item = self._get(until)
            if item is None or (item.kind == "byte" and item.value == KEY_STOP.decode()):
                return None
            if item.kind == "byte" and item.value in "8246":
                return item.at

    def _keypad_outcome(
        self,
        cmd: Command,
        sign: float,
        rate: float,
        started: float,
        stopped: float | None,
        reason: str | None,
    ) -> MoveOutcome:
        if stopped is None:
            # The robot may still be moving and nothing we send gets through.
            moved = (self._clock() - started) * rate * sign
            self._account(cmd, moved)
            raise LinkFault("robot did not echo stop after a retry (link fault); it may be moving")
        done = (stopped - started) * rate * sign
        self._account(cmd, done)
        return MoveOutcome(cmd, done, reason is None, reason)

    # position -------------------------------------------------------------------------
    def _await_line(
        self, accept: Callable[[str], bool], until: float
    ) -> tuple[str | None, str | None]:
        """The first line `accept`s, or None at `until`; also any abort seen meanwhile.

        DONE lines seen while waiting for something else are still accounted in the pose.
        """
        abort = None
        while True:
            item = self._get(until)
            if item is None:
                return None, abort
            if item.kind == "abort":
                abort = abort or item.value
                continue
            if item.kind == "line" and accept(item.value):
                return item.value, abort
            report = parse_done(item.value) if item.kind == "line" else None
            if report is not None:
                self._account_report(report)

    def _account_report(self, report: DoneReport) -> None:
        signed = _signed(report.op, report.amount)
        self._account(_command_for(report.op, signed), signed)

    def _position_stop(self) -> DoneReport | None:
        """Send S until a DONE comes back (one retry); the DONE, or None."""
        for _attempt in range(2):
            self._write(b"S\n")
            line, _ = self._await_line(
                lambda s: s.startswith("DONE"), self._clock() + self.spec.ack_timeout_s
            )
            if line is not None:
                return parse_done(line)
        return None

    def _move_position(self, cmd: Command) -> MoveOutcome:
        text = format_position(cmd)
        op = text.split()[0]
        amount = abs(cmd.mm if isinstance(cmd, Forward) else cmd.deg)
        duration = amount / self._rate(cmd)
        deadline_span = duration * self.spec.deadline_margin + self.spec.ack_timeout_s
        self._drain()
        reply: str | None = None
        abort: str | None = None
        for attempt in range(2):
            self._write(text.encode("ascii") + b"\n")
            reply, abort = self._await_line(
                lambda s: s == "OK" or s.startswith("ERR"),
                self._clock() + self.spec.ack_timeout_s,
            )
            if reply is not None or abort is not None:
                break
            # No OK: stop whatever it may be doing; a DONE of a deaf start is accounted.
            self._send_stop_quietly()
            if attempt == 0:
                self._await_line(
                    lambda s: s.startswith("DONE"), self._clock() + self.spec.ack_timeout_s
                )
        if reply is None and abort is None:
            raise LinkFault(f"robot did not acknowledge {text!r} after a retry; stop sent")
        if reply is None:
            return self._aborted_before_ack(cmd, op, abort or "abort")
        if reply.startswith("ERR"):
            raise DeviceError(f"robot refused {text!r}: {reply[3:].strip() or 'error'}")
        deadline = self._clock() + deadline_span
        reason = abort
        done_line: str | None = None
        while reason is None:
            done_line, reason = self._await_line(lambda s: s.startswith("DONE"), deadline)
            if done_line is not None or reason is not None:
                break
            reason = "timeout"
        report = parse_done(done_line) if done_line else None
        if report is None:
            # Aborted (a stop is on the wire already) or past the deadline (send it now).
            if reason == "timeout":
                report = self._position_stop()
            else:
                line, _ = self._await_line(
                    lambda s: s.startswith("DONE"), self._clock() + self.spec.ack_timeout_s
                )
                report = parse_done(line) if line else self._position_stop()
            if report is None:
                raise LinkFault(f"robot did not report after stop during {text!r} (link fault)")
        if report.op != op:
            self._account_report(report)
            raise DeviceError(f"robot reported DONE {report.op} during {text!r}")
        self._account_report(report)
        signed = _signed(report.op, report.amount)
        if reason is None and report.reason is not None:
            reason = "abort" if report.reason == "stopped" else report.reason
        resolution = self.spec.mm_per_pulse if op in ("F", "B") else self.spec.deg_per_pulse
        if reason is None and report.amount < amount - max(2 * resolution, 0.02 * amount):
            # Finished on its own but short: it heard a garbled amount, or gave up.
            reason = "short"
        return MoveOutcome(cmd, signed, reason is None, reason)

    def _aborted_before_ack(self, cmd: Command, op: str, reason: str) -> MoveOutcome:
        """Stopped before the OK came: the robot reports a DONE only if it had started."""
        until = self._clock() + self.spec.ack_timeout_s
        while True:
            line, _ = self._await_line(lambda s: s.startswith("DONE"), until)
            report = parse_done(line) if line else None
            if line is None:
                return MoveOutcome(cmd, 0.0, False, reason)
            if report is not None:
                self._account_report(report)
                if report.op == op:
                    return MoveOutcome(cmd, _signed(report.op, report.amount), False, reason)

    # -- ping, battery, buzzer, heartbeat -----------------------------------------------
    def ping(self) -> bool:
        """True when the robot answers (keypad: echoes a stop byte; position: PONG)."""
        with self._move_lock:
            return self._ping_locked()

    def _ping_locked(self) -> bool:
        self._drain()
        try:
            if self.spec.protocol == "keypad":
                # Stop is the one byte that is harmless in every keypad firmware variant.
                self._write(KEY_STOP)
                ok = self._await_stop_echo(self._clock() + self.spec.ack_timeout_s) is not None
            else:
                self._write(b"PING\n")
                line, _ = self._await_line(
                    lambda s: s == "PONG", self._clock() + self.spec.ack_timeout_s
                )
                ok = line is not None
        except LinkFault:
            ok = False
        self._set_responsive(ok)
        return ok

    def battery_v(self) -> float | None:
        """Battery volts (position protocol `BATT?`), None when the robot cannot tell."""
        if self.spec.protocol != "position":
            return None
        with self._move_lock:
            self._drain()
            try:
                self._write(b"BATT?\n")
            except LinkFault:
                return None
            line, _ = self._await_line(
                lambda s: s.startswith("BATT "), self._clock() + self.spec.ack_timeout_s
            )
        if line is None:
            return None
        try:
            return float(line.split()[1])
        except (IndexError, ValueError):
            return None

    def buzz(self, seconds: float = 0.3) -> bool:
        """Sound the buzzer briefly; True when the robot acknowledged."""
        with self._move_lock:
            self._drain()
            if self.spec.protocol == "keypad":
                self._write(KEY_BUZZ_ON)
                on = self._await_byte(KEY_BUZZ_ON.decode(), self._clock() + self.spec.ack_timeout_s)
                self._closed.wait(seconds / self._scale)  # let it sound
                self._write(KEY_BUZZ_OFF)
                off = self._await_byte(
                    KEY_BUZZ_OFF.decode(), self._clock() + self.spec.ack_timeout_s
                )
                return on[0] is not None and off[0] is not None
            self._write(f"BUZZ {round(seconds * 1000)}\n".encode("ascii"))
            line, _ = self._await_line(
                lambda s: s == "OK" or s.startswith("ERR"),
                self._clock() + self.spec.ack_timeout_s,
            )
            return line == "OK"

    def heartbeat(self) -> bool:
        """Ping when idle and nothing was heard for `heartbeat_s`; True while the robot answers.

        Call it periodically (or use `start_heartbeat`). A move in progress is its own
        proof of life, so the heartbeat never waits for one.
        """
        if not self.link.is_up and not self._move_lock.locked():
            # Let the link try to reconnect; reads happen in the reader thread.
            self._set_responsive(False)
        if self._clock() - self._last_rx < self.spec.heartbeat_s:
            return self._responsive
        if not self._move_lock.acquire(blocking=False):
            return self._responsive
        try:
            return self._ping_locked()
        finally:
            self._move_lock.release()

    def start_heartbeat(self) -> None:
        """Run `heartbeat()` in a daemon thread until `close()`."""
        if self._heart is not None:
            return

        def beat() -> None:
            period = max(0.01, self.spec.heartbeat_s / 4.0 / self._scale)
            while not self._closed.wait(period):
                with contextlib.suppress(DeviceError):
                    self.heartbeat()

        self._heart = threading.Thread(target=beat, name="firebird-heartbeat", daemon=True)
        self._heart.start()

    def close(self) -> None:
        """Stop the reader and heartbeat threads and close the link (the robot is not stopped)."""
        self._closed.set()
        self.link.close()
        self._reader.join(timeout=2.0)
        if self._heart is not None:
            self._heart.join(timeout=2.0)

    def __enter__(self) -> FirebirdDriver:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class AsyncFirebird:
    """`core.devices.RobotLink` over a `FirebirdDriver`.

    Moves run one at a time in a dedicated worker thread; stop and e-stop run in other
    threads at once and never wait for the running move.
    """

    def __init__(self, driver: FirebirdDriver) -> None:
        self.driver = driver
        self._mover = ThreadPoolExecutor(max_workers=1, thread_name_prefix="firebird-move")

    async def move(self, command: Command) -> MoveOutcome:
        """Execute one command in the mover thread.

        Cancelling the awaiting task stops the robot (the thread's move then ends with
        reason `abort`); it never leaves the robot driving unattended.
        """
        loop = asyncio.get_running_loop()
        future = loop.run_in_executor(self._mover, self.driver.move, command)
        try:
            return await asyncio.shield(future)
        except asyncio.CancelledError:
            loop.run_in_executor(None, self._stop_quietly)
            raise

    def _stop_quietly(self) -> None:
        with contextlib.suppress(DeviceError):
            self.driver.stop()

    async def stop(self) -> None:
        await asyncio.to_thread(self.driver.stop)

    async def estop(self) -> None:
        await asyncio.to_thread(self.driver.estop)

    async def reset(self) -> None:
        self.driver.reset()

    async def ping(self) -> bool:
        return await asyncio.to_thread(self.driver.ping)

    async def battery_v(self) -> float | None:
        return await asyncio.to_thread(self.driver.battery_v)

    async def heartbeat(self) -> bool:
        return await asyncio.to_thread(self.driver.heartbeat)

    @property
    def pose(self) -> Pose:
        return self.driver.pose

    @property
    def estopped(self) -> bool:
        return self.driver.estopped

    async def close(self) -> None:
        await asyncio.to_thread(self.driver.close)
        self._mover.shutdown(wait=False, cancel_futures=True)
