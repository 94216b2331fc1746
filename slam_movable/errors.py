"""Errors a user sees. The CLI prints their message (never a traceback) and exits non-zero."""

from __future__ import annotations

from pathlib import Path


class SlamMovableError(Exception):
    """Base class: a message that names the file, the frame and what is wrong."""


class ConfigError(SlamMovableError):
    """A configuration file is missing, malformed, or holds an unknown or mistyped key."""


class DataError(SlamMovableError):
    """Input data cannot be read: a bad file, a missing calibration, times that go backwards."""


class MapStoreError(SlamMovableError):
    """A map file is of another schema version, corrupt, or cannot be written."""


class OutputError(SlamMovableError):
    """An output path cannot be written: a file where a folder is wanted (or the reverse), an existing
    output without ``--overwrite``, a folder that cannot be written."""


class DiskFullError(OutputError):
    """No space left on the device (ENOSPC, a disk quota, SQLite's "database or disk is full") while an
    output was written; the message names the output (``path``), and nothing half-written is left of it."""

    def __init__(self, message: str, path: Path | str | None = None):
        super().__init__(message)
        self.path = None if path is None else Path(path)


class InUseError(OutputError):
    """An output folder or a map file is being written by another process (which holds its OS lock):
    the message names the path and the holder."""


class ArgumentError(SlamMovableError):
    """A command-line value out of its range or given twice (``--voxel -1``, ``-s 03,03``)."""
