"""Processes for the hang-up tests: a Firebird twin in the test, fieldwatch in children.

The robot is a `FirebirdTwin` on a pty in the test process (its `events()` are the ground
truth of what the robot heard); `fieldwatch serve` and `fieldwatch console` run as child
processes with the twin's pty as their "real" robot port and every other device simulated.
The console gets a pseudo-terminal of its own as its controlling terminal, so closing the
terminal's master side is a real hang-up, as when an SSH session drops.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from waiting import WAIT_S

from core.config import load_config
from hardware.sim.firebird_twin import FirebirdTwin, TwinEvent

ROOT = Path(__file__).resolve().parents[2]
STOP_RX = {"keypad": "rx 5", "position": "rx S"}
"""What the twin logs when it hears the protocol's stop."""

# The robot is slow in these tests (a 90 degree turn takes 10 s): a move started is still
# under way when the signal comes, whatever the machine's load.
SLOW_ROBOT = "speed_mm_s = 20.0\nspin_deg_s = 9.0\n"


def is_motion(event: TwinEvent, protocol: str) -> bool:
    """True for a motion command the robot heard."""
    parts = event.what.split()
    if len(parts) < 2 or parts[0] != "rx":
        return False
    if protocol == "keypad":
        return parts[1] in ("8", "2", "4", "6")
    return parts[1] in ("F", "B", "L", "R")


def short_dir() -> Iterator[Path]:
    """A short temporary directory (Unix socket paths are limited to about 100 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="fw-hup-"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def write_config(directory: Path, robot_port: str, protocol: str) -> Path:
    """A configuration with the robot on `robot_port`, every other device simulated, its
    control socket and data directory in `directory`."""
    sensors = "".join(
        f'[[sensors]]\nsubfield = "S{k}"\nnode = "0013A20041A7000{k}"\n' for k in range(1, 6)
    )
    path = directory / "fieldwatch.toml"
    path.write_text(
        f"""
[field]
camera = "sim"
dock_mm = [1000.0, 1450.0]

[robot]
port = "{robot_port}"
protocol = "{protocol}"
{SLOW_ROBOT}
[network]
port = "sim"

[camera]
source = "sim"

[dispatch]
auto = false

[storage]
data_dir = "{directory / "data"}"

[service]
socket = "{directory / "fw.sock"}"

{sensors}
"""
    )
    return path


def make_twin(directory: Path, protocol: str) -> tuple[FirebirdTwin, Path]:
    """A started twin speaking `protocol` with the config's robot spec, and that config."""
    probe = write_config(directory, "/dev/null", protocol)
    spec = load_config(probe).robot.spec
    twin = FirebirdTwin(protocol, spec=spec).start()  # type: ignore[arg-type]
    return twin, write_config(directory, twin.port, protocol)


def child_env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color"}
    env.pop("NOTIFY_SOCKET", None)
    return env


def kill_quietly(pid: int, timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL: a process the test started must not outlive it."""
    for sig, wait in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:  # not our child: is it still there?
                done = 0 if alive(pid) else pid
            if done:
                return
            time.sleep(0.05)


def service_pid(sock: Path) -> int:
    """The pid of the process listening on `sock` (the kernel's peer credentials)."""
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(str(sock))
        creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    finally:
        conn.close()
    pid, _, _ = struct.unpack("3i", creds)
    return pid


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie child of ours counts as gone.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


class Serve:
    """`fieldwatch serve --config F` as a child process, its log in a file."""

    def __init__(self, config: Path, log: Path) -> None:
        self.log = log
        with open(log, "ab") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "console", "serve", "--config", str(config)],
                cwd=ROOT,
                env=child_env(),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=out,
            )

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def close(self) -> None:
        if self.process.poll() is None:
            kill_quietly(self.process.pid)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(5)


