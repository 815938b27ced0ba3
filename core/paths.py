"""Where fieldwatch keeps its data on disk: the data directory and the files inside it."""

from __future__ import annotations

import os
from pathlib import Path

from core.errors import InputError

APP_DIR = "fieldwatch"
DB_NAME = "fieldwatch.db"
FRAMES_DIR = "frames"


def data_dir(override: str | Path | None = None, *, create: bool = True) -> Path:
    """The data directory: `override`, else `$XDG_DATA_HOME/fieldwatch`, else
    `~/.local/share/fieldwatch`; created (with parents) unless `create` is False.

    `create=False` is for readers such as `fieldwatch export`, which must never leave
    anything behind on a machine that has no data yet.
    """
    if override is not None and str(override) != "":
        path = Path(override).expanduser()
    else:
        # The XDG spec says a relative or empty $XDG_DATA_HOME is invalid and must be ignored.
        xdg = os.environ.get("XDG_DATA_HOME", "")
        base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".local" / "share"
        path = base / APP_DIR
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except FileExistsError as exc:
            raise InputError(f"data directory {path}: exists and is not a directory") from exc
        except OSError as exc:
            raise InputError(f"data directory {path}: cannot create it ({exc.strerror})") from exc
    elif path.exists() and not path.is_dir():
        raise InputError(f"data directory {path}: exists and is not a directory")
    return path


def db_path(directory: str | Path | None = None, *, create: bool = True) -> Path:
    """The database file inside the data directory (see `data_dir`)."""
    return data_dir(directory, create=create) / DB_NAME
