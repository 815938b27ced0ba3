"""The Firebird twin's firmware, spoken to byte by byte as docs/robot.md specifies."""

from __future__ import annotations

import os
import time

import pytest
from waiting import WAIT_S, wait_for

from core.errors import DeviceError
from core.grid import Pose
from core.robot import RobotSpec
from hardware.serialport import SerialLink, open_serial
from hardware.sim.firebird_twin import FirebirdTwin

SCALE = 20.0


def read_lines(port, n: int, timeout_s: float = 2.0) -> list[str]:
    out: list[str] = []
    buf = b""
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        buf += port.read(64)
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            out.append(line.decode())
    return out


@pytest.fixture
def position():
    spec = RobotSpec(protocol="position")
    twin = FirebirdTwin("position", spec=spec, speed_scale=SCALE, battery_v=11.5)
    with twin, open_serial(twin.port, timeout_s=0.05) as port:
        yield twin, port


def test_position_replies(position):
    _, port = position
    port.write(b"PING\n")
    assert read_lines(port, 1) == ["PONG"]
    port.write(b"BATT?\r\n")  # CRLF accepted
    assert read_lines(port, 1) == ["BATT 11.50"]
    port.write(b"\n\nF 10\n")  # empty lines ignored
    # 10 mm: round(10 / 5.338) = 2 pulses = 10.676 mm, reported with one decimal.
    assert read_lines(port, 2) == ["OK", "DONE F 10.7"]
    for line, reply in [
        (b"F abc\n", "ERR syntax"),
        (b"F 0\n", "ERR range"),
        (b"L 4000\n", "ERR range"),
        (b"f 10\n", "ERR unknown"),  # case-sensitive
        (b"JUMP\n", "ERR unknown"),
        (b"F " + b"1" * 80 + b"\n", "ERR syntax"),
        (b"BUZZ x\n", "ERR syntax"),
        (b"BUZZ 100\n", "OK"),
        (b"S\n", "OK"),  # idle: OK only, no DONE
    ]:
        port.write(line)
        got = read_lines(port, 1)
        # `ERR <reason>` may carry free text after the reason word.
        assert len(got) == 1 and got[0].split()[:2] == reply.split(), (line, got)
    assert read_lines(port, 1, timeout_s=0.2) == []


def test_position_busy_and_stop(position):
    twin, port = position
    port.write(b"F 1000\n")
    assert read_lines(port, 1) == ["OK"]
    port.write(b"L 90\n")
    assert read_lines(port, 1) == ["ERR busy"]
    port.write(b"S\n")
    ok, done = read_lines(port, 2)
    assert ok == "OK"
    op, amount, tag = done.split()[1:]
    assert (op, tag) == ("F", "STOPPED")
    pulses = float(amount) / 5.338
    assert abs(pulses - round(pulses)) < 0.02  # whole pulses
    assert 0 < float(amount) < 1000
    assert float(amount) == pytest.approx(twin.true_pose.x_mm, abs=5.4)


def test_keypad_echoes_every_byte_and_moves_until_stopped():
    spec = RobotSpec(protocol="keypad", speed_mm_s=200.0)
    twin = FirebirdTwin("keypad", spec=spec, speed_scale=SCALE, start_pose=Pose(0, 0, 90))
    with twin, open_serial(twin.port, timeout_s=0.5) as port:
        port.write(b"x")
        assert port.read(1) == b"x"  # unknown bytes are echoed and ignored
        assert twin.moving is None
        port.write(b"8")
        assert port.read(1) == b"8"
        wait_for(lambda: twin.true_pose.y_mm < -150, 3.0)  # keeps going by itself
        assert twin.moving == "F"
        port.write(b"5")
        assert port.read(1) == b"5"
        assert twin.moving is None
        pose = twin.true_pose
        # Heading 90 drives towards -y (up the screen), straight.
        assert abs(pose.x_mm) < 1e-6 and pose.heading_deg == 90
        y_stopped = pose.y_mm
        port.write(b"4")
        assert port.read(1) == b"4"
        wait_for(lambda: twin.true_pose.heading_deg > 120, 3.0)  # spin left: CCW
        port.write(b"5")
        assert port.read(1) == b"5"
        assert twin.true_pose.y_mm == y_stopped  # spinning in place
        port.write(b"7")
        assert port.read(1) == b"7" and twin.buzzer
        port.write(b"9")
        assert port.read(1) == b"9" and not twin.buzzer


def test_unplug_replug_keeps_the_path():
    # The position firmware, because only the twin can answer PING: a raw pty echoes nothing
    # by itself, but a keypad byte's echo could come from a cooked pty's line discipline.
    twin = FirebirdTwin("position", speed_scale=SCALE)
    path = twin.port
    with twin, SerialLink(path, timeout_s=0.05, backoff=(0.02, 0.05)) as link:

        def pong() -> bool:
            """PING over the link (reopened when down) and see the twin's PONG come back."""
            try:
                link.write(b"PING\n")
            except DeviceError:
                return False
            reply = b""
            end = time.monotonic() + 0.5
            while b"\n" not in reply and time.monotonic() < end:
                reply += link.read(64)
            return reply == b"PONG\n"

        assert pong()
        twin.unplug()
        assert not twin.plugged and twin.device is None
        assert not os.path.lexists(path)  # gone, as a pulled adapter's by-id link is
        assert not pong() and not link.is_up
        twin.replug()
        assert twin.plugged and twin.port == path
        assert os.path.realpath(path) == twin.device  # the same path names the new pty
        wait_for(pong, WAIT_S, "a PONG over the reopened path")  # the twin answers there again
        assert link.is_up
    events = [e.what for e in twin.events()]
    assert events.count("rx PING") >= 2
    assert "rx PING" in events[events.index("replug") :]
