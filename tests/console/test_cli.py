"""The command-line contract that every subcommand shares."""

from __future__ import annotations

import itertools
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from console.cli import main
from hardware.sim.aerial_image import paper_scene, render_aerial


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", *args], capture_output=True, text=True, timeout=60
    )


def readme_commands() -> list[str]:
    r"""The subcommands in the README's command table (`| \`fieldwatch NAME ...\` | ... |`)."""
    lines = (REPO / "README.md").read_text(encoding="utf-8").splitlines()
    start = lines.index("| command | what it does |")
    names = []
    for line in itertools.takewhile(lambda ln: ln.startswith("|"), lines[start + 2 :]):
        first_cell = line.split(" | ")[0]
        names += re.findall(r"`fieldwatch (\w+)", first_cell)
    return names


def help_commands(text: str) -> list[str]:
    """The subcommands `fieldwatch --help` lists: the names indented under its COMMAND."""
    lines = text.splitlines()
    block = lines[lines.index("positional arguments:") + 2 :]
    body = itertools.takewhile(lambda ln: ln.startswith("    ") or not ln.strip(), block)
    return [m[1] for ln in body if (m := re.match(r"^    (\w+)", ln))]


def test_help_lists_every_command_of_the_contract() -> None:
    out = run_cli("--help")
    assert out.returncode == 0
    listed, documented = help_commands(out.stdout), readme_commands()
    assert listed and documented, (listed, documented)  # both were found and read
    # Each name once in each, and the same names both ways: nothing undocumented, nothing
    # documented that the program does not have.
    assert sorted(set(listed)) == sorted(listed) and sorted(set(documented)) == sorted(documented)
    assert set(listed) - set(documented) == set(), "in --help, not in the README's table"
    assert set(documented) - set(listed) == set(), "in the README's table, not in --help"


def test_unknown_option_is_one_line_and_status_2() -> None:
    out = run_cli("map", "field.png", "--no-such-option")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "--no-such-option" in out.stderr


# --- image files every image-reading command shares (map, plan, moisture) ------------------

REPO = Path(__file__).resolve().parents[2]
IMAGE_COMMANDS = {
    "map": ["--json"],
    "plan": ["--to", "S1", "--json"],
    "moisture": ["--json"],
}
NOBODY = 65534
# Imports everything as root, then runs the command as `nobody`, who cannot read root's 0600
# files (root can read anything, so a permission error needs another user).
AS_NOBODY = f"""
import importlib.readers, importlib.resources, locale, os, sys
from console.cli import build_parser, main
build_parser()
os.setgid({NOBODY})
os.setuid({NOBODY})
sys.exit(main(sys.argv[1:]))
"""


def run_as_nobody(*args: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "console", *args]
    if os.geteuid() == 0:
        command = [sys.executable, "-c", AS_NOBODY, *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=REPO)


