"""Reading a file the user named: one error naming the file for every way it cannot be read."""

from __future__ import annotations

from pathlib import Path

from core.errors import InputError


def read_user_file(path: Path, name: str, error: type[InputError] = InputError) -> bytes:
    """The bytes of `path`, the user's `name` (`"image file"`, `"config file"`); `error` saying
    why when it is missing, a directory, not a regular file or unreadable."""
    article = "an" if name[:1] in "aeiou" else "a"
    try:
        if path.exists() and not (path.is_file() or path.is_dir()):
            # A pipe or a device would block the read or never end.
            raise error(f"{path}: not a regular file, expected {article} {name}")
        return path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {name}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, expected {article} {name}") from None
    except PermissionError:
        raise error(f"{path}: cannot read the {name} (permission denied)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {name} ({exc.strerror or exc})") from None
