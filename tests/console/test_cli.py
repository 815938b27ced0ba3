"""The command-line contract that every subcommand shares."""

import subprocess
import sys


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", *args], capture_output=True, text=True, timeout=60
    )


def test_help_lists_every_command_of_the_contract() -> None:
    out = run_cli("--help")
    assert out.returncode == 0
    for name in (
        "console",
        "serve",
        "map",
        "plan",
        "moisture",
        "calibrate",
        "sensors",
        "robot",
        "ports",
        "export",
    ):
        assert name in out.stdout


def test_unknown_option_is_one_line_and_status_2() -> None:
    out = run_cli("map", "field.png", "--no-such-option")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "--no-such-option" in out.stderr
