"""`fieldwatch robot` end to end: the real CLI against the Firebird twin on a real pty."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from waiting import wait_for

from console.cli import main
from core.grid import Pose
from core.robot import RobotSpec
from hardware.serialport import open_serial
from hardware.sim.firebird_twin import FirebirdTwin

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(params=["keypad", "position"])
def twin(request):
    # Real time (the CLI drives with the wall clock): keep the moves short.
    with FirebirdTwin(
        request.param, spec=RobotSpec(protocol=request.param), start_pose=Pose(0.0, 0.0, 0.0)
    ) as t:
        yield t


def robot(twin: FirebirdTwin, *argv: str) -> int:
    return main(["robot", *argv, "--port", twin.port, "--protocol", twin.protocol])


def test_ping(twin, capsys):
    assert robot(twin, "ping") == 0
    out = capsys.readouterr().out
    assert "answers" in out and twin.protocol in out
    wire = [e.what for e in twin.events()]
    assert wire == (["rx 5"] if twin.protocol == "keypad" else ["rx PING"])


def test_forward_json_matches_the_true_pose(twin, capsys):
    assert robot(twin, "forward", "60", "--json") == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["action"] == "forward" and doc["command"] == {"op": "forward", "mm": 60.0}
    assert doc["completed"] is True and doc["reason"] is None
    truth = twin.true_pose
    assert doc["done"] == pytest.approx(truth.x_mm, abs=6.0)
    assert doc["pose"]["x_mm"] == pytest.approx(truth.x_mm, abs=6.0)
    assert truth.x_mm == pytest.approx(60.0, abs=12.0)


def test_back_and_turn(twin, capsys):
    assert robot(twin, "back", "40") == 0
    assert twin.true_pose.x_mm == pytest.approx(-40.0, abs=12.0)
    assert robot(twin, "turn", "-30") == 0
    assert twin.true_pose.heading_deg == pytest.approx(-30.0, abs=8.0)
    lines = capsys.readouterr().out.splitlines()
    assert "back 40 mm" in lines[0] and "completed" in lines[0]
    # The turn as asked, signed: -30 is to the right, and it is what was done.
    assert ": turn -30 deg: did -" in lines[1] and "turn 30 deg" not in lines[1]


def test_turn_right_on_the_simulated_robot_reads_as_asked(capsys):
    assert main(["robot", "--port", "sim", "turn", "-45"]) == 0
    line = capsys.readouterr().out.strip()
    assert ": turn -45 deg: did -4" in line and line.endswith("completed"), line


def test_stop_and_buzz(twin, capsys):
    assert robot(twin, "stop") == 0
    assert robot(twin, "buzz") == 0
    wire = [e.what for e in twin.events()]
    if twin.protocol == "keypad":
        assert wire == ["rx 5", "rx 5", "rx 7", "rx 9"]
    else:
        assert wire == ["rx S", "rx PING", "rx BUZZ 300"]


def test_battery(twin, capsys):
    if twin.protocol == "keypad":
        assert robot(twin, "battery") == 2
        assert "cannot report its battery" in capsys.readouterr().err
    else:
        assert robot(twin, "battery", "--json") == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["battery_v"] == pytest.approx(twin.battery_v, abs=0.01)


def test_silent_robot_is_exit_1_with_a_clear_line(twin, capsys):
    twin.faults.dead = True
    assert robot(twin, "ping") == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "did not answer a ping" in err and twin.port in err


def test_no_echo_during_a_move_is_exit_1_and_the_robot_is_stopped(twin, capsys):
    twin.faults.no_echo = True
    assert robot(twin, "forward", "100") == 1
    err = capsys.readouterr().err
    assert "did not" in err and "stop sent" in err
    # The final stop is on the wire when the command exits; the twin acts on it at once.
    wait_for(lambda: twin.moving is None, 2.0, "the robot standing still")
    received = [e.what for e in twin.events() if e.what.startswith("rx ")]
    assert received[-1] in ("rx 5", "rx S")


def test_missing_port_is_exit_2_one_line(tmp_path, capsys):
    missing = str(tmp_path / "ttyUSB3")
    assert main(["robot", "ping", "--port", missing]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such serial port" in err and missing in err


def test_busy_port_is_exit_2(twin, capsys):
    holder = open_serial(twin.port)
    try:
        assert robot(twin, "ping") == 2
        assert "busy" in capsys.readouterr().err
    finally:
        holder.close()


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1)")
def test_permission_denied_is_exit_2_with_the_dialout_hint(tmp_path):
    import os

    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.chmod(path, 0o000)
    try:
        result = subprocess.run(
            ["unshare", "-U", sys.executable, "-m", "console.cli", "robot", "ping", "--port", path],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=REPO,
            check=False,
        )
    finally:
        os.close(master)
        os.close(slave)
    if "unshare" in result.stderr and result.returncode != 2:
        pytest.skip(f"user namespaces not available: {result.stderr.strip()}")
    assert result.returncode == 2
    assert "permission denied" in result.stderr and "'dialout' group" in result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["forward"], "needs an amount"),
        (["forward", "abc"], "not a number"),
        (["back", "-5"], "back distance: -5.0 is not valid, expected a number greater than 0"),
        (["ping", "12"], "takes no amount"),
        (["turn", "nan"], "not a number"),
    ],
)
def test_bad_arguments_are_exit_2(argv, words, capsys):
    assert main(["robot", *argv, "--port", "sim"]) == 2
    assert words in capsys.readouterr().err


def test_simulated_robot(capsys):
    assert main(["robot", "turn", "90", "--port", "sim", "--protocol", "position", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["done"] == pytest.approx(22 * 4.09, abs=0.05)  # whole encoder pulses


def test_the_protocol_defaults_to_position_as_in_the_config(tmp_path, capsys):
    # Without --protocol and without --config: the protocol a config without `protocol` gets.
    assert main(["robot", "--port", "sim", "ping", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["protocol"] == RobotSpec().protocol == "position"
    with pytest.raises(SystemExit):
        main(["robot", "--help"])
    assert "default: [robot] protocol of --config, else position" in " ".join(
        capsys.readouterr().out.split()
    )


@pytest.mark.parametrize(
    ("option", "value", "expected"),
    [
        ("--baud", "7", "a baud rate: one of 1200, 2400, 4800, 9600"),
        ("--baud", "9600.5", "an integer"),
        ("--speed", "0", "a number greater than 0"),
        ("--spin", "-90", "a number greater than 0"),
    ],
)
def test_options_are_checked_as_the_configs_robot_keys_are(option, value, expected, capsys):
    with pytest.raises(SystemExit) as done:
        main(["robot", "--port", "sim", option, value, "ping"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"argument {option}: {value} is not valid, expected {expected}" in err
