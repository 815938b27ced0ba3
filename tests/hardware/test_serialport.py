"""hardware.serialport over real ptys, a real TCP socket and pyserial's loop:// handler."""

from __future__ import annotations

import contextlib
import errno
import itertools
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
import serial
from serial.tools.list_ports_common import ListPortInfo
from waiting import wait_for

from hardware.serialport import (
    LinkDown,
    PortError,
    SerialLink,
    _port_error,
    list_ports,
    open_serial,
)
from hardware.sim.firebird_twin import FirebirdTwin

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def pty_pair():
    """A raw pty: (master fd the test plays the device on, slave path the code opens)."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        with contextlib.suppress(OSError):
            os.close(fd)


def read_exactly(fd: int, n: int, timeout_s: float = 2.0) -> bytes:
    """Read n bytes from a raw fd, bounded in time."""
    import select

    out = b""
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], max(0.0, end - time.monotonic()))
        if ready:
            out += os.read(fd, n - len(out))
    return out


# -- open_serial -----------------------------------------------------------------------


def test_open_serial_round_trip_with_timeouts(pty_pair):
    master, path = pty_pair
    port = open_serial(path, baudrate=9600, timeout_s=0.05)
    try:
        assert port.timeout == 0.05
        assert port.write_timeout is not None
        assert port.baudrate == 9600
        port.write(b"PING\n")
        assert read_exactly(master, 5) == b"PING\n"
        os.write(master, b"PONG\n")
        assert port.read(5) == b"PONG\n"
        # Nothing to read: returns after the timeout instead of blocking.
        t0 = time.monotonic()
        assert port.read(1) == b""
        assert time.monotonic() - t0 < 1.0
    finally:
        port.close()


def test_missing_port_is_a_one_line_port_error(tmp_path):
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(PortError) as info:
        open_serial(missing)
    message = str(info.value)
    assert missing in message and "no such serial port" in message
    assert "\n" not in message


def test_busy_port_is_reported(pty_pair):
    _, path = pty_pair
    first = open_serial(path)
    try:
        with pytest.raises(PortError, match="busy"):
            open_serial(path)
    finally:
        first.close()
    # Released on close: it opens again.
    open_serial(path).close()


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1)")
def test_permission_denied_names_the_dialout_group(pty_pair):
    """A real EACCES: a user namespace without privileges over a mode-000 device node."""
    _, path = pty_pair
    os.chmod(path, 0o000)
    code = (
        "import sys\n"
        f"sys.path.insert(0, {str(REPO)!r})\n"
        "from hardware.serialport import open_serial, PortError\n"
        "try:\n"
        f"    open_serial({path!r})\n"
        "except PortError as e:\n"
        "    print(e)\n"
    )
    result = subprocess.run(
        ["unshare", "-U", sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    if result.returncode != 0 and "unshare" in result.stderr:
        pytest.skip(f"user namespaces not available: {result.stderr.strip()}")
    assert "permission denied" in result.stdout
    assert "'dialout' group" in result.stdout


@pytest.mark.parametrize(
    ("code", "words"),
    [
        (errno.ENOENT, "no such serial port"),
        (errno.EACCES, "'dialout' group"),
        (errno.EPERM, "'dialout' group"),
        (errno.EBUSY, "busy"),
        (errno.EWOULDBLOCK, "busy"),
    ],
)
def test_errno_to_message(code, words):
    # pyserial wraps the OSError the same way: SerialException(errno, text).
    exc = serial.SerialException(code, f"could not open port /dev/ttyX: [Errno {code}]")
    message = str(_port_error("/dev/ttyX", exc))
    assert words in message and message.startswith("/dev/ttyX: ")


def test_bad_url_is_a_port_error():
    with pytest.raises(PortError, match="nosuch://x"):
        open_serial("nosuch://x")
    with pytest.raises(PortError, match="no serial port given"):
        open_serial("")


def test_loop_url_round_trip():
    port = open_serial("loop://", timeout_s=0.05)
    try:
        port.write(b"8")
        assert port.read(1) == b"8"
    finally:
        port.close()


def test_socket_url_round_trip_and_refused():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    host, tcp_port = server.getsockname()

    def echo_once() -> None:
        conn, _ = server.accept()
        with conn:
            conn.sendall(conn.recv(16).upper())

    t = threading.Thread(target=echo_once, daemon=True)
    t.start()
    port = open_serial(f"socket://{host}:{tcp_port}", timeout_s=1.0)
    try:
        port.write(b"pong")
        assert port.read(4) == b"PONG"
    finally:
        port.close()
        t.join(2)
        server.close()
    with pytest.raises(PortError, match="cannot open serial port"):
        open_serial(f"socket://{host}:{tcp_port}")


# -- list_ports ------------------------------------------------------------------------


def test_list_ports_flags_xbee_adapters_first():
    ftdi = ListPortInfo("/dev/ttyUSB1", skip_link_detection=True)
    ftdi.vid, ftdi.pid, ftdi.description = 0x0403, 0x6015, "FT231X USB UART"
    ftdi.hwid = "USB VID:PID=0403:6015 SER=DN01ABCD"
    plain = ListPortInfo("/dev/ttyS0", skip_link_detection=True)
    acm = ListPortInfo("/dev/ttyACM0", skip_link_detection=True)
    acm.vid, acm.pid, acm.description = 0x2341, 0x0043, "Arduino Uno"
    ports = list_ports(lambda: [plain, acm, ftdi])
    assert [p.device for p in ports] == ["/dev/ttyUSB1", "/dev/ttyACM0", "/dev/ttyS0"]
    assert [p.likely_xbee for p in ports] == [True, False, False]
    assert ports[0].vid == 0x0403 and "FT231X" in ports[0].description
    assert ports[2].description == ""  # pyserial's "n/a" is not a description


def test_list_ports_on_this_machine_returns_port_infos():
    for info in list_ports():
        assert info.device.startswith("/dev/") or info.device.upper().startswith("COM")


# -- SerialLink ------------------------------------------------------------------------


def test_link_reports_down_on_unplug_and_up_on_replug():
    states: list[str] = []
    with FirebirdTwin("keypad") as twin:
        link = SerialLink(twin.port, timeout_s=0.02, on_state=states.append, backoff=(0.01, 0.05))
        try:
            assert states == ["up"]
            link.write(b"5")
            wait_for(lambda: link.read_available() == b"5", 3.0)
            twin.unplug()
            wait_for(lambda: (link.read(1), link.state)[1] == "down", 3.0)
            assert states == ["up", "down"]
            with pytest.raises(LinkDown):
                link.write(b"5")
            twin.replug()
            wait_for(lambda: (link.read(1), link.state)[1] == "up", 3.0)
            assert states == ["up", "down", "up"]
            link.write(b"5")
            wait_for(lambda: link.read_available() == b"5", 3.0)
        finally:
            link.close()
    assert states[-1] == "closed"


class _ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_reconnect_backoff_doubles_up_to_the_cap(pty_pair):
    """The retry schedule, on a manual clock; the opener is a seam that fails on purpose."""
    _, path = pty_pair
    clock = _ManualClock()
    attempts: list[float] = []
    available = {"ok": True}

    def opener(url: str, baud: int, timeout: float):
        attempts.append(clock.t)
        if not available["ok"]:
            raise PortError(f"{url}: no such serial port")
        return open_serial(url, baud, timeout)

    link = SerialLink(path, timeout_s=0.001, backoff=(0.2, 1.0), clock=clock, opener=opener)
    try:
        available["ok"] = False
        link._lost(link._port, OSError(errno.EIO, "unplugged"))  # as a failed read does
        assert link.state == "down"
        # Step the clock in small increments and record when the opener is called.
        while clock.t < 4.0:
            link.read(1)
            clock.t = round(clock.t + 0.05, 2)
        gaps = [round(b - a, 2) for a, b in itertools.pairwise(attempts[1:])]
        assert attempts[1] == pytest.approx(0.2, abs=0.051)
        assert gaps[:3] == [
            pytest.approx(0.2, abs=0.051),
            pytest.approx(0.4, abs=0.051),
            pytest.approx(0.8, abs=0.051),
        ]
        assert all(g == pytest.approx(1.0, abs=0.051) for g in gaps[3:])
        available["ok"] = True
        clock.t += 1.0
        link.read(1)
        assert link.state == "up"
    finally:
        link.close()


def test_concurrent_writes_are_never_interleaved(pty_pair):
    master, path = pty_pair
    link = SerialLink(path, timeout_s=0.05)
    chunks = {name: name.encode() * 200 for name in ("A", "B", "C")}
    received = bytearray()
    done = threading.Event()

    def drain() -> None:
        while not done.is_set() or len(received) < 3 * 200 * 20:
            data = read_exactly(master, 4096, timeout_s=0.05)
            received.extend(data)
            if not data and done.is_set():
                return

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    writers = [
        threading.Thread(target=lambda c=c: [link.write(c) for _ in range(20)])
        for c in chunks.values()
    ]
    for w in writers:
        w.start()
    for w in writers:
        w.join(10)
    done.set()
    reader.join(10)
    link.close()
    assert len(received) == 3 * 200 * 20
    # Every 200-byte write arrives whole: the stream splits into runs of exact multiples.
    runs = []
    i = 0
    while i < len(received):
        j = i
        while j < len(received) and received[j] == received[i]:
            j += 1
        runs.append(j - i)
        i = j
    assert all(r % 200 == 0 for r in runs)


def test_close_wakes_a_blocked_reader(pty_pair):
    _, path = pty_pair
    link = SerialLink(path, timeout_s=30.0)
    result: list[object] = []

    def reader() -> None:
        try:
            result.append(link.read(1))
        except LinkDown as exc:
            result.append(exc)

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    time.sleep(0.05)  # let it block inside select(); nothing to inject a clock into here
    t0 = time.monotonic()
    link.close()
    t.join(5)
    assert not t.is_alive()
    assert time.monotonic() - t0 < 2.0
    with pytest.raises(LinkDown):
        link.read(1)


def test_lazy_link_connects_when_the_device_appears(tmp_path):
    path = str(tmp_path / "robot")
    states: list[str] = []
    link = SerialLink(
        path, timeout_s=0.01, on_state=states.append, connect=False, backoff=(0.01, 0.02)
    )
    try:
        assert link.state == "down"
        assert link.read(1) == b""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.symlink(os.ttyname(slave), path)
        wait_for(lambda: (link.read(1), link.state)[1] == "up", 3.0)
        assert states == ["up"]
        os.close(master)
        os.close(slave)
    finally:
        link.close()
