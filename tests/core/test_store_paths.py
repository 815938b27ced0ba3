"""Where the data directory is: --data-dir, else $XDG_DATA_HOME, else ~/.local/share."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.errors import InputError
from core.paths import data_dir, db_path


def test_override_wins_and_is_created(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    d = data_dir(tmp_path / "mine" / "deep")
    assert d == tmp_path / "mine" / "deep" and d.is_dir()
    assert not (tmp_path / "xdg").exists()
    assert data_dir(str(tmp_path / "as-string")) == tmp_path / "as-string"


def test_xdg_data_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert data_dir() == tmp_path / "xdg" / "fieldwatch"
    assert (tmp_path / "xdg" / "fieldwatch").is_dir()
    assert db_path() == tmp_path / "xdg" / "fieldwatch" / "fieldwatch.db"


@pytest.mark.parametrize("xdg", [None, "", "relative/dir"])
def test_home_fallback_when_xdg_is_unset_empty_or_relative(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, xdg: str | None
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    if xdg is None:
        monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    else:
        monkeypatch.setenv("XDG_DATA_HOME", xdg)
    monkeypatch.chdir(tmp_path)
    assert data_dir() == tmp_path / "home" / ".local" / "share" / "fieldwatch"
    assert not (tmp_path / "relative").exists()


def test_create_false_never_creates(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert data_dir(create=False) == tmp_path / "xdg" / "fieldwatch"
    assert data_dir(tmp_path / "x", create=False) == tmp_path / "x"
    assert db_path(tmp_path / "y", create=False) == tmp_path / "y" / "fieldwatch.db"
    assert list(tmp_path.iterdir()) == []


def test_a_file_in_the_way_is_an_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for create in (True, False):
        with pytest.raises(InputError, match="not a directory"):
            data_dir(blocker, create=create)
    with pytest.raises(InputError, match="cannot create"):
        data_dir(blocker / "below")


def test_tilde_is_expanded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    assert data_dir("~/fw") == tmp_path / "fw"
