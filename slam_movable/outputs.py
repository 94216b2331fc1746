"""Output paths: checked before any work starts, written under a temporary name and renamed into place.

Every command that writes calls :func:`check_file` / :func:`check_folder` (or :func:`check_map`) on
each output before it reads any data, so a bad path fails in a second, with a message that names the
option and the path, and never after a long run. The rules are the same for every command:

* a file output must not be a folder; a folder output must not be a file;
* an output that exists (a file, or a folder that is not empty) is refused unless ``--overwrite``;
  with it the output is replaced whole, once the new one is complete;
* a folder that is a cache or workspace (``experiment``, ``demo``) is reused as it is (``reuse=True``);
* the nearest existing parent must be a folder we may write in.

:func:`atomic_file` and :func:`atomic_folder` write to ``.NAME.tmp-PID`` beside the target and rename it
into place at the end, so an interrupted or failed command never leaves a half-written output.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from slam_movable.errors import OutputError

OVERWRITE_HINT = "pass --overwrite to replace it"


def _existing_parent(path: Path) -> Path:
    p = path.absolute().parent
    while not p.exists() and not p.is_symlink() and p != p.parent:
        p = p.parent
    return p


def _check_parent(path: Path, option: str) -> None:
    parent = _existing_parent(path)
    if not parent.is_dir():
        raise OutputError(f"{path}: {option}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: {option}: cannot write in {parent} (permission denied)")


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and next(path.iterdir(), None) is None


def check_file(path: Path | str, option: str, overwrite: bool = False) -> Path:
    """``path`` checked as a file output of ``option`` (e.g. ``"--json"``); returns it as a Path."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: {option} is a folder; give a file name (e.g. {path / 'out'}"
                          f"{path.suffix or ''})")
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise OutputError(f"{path}: {option} exists; {OVERWRITE_HINT}")
    _check_parent(path, option)
    return path


def check_folder(path: Path | str, option: str, overwrite: bool = False, reuse: bool = False) -> Path:
    """``path`` checked as a folder output of ``option``; an existing empty folder is fine, a
    non-empty one needs ``overwrite`` (or ``reuse``: a cache or workspace kept between runs)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: {option} is a file, not a folder")
    if path.is_dir():
        if not (reuse or overwrite or _is_empty_dir(path)):
            raise OutputError(f"{path}: {option} is a folder that is not empty; {OVERWRITE_HINT}")
        if reuse and not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{path}: {option}: cannot write in {path} (permission denied)")
    _check_parent(path, option)
    return path


def is_map_file(path: Path) -> bool:
    """A non-empty file starting with the SQLite header (the map store's format)."""
    try:
        with path.open("rb") as fh:
            return fh.read(16) == b"SQLite format 3\x00"
    except OSError:
        return False


def check_map(path: Path | str, option: str, overwrite: bool = False) -> bool:
    """A map file that a command creates or extends: missing (it is created) or a map (it is
    extended); a folder, or a file that is not a map (e.g. 0 bytes), is refused unless ``overwrite``,
    which replaces the file. Returns True when the existing file is to be replaced."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: {option} is a folder, not a map file")
    if path.exists():
        if not is_map_file(path):
            size = path.stat().st_size
            what = "empty (0 bytes)" if size == 0 else f"{size} bytes, not SQLite"
            if not overwrite:
                raise OutputError(f"{path}: {option} is empty or not a map file ({what}); {OVERWRITE_HINT}")
            _check_parent(path, option)
            return True
        if not os.access(path, os.W_OK):
            raise OutputError(f"{path}: {option}: the map file is read-only")
    _check_parent(path, option)
    return False


def tmp_name(path: Path, tag: str = "tmp") -> Path:
    """``.NAME.tag-PID`` beside ``path`` (the suffix kept last: writers pick formats by it)."""
    return path.with_name(f".{path.stem}.{tag}-{os.getpid()}{path.suffix}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """``with atomic_file(p) as tmp: write(tmp)``: ``tmp`` is renamed to ``p`` when the block ends
    (replacing it), and removed if the block raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(path)
    _remove(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        _remove(tmp)


@contextmanager
def atomic_folder(path: Path | str) -> Iterator[Path]:
    """``with atomic_folder(d) as tmp: write files in tmp``: the folder ``tmp`` replaces ``d`` (an
    existing one is moved aside, then deleted) when the block ends; removed if the block raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    _remove(tmp)
    tmp.mkdir()
    try:
        yield tmp
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        if path.exists() or path.is_symlink():
            if _is_empty_dir(path):
                path.rmdir()
            else:
                _remove(old)
                os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    finally:
        _remove(tmp)
