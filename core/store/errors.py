"""The store's two errors: a run-time read/write failure, and a file it cannot use."""

from __future__ import annotations

from core.errors import FieldwatchError, InputError


class StoreError(FieldwatchError):
    """The database could not be read or written at run time (disk full, locked, I/O error)."""


class StoreSchemaError(InputError):
    """The file is not a fieldwatch database, or was written by a newer fieldwatch."""
