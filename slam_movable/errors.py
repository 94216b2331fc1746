"""Errors a user sees. The CLI prints their message (never a traceback) and exits non-zero."""

from __future__ import annotations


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
