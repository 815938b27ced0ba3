"""`fieldwatch serve` on bad input: one line on stderr, exit status 2, nothing left behind."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from waiting import wait_for

from console.cli import main

pytestmark = pytest.mark.timeout(60)


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("fieldwatch")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err)
    return errors[0]


def test_bad_speed(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:  # refused by argparse, in the config's words
        main(["serve", "--speed", "0"])
    assert exc.value.code == 2
    assert "--speed: 0 is not valid, expected a number greater than 0" in _one_line_error(capsys)


def test_missing_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--config", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in _one_line_error(capsys)


def test_socket_in_a_missing_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sock = tmp_path / "no" / "fw.sock"
    code = main(
        ["serve", "--socket", str(sock), "--data-dir", str(tmp_path / "d"), "--speed", "20"]
    )
    assert code == 2
    assert "does not exist" in _one_line_error(capsys)
    assert not sock.parent.exists()


def test_socket_path_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "precious"
    path.write_text("keep me")
    assert main(["serve", "--socket", str(path), "--data-dir", str(tmp_path / "d")]) == 2
    assert "not a socket" in _one_line_error(capsys)
    assert path.read_text() == "keep me"


def test_socket_held_by_a_live_listener(capsys: pytest.CaptureFixture[str]) -> None:
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="fw-"))
    path = d / "fw.sock"
    holder = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    holder.bind(str(path))
    holder.listen(1)
    try:
        assert main(["serve", "--socket", str(path), "--data-dir", str(d / "data")]) == 2
        assert "another fieldwatch service" in _one_line_error(capsys)
        assert path.exists()  # the live one's socket is left alone
    finally:
        holder.close()


def test_serve_takes_max_clients_from_the_config(tmp_path: Path) -> None:
    """`[service] max_clients` reaches the running service: one client served, the next told."""
    import re
    import socket
    import subprocess
    import sys

    text = (Path(__file__).resolve().parents[2] / "fieldwatch.example.toml").read_text()
    text = re.sub(r'^(port|camera|source) = "[^"]*"', r'\1 = "sim"', text, flags=re.M)
    text = re.sub(r"^max_clients = \d+", "max_clients = 1", text, flags=re.M)
    text = re.sub(r"^socket = .*$", "", text, flags=re.M)
    config = tmp_path / "field.toml"
    config.write_text(text)
    folder = tmp_path / "run"
    folder.mkdir(mode=0o700)
    sock = folder / "fw.sock"
    cmd = [sys.executable, "-m", "console.cli", "serve", "--config", str(config)]
    cmd += ["--socket", str(sock), "--data-dir", str(tmp_path / "data")]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: sock.exists() or proc.poll() is not None, 60.0, "serve listening")
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        first = socket.socket(socket.AF_UNIX)
        first.settimeout(30.0)
        first.connect(str(sock))
        assert b'"snapshot"' in first.makefile("rb").readline()
        second = socket.socket(socket.AF_UNIX)
        second.settimeout(30.0)
        second.connect(str(sock))
        line = second.makefile("rb").readline()
        assert b'"error"' in line and b"too many clients (1)" in line, line
        first.close()
        second.close()
    finally:
        proc.terminate()
        proc.wait(30)
