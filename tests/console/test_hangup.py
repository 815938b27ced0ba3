"""A hang-up, SIGTERM or SIGINT while the robot drives: the robot is stopped first.

The robot is a Firebird twin in this process, on a pty that the child's configuration
names as a real port (the keypad twin has no watchdog, like the stock firmware: a robot
nobody stops drives on). The engine runs in a child: `fieldwatch console --in-process`
on a pseudo-terminal that is its controlling terminal, or `fieldwatch serve`. The robot is
set moving, the child is signalled (or its terminal closed), and the twin's log must show
a stop heard before the child ended, and the robot standing still afterwards.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from hangup_helpers import (
    STOP_RX,
    Command,
    PtyConsole,
    Serve,
    check_stopped_before_exit,
    make_twin,
    short_dir,
    start_moving,
)
from waiting import wait_for

from hardware.sim.firebird_twin import FirebirdTwin

pytestmark = pytest.mark.timeout(120)
PROTOCOLS = ("keypad", "position")
SIGNALS = (signal.SIGHUP, signal.SIGTERM, signal.SIGINT)
EXIT_WAIT_S = 20.0


@pytest.fixture
def work() -> Iterator[Path]:
    yield from short_dir()


@pytest.fixture(params=PROTOCOLS)
def robot(request: pytest.FixtureRequest, work: Path) -> Iterator[tuple[FirebirdTwin, Path, str]]:
    twin, config = make_twin(work, request.param)
    try:
        yield twin, config, request.param
    finally:
        twin.stop()


@pytest.fixture
def console_in_process(robot: tuple[FirebirdTwin, Path, str]) -> Iterator[PtyConsole]:
    _, config, _ = robot
    console = PtyConsole(["console", "--config", str(config), "--in-process"])
    try:
        yield console
    finally:
        console.close()


def _drive_from_the_console(twin: FirebirdTwin, console: PtyConsole, protocol: str) -> None:
    # The engine stops the robot before anything else when it starts: then it is up.
    wait_for(lambda: any(e.what == STOP_RX[protocol] for e in twin.events()), 25.0, "engine")
    wait_for(console.started, 20.0, "the console's screen")
    # `i` inspects the highlighted subfield (the first row) once the console is connected.
    start_moving(twin, lambda: console.send(b"i"))


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_in_process_console_stops_the_robot_on_a_signal(
    robot: tuple[FirebirdTwin, Path, str], console_in_process: PtyConsole, sig: signal.Signals
) -> None:
    twin, _, protocol = robot
    console = console_in_process
    _drive_from_the_console(twin, console, protocol)
    since = len(twin.events())
    console.signal(sig)
    code = console.wait(EXIT_WAIT_S)
    ended = twin.sim_s
    check_stopped_before_exit(twin, protocol, since, ended)
    # It ended by its own hand (status 0), not killed by the signal.
    assert code == 0, console.output()[-2000:]


def test_in_process_console_stops_the_robot_when_its_terminal_hangs_up(
    robot: tuple[FirebirdTwin, Path, str], console_in_process: PtyConsole
) -> None:
    """The real thing: the terminal goes away (an SSH session drops), no signal by hand."""
    twin, _, protocol = robot
    console = console_in_process
    _drive_from_the_console(twin, console, protocol)
    since = len(twin.events())
    console.hang_up()
    code = console.wait(EXIT_WAIT_S)
    ended = twin.sim_s
    check_stopped_before_exit(twin, protocol, since, ended)
    # Not killed by the hang-up, and the orderly shutdown finished (no deadline exit).
    assert code == 0


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_serve_stops_the_robot_on_a_signal(
    robot: tuple[FirebirdTwin, Path, str], work: Path, sig: signal.Signals
) -> None:
    twin, config, protocol = robot
    serve = Serve(config, work / "serve-test.log")
    client = None
    try:
        client = Command(work / "fw.sock")
        assert b'"snapshot"' in client.first
        start_moving(twin, lambda: client.send(b'{"id": 1, "cmd": "inspect", "subfield": "S2"}'))
        since = len(twin.events())
        serve.process.send_signal(sig)
        code = serve.process.wait(EXIT_WAIT_S)
        ended = twin.sim_s
        check_stopped_before_exit(twin, protocol, since, ended)
        assert code == 0, serve.text()
        assert f"{sig.name}: robot stopped" in serve.text()
        assert not (work / "fw.sock").exists()
    finally:
        if client is not None:
            client.close()
        serve.close()
