"""`fieldwatch console --attach`: a socket that never answered is bad input, not a retry loop."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from console.cli import main


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_attach_to_a_missing_socket_is_one_line_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["console", "--attach", str(tmp_path / "no" / "such.sock")]) == 2
    assert "no such socket" in _one_line(capsys)


def test_attach_to_a_regular_file_is_one_line_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("not a socket\n")
    assert main(["console", "--attach", str(path)]) == 2
    assert "not a socket" in _one_line(capsys)


def test_attach_to_a_socket_nobody_serves_is_one_line_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "run"
    folder.mkdir(mode=0o700)
    path = folder / "stale.sock"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))  # a service that died left its socket file behind
    stale.close()
    assert main(["console", "--attach", str(path)]) == 2
    assert "no fieldwatch service answers" in _one_line(capsys)
