"""`fieldwatch console --config F` with a real robot is a client of a service, so losing the
terminal (an SSH session) never stops the monitoring or the robot.

The robot is a Firebird twin in this process on a pty the configuration names as a real
port; the console runs on a pseudo-terminal that is its controlling terminal. With no
service on the configuration's socket the console starts one, detached, and attaches;
with one running it attaches to that. Either way a hang-up ends the console only.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from hangup_helpers import (
    STOP_RX,
    Command,
    PtyConsole,
    Serve,
    alive,
    is_motion,
    kill_quietly,
    make_twin,
    service_pid,
    short_dir,
    start_moving,
)
from waiting import wait_for

from console.spawn import service_answers
from hardware.sim.firebird_twin import FirebirdTwin

pytestmark = pytest.mark.timeout(120)
WAIT_S = 25.0


@pytest.fixture
def work() -> Iterator[Path]:
    yield from short_dir()


@pytest.fixture
def robot(work: Path) -> Iterator[tuple[FirebirdTwin, Path]]:
    twin, config = make_twin(work, "position")
    try:
        yield twin, config
    finally:
        twin.stop()


@pytest.fixture
def reaper() -> Iterator[list[int]]:
    """Pids to kill at the end: the detached service is no child of the test."""
    pids: list[int] = []
    try:
        yield pids
    finally:
        for pid in pids:
            kill_quietly(pid)


def _hang_up_and_check_the_service_carries_on(
    console: PtyConsole, twin: FirebirdTwin, sock: Path, pid: int
) -> None:
    # The console drives the robot through the service, then its terminal goes away.
    start_moving(twin, lambda: console.send(b"i"))
    since = len(twin.events())
    console.hang_up()
    console.wait(WAIT_S)
    assert alive(pid), "the service ended with the console"
    # The mission goes on: nothing stopped the robot, and it is driven on, leg by leg.
    events = twin.events()[since:]
    assert not any(e.what == STOP_RX["position"] for e in events), [e.what for e in events]
    wait_for(
        lambda: any(is_motion(e, "position") for e in twin.events()[since:]) or twin.moving,
        WAIT_S,
        "the robot driven on",
    )
    # Monitoring goes on: the service answers with its live state.
    assert service_answers(sock)
    client = Command(sock)
    try:
        assert b'"snapshot"' in client.first and b'"S1"' in client.first
    finally:
        client.close()


def test_console_with_a_real_robot_starts_a_detached_service_and_attaches(
    robot: tuple[FirebirdTwin, Path], work: Path, reaper: list[int]
) -> None:
    twin, config = robot
    sock = work / "fw.sock"
    console = PtyConsole(["console", "--config", str(config)])
    try:
        wait_for(lambda: service_answers(sock, timeout_s=0.5), WAIT_S, "a service on the socket")
        pid = service_pid(sock)
        reaper.append(pid)
        assert pid != console.pid
        # Detached: a session of its own (no controlling terminal to hang up), stdin from
        # /dev/null, its log in the data directory, and the console said so.
        assert os.getsid(pid) == pid != os.getsid(console.pid)
        assert os.readlink(f"/proc/{pid}/fd/0") == os.devnull
        log = work / "data" / "serve.log"
        wait_for(lambda: b"started fieldwatch serve" in console.output(), WAIT_S, "the notice")
        assert f"pid {pid}".encode() in console.output()
        assert str(log).encode() in console.output()
        assert "ready; control socket" in log.read_text()
        wait_for(console.started, WAIT_S, "the console's screen")
        _hang_up_and_check_the_service_carries_on(console, twin, sock, pid)
        # The service it started is a real `fieldwatch serve`: SIGTERM stops the robot.
        since = len(twin.events())
        os.kill(pid, signal.SIGTERM)
        wait_for(lambda: not alive(pid), WAIT_S, "the service ending on SIGTERM")
        assert STOP_RX["position"] in [e.what for e in twin.events()[since:]]
        assert twin.moving is None
    finally:
        console.close()


def test_console_with_a_real_robot_attaches_to_the_running_service(
    robot: tuple[FirebirdTwin, Path], work: Path
) -> None:
    twin, config = robot
    sock = work / "fw.sock"
    serve = Serve(config, work / "own-serve.log")
    console = None
    try:
        wait_for(lambda: service_answers(sock, timeout_s=0.5), WAIT_S, "the service")
        console = PtyConsole(["console", "--config", str(config)])
        wait_for(
            lambda: b"attached to the fieldwatch service already running" in console.output(),
            WAIT_S,
            "the notice",
        )
        assert not (work / "data" / "serve.log").exists()  # nothing was started
        assert service_pid(sock) == serve.process.pid
        wait_for(console.started, WAIT_S, "the console's screen")
        _hang_up_and_check_the_service_carries_on(console, twin, sock, serve.process.pid)
        assert serve.process.poll() is None
    finally:
        if console is not None:
            console.close()
        serve.close()


def test_console_in_process_flag_runs_no_service(
    robot: tuple[FirebirdTwin, Path], work: Path
) -> None:
    """`--in-process` keeps the engine in the console, as with the simulated field."""
    twin, config = robot
    console = PtyConsole(["console", "--config", str(config), "--in-process"])
    try:
        wait_for(
            lambda: any(e.what == STOP_RX["position"] for e in twin.events()), WAIT_S, "engine"
        )
        wait_for(console.started, WAIT_S, "the console's screen")
        assert not (work / "fw.sock").exists()
        assert not (work / "data" / "serve.log").exists()
        console.send(b"q")
        assert console.wait(WAIT_S) == 0
    finally:
        console.close()


def test_a_service_that_cannot_start_is_reported_with_its_log(
    robot: tuple[FirebirdTwin, Path], work: Path
) -> None:
    from console.spawn import ensure_service
    from core.config import load_config
    from core.errors import FieldwatchError

    _, config = robot
    text = config.read_text().replace(str(work / "fw.sock"), str(work / "missing" / "fw.sock"))
    config.write_text(text)
    with pytest.raises(FieldwatchError) as err:
        ensure_service(load_config(config), config)
    message = str(err.value)
    assert "exited (status 2)" in message and "does not exist" in message, message
    assert str(work / "data" / "serve.log") in message