def one_line_error(out: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert out.returncode == 2, (out.returncode, out.stdout[-300:], out.stderr)
    assert out.stdout == ""
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("fieldwatch: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def aerial_jpeg() -> bytes:
    image, _ = render_aerial(paper_scene())
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return encoded.tobytes()


@pytest.fixture
def shared_dir() -> Iterator[Path]:
    """A directory another user may enter (pytest's own are 0700)."""
    path = Path(tempfile.mkdtemp(prefix="fieldwatch-cli-"))
    path.chmod(0o755)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@pytest.mark.parametrize("command", IMAGE_COMMANDS)
def test_an_image_the_user_may_not_read_is_one_line_and_status_2(
    command: str, aerial_jpeg: bytes, shared_dir: Path
) -> None:
    photo = shared_dir / "f.jpg"
    photo.write_bytes(aerial_jpeg)
    photo.chmod(0o600 if os.geteuid() == 0 else 0o000)
    out = run_as_nobody(command, str(photo), *IMAGE_COMMANDS[command])
    one_line_error(out, str(photo), "permission denied")


@pytest.mark.parametrize("command", IMAGE_COMMANDS)
def test_a_directory_named_like_an_image_says_so(command: str, tmp_path: Path) -> None:
    (tmp_path / "f.jpg").mkdir()
    out = run_cli(command, str(tmp_path / "f.jpg"), *IMAGE_COMMANDS[command])
    one_line_error(out, "f.jpg", "is a directory")


def corrupt_scan(jpeg: bytes) -> bytes:
    """An end-of-image marker in the middle of the compressed data, as a cut-off copy leaves:
    libjpeg decodes it, grey below the cut, after printing `Corrupt JPEG data: ...`."""
    k = len(jpeg) // 2
    return jpeg[:k] + b"\xff\xd9" + jpeg[k + 2 :]


@pytest.mark.parametrize("command", IMAGE_COMMANDS)
def test_a_corrupt_jpeg_is_our_one_line_and_not_the_decoders(
    command: str, aerial_jpeg: bytes, tmp_path: Path
) -> None:
    photo = tmp_path / "cut.jpg"
    photo.write_bytes(corrupt_scan(aerial_jpeg))
    out = run_cli(command, str(photo), *IMAGE_COMMANDS[command])
    # The decoder's words are in our line, never on a line of their own.
    one_line_error(out, "cut.jpg", "corrupt image data", "Corrupt JPEG data")


@pytest.mark.parametrize("command", IMAGE_COMMANDS)
def test_a_truncated_png_is_one_line(command: str, aerial_jpeg: bytes, tmp_path: Path) -> None:
    image = cv2.imdecode(np.frombuffer(aerial_jpeg, np.uint8), cv2.IMREAD_COLOR)
    ok, png = cv2.imencode(".png", image)
    assert ok
    photo = tmp_path / "half.png"
    photo.write_bytes(png.tobytes()[: len(png) // 2])
    out = run_cli(command, str(photo), *IMAGE_COMMANDS[command])
    one_line_error(out, "half.png", "not a readable image")


# --- a reader that goes away (`| head`) ------------------------------------------------------


def run_into_a_closed_pipe(*args: str) -> subprocess.CompletedProcess[str]:
    """The command with its stdout a pipe nobody reads any more: every write fails (EPIPE)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "console", *args],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
            cwd=REPO,
        )
    finally:
        os.close(write_end)
    return subprocess.CompletedProcess(proc.args, proc.returncode, "", proc.stderr)


@pytest.mark.parametrize(
    "args",
    [
        ["map", "{photo}"],
        ["map", "{photo}", "--json"],
        ["plan", "{photo}", "--to", "S1"],
        ["moisture", "{photo}"],
        ["calibrate", "data/table2-gray-vs-moisture.csv"],
        ["ports", "--json"],
        ["sensors", "--port", "sim", "--count", "2"],
        ["robot", "--port", "sim", "ping"],
    ],
    ids=lambda a: " ".join(a[:1] + a[2:3]),
)
def test_a_closed_pipe_ends_quietly(args: list[str], aerial_jpeg: bytes, tmp_path: Path) -> None:
    photo = tmp_path / "field.jpg"
    photo.write_bytes(aerial_jpeg)
    out = run_into_a_closed_pipe(*(a.format(photo=photo) for a in args))
    assert out.stderr == ""
    assert out.returncode == 0


def test_a_broken_pipe_that_is_not_stdout_is_not_hidden(monkeypatch, capsys) -> None:
    # A socket or serial line closing under a command is a failure, not a reader going away.
    from console.commands import ports

    def broken(args: object) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(ports, "run", broken)
    with pytest.raises(BrokenPipeError):
        main(["ports"])


# --- help texts ------------------------------------------------------------------------------


@pytest.mark.parametrize("command", [*IMAGE_COMMANDS, "calibrate", "sensors", "robot", "export"])
def test_help_shows_percent_signs_as_written(command: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "%%" not in text
    if command == "sensors":
        assert "VWC %" in " ".join(text.split())