class Command:
    """A control-socket client for the test: send commands, read lines in a thread."""

    def __init__(self, sock: Path, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                conn.connect(str(sock))
                break
            except OSError:
                conn.close()
                if time.monotonic() > deadline:
                    raise AssertionError(f"no service on {sock} within {timeout_s:g} s") from None
                time.sleep(0.1)
        self.conn = conn
        self.file = conn.makefile("rwb")
        self.first = self.file.readline()
        self.lines: list[bytes] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            for line in self.file:
                self.lines.append(line)

    def send(self, line: bytes) -> None:
        self.file.write(line + b"\n")
        self.file.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.shutdown(socket.SHUT_RDWR)
        self.conn.close()


# The child becomes its session's leader (start_new_session), then takes its stdin, the
# pty's slave, as its controlling terminal: a hang-up on the pty then reaches it.
_CTTY = (
    "import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
    "os.execv(sys.executable, [sys.executable] + sys.argv[1:])"
)


class PtyConsole:
    """`fieldwatch console ...` on a pseudo-terminal that is its controlling terminal."""

    def __init__(self, args: list[str], size: tuple[int, int] = (100, 30)) -> None:
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("4H", size[1], size[0], 0, 0))
        self.master: int | None = master
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", _CTTY, "-m", "console", *args],
                cwd=ROOT,
                env=child_env(),
                stdin=slave,
                stdout=slave,
                stderr=slave,
                start_new_session=True,
            )
        finally:
            os.close(slave)
        self.pid = self.process.pid
        self._out = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # Drain the terminal all the time: a full pty would block the console's writes.
        while not self._stop.is_set():
            master = self.master
            if master is None:
                return
            try:
                ready, _, _ = select.select([master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(master, 1 << 16)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                if len(self._out) < 16 << 20:
                    self._out += data

    def output(self) -> bytes:
        with self._lock:
            return bytes(self._out)

    def started(self) -> bool:
        """The TUI has taken the terminal (it switched to the alternate screen)."""
        return b"\x1b[?1049h" in self.output()

    def send(self, keys: bytes) -> None:
        if self.master is not None:
            with contextlib.suppress(OSError):
                os.write(self.master, keys)

    def hang_up(self) -> None:
        """Close the terminal's master side: the kernel hangs up the console's session."""
        self._stop.set()
        self._reader.join(timeout=2.0)
        master, self.master = self.master, None
        if master is not None:
            os.close(master)

    def signal(self, sig: int) -> None:
        os.kill(self.pid, sig)

    def wait(self, timeout_s: float) -> int:
        return self.process.wait(timeout_s)

    def close(self) -> None:
        if self.process.poll() is None:
            kill_quietly(self.pid)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(5)
        self._stop.set()
        self._reader.join(timeout=2.0)
        if self.master is not None:
            with contextlib.suppress(OSError):
                os.close(self.master)
            self.master = None


def start_moving(twin: FirebirdTwin, poke: Callable[[], None], timeout_s: float = WAIT_S) -> None:
    """Call `poke` (a key press, a command) every 0.7 s until the twin moves.

    The bound is the tests' generous one: it covers a loaded machine starting the service's
    engine and planning the trip, which is not what these tests prove."""
    deadline = time.monotonic() + timeout_s
    while twin.moving is None:
        if time.monotonic() > deadline:
            raise AssertionError(f"the robot did not start moving within {timeout_s:g} s")
        poke()
        until = time.monotonic() + 0.7
        while twin.moving is None and time.monotonic() < until:
            time.sleep(0.02)


def check_stopped_before_exit(
    twin: FirebirdTwin, protocol: str, since: int, ended_sim_s: float
) -> None:
    """After event `since` (the signal), the robot heard a stop before the process ended,
    no motion command after it, and stands still."""
    events = twin.events()[since:]
    stops = [e for e in events if e.what == STOP_RX[protocol]]
    assert stops, f"no stop after the signal; the robot heard {[e.what for e in events]}"
    assert stops[0].sim_s <= ended_sim_s, "the stop came only after the process had ended"
    first = events.index(stops[0])
    assert not any(is_motion(e, protocol) for e in events[first:]), [e.what for e in events]
    assert twin.moving is None
    before = twin.true_pose
    time.sleep(0.3)
    after = twin.true_pose
    assert twin.moving is None
    assert abs(after.x_mm - before.x_mm) + abs(after.y_mm - before.y_mm) < 0.5
    assert abs(after.heading_deg - before.heading_deg) < 0.5
