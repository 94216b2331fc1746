"""Output paths: checked before any work starts, claimed for the command, written under a temporary name
and renamed into place.

Every command that writes calls :func:`check_file` / :func:`check_folder` (or :func:`check_map`) on
each output before it reads any data, so a bad path fails in a second, with a message that names the
option and the path, and never after a long run. The rules are the same for every command:

* a file output must not be a folder; a folder output must not be a file;
* an output that exists (a file, or a folder that is not empty) is refused unless ``--overwrite``;
  with it the output is replaced whole, once the new one is complete;
* a folder that is a cache or workspace (``experiment``, ``demo``) is reused as it is (``reuse=True``);
* the nearest existing parent must be a folder we may write in; missing parents are created (and
  removed again, when still empty, if the command fails).

Inside :func:`claiming` (the CLI opens it around every command) a checked output folder and a checked
map file are also **claimed**: an OS lock (``flock``) on ``.NAME.lock`` beside it, held until the
command ends, so that a second process writing the same output fails at its start, naming the holder
(:class:`~slam_movable.errors.InUseError`); and what was at the folder's path is remembered.

:func:`atomic_file` and :func:`atomic_folder` write to ``.NAME.tmp-PID`` beside the target and rename it
into place at the end, so an interrupted or failed command never leaves a half-written output. The
final rename of a folder replaces only what was there when the output was claimed (or, unclaimed,
when the write began): a folder that appeared meanwhile, or files added to it, are left as they are,
and the new output is kept beside it as ``NAME.new-PID`` (named in the error). A full disk (ENOSPC, a
quota) is a :class:`~slam_movable.errors.DiskFullError` naming the output, the temporary copy removed.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import stat
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from slam_movable.errors import DiskFullError, InUseError, OutputError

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
    if _scopes and not reuse:
        _claim(path, option, folder=True)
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
            if _scopes:
                _claim(path, option, folder=False)
            return True
        if not os.access(path, os.W_OK):
            raise OutputError(f"{path}: {option}: the map file is read-only")
    _check_parent(path, option)
    if _scopes:
        _claim(path, option, folder=False)
    return False


# ================================================================================= a full disk
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


def is_disk_full(exc: BaseException) -> bool:
    """An OSError of a full disk or quota (ENOSPC, EDQUOT)."""
    return isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS


def disk_full(path: Path | str, exc: BaseException, what: str = "nothing of it was written") -> DiskFullError:
    """The :class:`DiskFullError` of output ``path``: ``PATH: no space left on the device; WHAT`` (SQLite's
    words in parentheses for a map)."""
    if isinstance(exc, DiskFullError) and exc.__cause__ is not None:
        exc = exc.__cause__
    if isinstance(exc, OSError):
        full = "the disk quota is exceeded" if exc.errno == errno.EDQUOT else "no space left on the device"
    else:  # SQLite's own words
        full = f"no space left on the device ({exc})"
    return DiskFullError(f"{path}: {full}; {what}", path)


def _within(inner: Path | None, outer: Path) -> bool:
    return inner is not None and (inner == outer or inner.is_relative_to(outer))


def _disk_full_in(path: Path, tmp: Path, exc: BaseException) -> BaseException:
    """The error to raise for ``exc`` in the block writing ``path`` (under the temporary name ``tmp``):
    a full disk named as ``path``, unless a nested output already named itself; else ``exc``."""
    if isinstance(exc, DiskFullError):
        if not _within(exc.path, tmp):
            return exc  # a nested atomic output (e.g. export's absolute --cloud): already named
        inner = "" if exc.path is None or exc.path == tmp else f" (the disk filled up writing " \
            f"{exc.path.relative_to(tmp)})"
        return disk_full(path, exc, f"nothing of it was written{inner}")
    if is_disk_full(exc):
        return disk_full(path, exc)
    return exc


# ================================================================================= OS locks
def lock_path(path: Path | str) -> Path:
    """The lock file of an output or a map: ``.NAME.lock`` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@dataclass
class _Held:
    fd: int | None  # None: the lock file could not be made (a read-only place): nothing to hold
    count: int = 1


_locks: dict[str, _Held] = {}  # lock file (absolute) -> held by this process, how many times
_guard = threading.RLock()
_command: list[str] = []  # the command of the innermost claiming() scope, for the lock file


def _holder_text() -> str:
    what = _command[-1] if _command else " ".join([Path(sys.argv[0]).name, *sys.argv[1:2]])
    return f"pid {os.getpid()}: {what}\n"


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 300, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    return text or "a process that has not yet said which"


def _open_locked(lock: Path) -> int | str | None:
    """Take the lock file ``lock``: its descriptor, or the holder's description when another process holds
    it, or None when it cannot be made (e.g. a read-only folder: the writer's own error follows)."""
    for _ in range(20):  # the holder may unlink the file between our open and our flock: open it again
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            return holder
        except OSError:  # a file system without flock
            os.close(fd)
            return None
        st = os.fstat(fd)
        try:
            now = os.stat(lock)
        except FileNotFoundError:
            now = None
        if now is not None and (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, _holder_text().encode(), 0)
            except OSError:  # a full disk: held all the same, the holder unnamed
                pass
            return fd
        os.close(fd)  # unlinked by its last holder: ours is a stale file
    return None


def acquire_lock(path: Path | str, what: str, hint: str) -> None:
    """Hold the OS lock of ``path`` (an exclusive ``flock`` on :func:`lock_path`) until as many
    :func:`release_lock` calls; reentrant within a process. :class:`InUseError` when another process
    holds it: ``PATH: WHAT is being written by another process (HOLDER); HINT``."""
    lock = lock_path(Path(path).absolute())
    key = str(lock)
    with _guard:
        held = _locks.get(key)
        if held is not None:
            held.count += 1
            return
        got = _open_locked(lock)
        if isinstance(got, str):
            raise InUseError(f"{path}: {what} is being written by another process ({got}); {hint}")
        _locks[key] = _Held(got)


def release_lock(path: Path | str) -> None:
    """Undo one :func:`acquire_lock`; the last one removes the lock file and unlocks it."""
    lock = lock_path(Path(path).absolute())
    with _guard:
        held = _locks.get(str(lock))
        if held is None:
            return
        held.count -= 1
        if held.count > 0:
            return
        del _locks[str(lock)]
        if held.fd is not None:
            with contextlib.suppress(OSError):  # while still held: a process waiting re-opens it
                lock.unlink(missing_ok=True)
            fcntl.flock(held.fd, fcntl.LOCK_UN)  # also for a child process that shares the descriptor
            os.close(held.fd)


@contextmanager
def locked(path: Path | str, what: str, hint: str) -> Iterator[None]:
    """``with locked(path, ...)``: :func:`acquire_lock` for the block."""
    acquire_lock(path, what, hint)
    try:
        yield
    finally:
        release_lock(path)


# ================================================================================= claims
@dataclass(frozen=True)
class Seen:
    """What was at an output path: nothing (``ident`` None), or a file or folder (device, inode) with the
    names a folder held."""

    ident: tuple[int, int] | None
    folder: bool = False
    names: frozenset[str] = frozenset()

    @classmethod
    def at(cls, path: Path) -> Seen:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return cls(None)
        folder = stat.S_ISDIR(st.st_mode)
        return cls((st.st_dev, st.st_ino), folder, frozenset(os.listdir(path)) if folder else frozenset())


@dataclass
class _Claim:
    path: Path  # absolute
    option: str
    seen: Seen
    parents: list[Path] = field(default_factory=list)  # folders made for it (removed if left empty)


_scopes: list[list[_Claim]] = []
_claims: dict[str, _Claim] = {}  # absolute path -> its claim (innermost scope)


def make_parents(path: Path) -> list[Path]:
    """Create the missing parent folders of ``path``; returns those made, outermost first."""
    made: list[Path] = []
    p = path.absolute().parent
    while not p.exists() and p != p.parent:
        made.append(p)
        p = p.parent
    made.reverse()
    for d in made:
        try:
            d.mkdir()
        except FileExistsError:
            pass
        except OSError as exc:
            remove_empty(made)
            if is_disk_full(exc):
                raise disk_full(path, exc, f"cannot create the folder {d}") from exc
            raise OutputError(f"{path}: cannot create the folder {d} ({exc.strerror or exc})") from exc
    return made


def remove_empty(folders: list[Path]) -> None:
    """Remove each of ``folders`` (outermost first) that is empty, innermost first."""
    for d in reversed(folders):
        with contextlib.suppress(OSError):
            d.rmdir()


def _claim(path: Path, option: str, folder: bool) -> None:
    """Claim ``path`` for the innermost :func:`claiming` scope: its parents made, its OS lock held, and
    (a folder) what is there remembered for the final rename."""
    key = str(path.absolute())
    if key in _claims:
        return
    parents = make_parents(path)
    what = option if folder else "the map"
    hint = f"wait for it to end, or choose another {option}" if folder else "wait for it to end"
    try:
        acquire_lock(path, what, hint)
    except BaseException:
        remove_empty(parents)
        raise
    claim = _Claim(path.absolute(), option, Seen.at(path) if folder else Seen(None), parents)
    _claims[key] = claim
    _scopes[-1].append(claim)


def claimed(path: Path | str) -> Seen | None:
    """What was at output folder ``path`` when this command claimed it (None: not claimed)."""
    claim = _claims.get(str(Path(path).absolute()))
    return claim.seen if claim is not None else None


@contextmanager
def claiming(command: str = "slam-movable") -> Iterator[None]:
    """Within the block, :func:`check_folder` (not ``reuse``) and :func:`check_map` claim what they
    check (see the module's doc); every claim is released when the block ends. ``command`` names the
    holder in the lock file (``pid N: COMMAND``)."""
    claims: list[_Claim] = []
    _scopes.append(claims)
    _command.append(command)
    try:
        yield
    finally:
        _scopes.remove(claims)
        _command.pop()
        for c in reversed(claims):
            _claims.pop(str(c.path), None)
            release_lock(c.path)
            remove_empty(c.parents)


# ================================================================================= atomic writes
def tmp_name(path: Path, tag: str = "tmp") -> Path:
    """``.NAME.tag-PID`` beside ``path`` (the suffix kept last: writers pick formats by it)."""
    return path.with_name(f".{path.stem}.{tag}-{os.getpid()}{path.suffix}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def rename_noreplace(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst`` unless something is there (FileExistsError): ``renameat2`` with
    ``RENAME_NOREPLACE`` (atomic) where the system has it, else a check and a rename."""
    fn = _renameat2()
    if fn is not None:
        import ctypes

        if fn(-100, os.fsencode(src), -100, os.fsencode(dst), 1) == 0:  # AT_FDCWD, RENAME_NOREPLACE
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
            if err == errno.EEXIST:
                raise FileExistsError(err, os.strerror(err), str(dst))
            raise OSError(err, os.strerror(err), str(dst))
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(dst))
    os.rename(src, dst)


_RENAMEAT2: list[Callable[..., int] | None] = []


def _renameat2() -> Callable[..., int] | None:
    """libc's ``renameat2`` (Linux), or None."""
    if not _RENAMEAT2:
        fn: Callable[..., int] | None = None
        if sys.platform.startswith("linux"):
            import ctypes

            try:
                fn = ctypes.CDLL(None, use_errno=True).renameat2
                fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
                fn.restype = ctypes.c_int
            except (AttributeError, OSError):
                fn = None
        _RENAMEAT2.append(fn)
    return _RENAMEAT2[0]


def _side_name(path: Path, folder: bool) -> Path:
    """``NAME.new-PID`` beside ``path`` (``STEM.new-PID.SUFFIX`` for a file): where an output goes that
    may not replace what is at ``path``."""
    pid = os.getpid()
    base = f"{path.name}.new-{pid}" if folder or not path.suffix else f"{path.stem}.new-{pid}{path.suffix}"
    side, n = path.with_name(base), 2
    while os.path.lexists(side):
        side, n = path.with_name(f"{base}-{n}"), n + 1
    return side


def _conflict(tmp: Path, path: Path, why: str) -> OutputError:
    """Keep the new output ``tmp`` beside ``path`` and say so."""
    side = _side_name(path, tmp.is_dir())
    try:
        os.rename(tmp, side)
    except OSError as exc:
        return OutputError(f"{path}: {why} while this command ran; it was left as it is, and the new output "
                           f"could not be kept either ({exc.strerror or exc})")
    return OutputError(f"{path}: {why} while this command ran; it was left as it is, not replaced. The new "
                       f"output is in {side}")


def _change(now: Seen, seen: Seen) -> str | None:
    """What makes ``now`` (what is at an output's path) other than what was ``seen`` there: None when the
    same (a folder may have lost entries: it is replaced whole all the same)."""
    if now.ident != seen.ident:
        if seen.ident is None:
            return f"a {'folder' if now.folder else 'file'} was created there"
        return f"it was replaced by another {'folder' if now.folder else 'file'}"
    added = sorted(now.names - seen.names)
    if added:
        more = f" and {len(added) - 3} more" if len(added) > 3 else ""
        return f"{', '.join(added[:3])}{more} {'was' if len(added) == 1 else 'were'} added to it"
    return None


def place_folder(tmp: Path, path: Path, seen: Seen) -> None:
    """Rename the complete folder ``tmp`` to ``path``, replacing only what was ``seen`` there (moved aside,
    then deleted); anything else there is kept and the new folder left beside it (OutputError)."""
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    _remove(old)
    moved = False
    if seen.ident is not None:
        try:
            os.rename(path, old)
            moved = True
        except FileNotFoundError:  # removed meanwhile: nothing to replace
            pass
        if moved:
            why = _change(Seen.at(old), seen)
            if why is not None:
                try:
                    rename_noreplace(old, path)  # put back as it was
                except OSError:
                    why += f"; it is kept as {old}, something else took its place"
                raise _conflict(tmp, path, why)
    try:
        rename_noreplace(tmp, path)
    except FileExistsError:
        why = _change(Seen.at(path), Seen(None))
        if moved:  # something appeared between our two renames: it stays, the old folder aside
            raise _conflict(tmp, path, f"{why} (the folder it replaced is kept as {old})") from None
        raise _conflict(tmp, path, why or "something was created there") from None
    if moved:
        _remove(old)


@contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """``with atomic_file(p) as tmp: write(tmp)``: ``tmp`` is renamed to ``p`` when the block ends
    (replacing it), and removed if the block raises; a full disk is a DiskFullError naming ``p``."""
    path = Path(path)
    made = make_parents(path)
    tmp = tmp_name(path)
    _remove(tmp)
    try:
        try:
            yield tmp
            os.replace(tmp, path)
        except (DiskFullError, OSError) as exc:
            err = _disk_full_in(path, tmp, exc)
            if err is exc:
                raise
            raise err from exc
    except BaseException:
        _remove(tmp)
        remove_empty(made)
        raise


@contextmanager
def atomic_folder(path: Path | str) -> Iterator[Path]:
    """``with atomic_folder(d) as tmp: write files in tmp``: the folder ``tmp`` replaces ``d`` when the
    block ends (:func:`place_folder`: only what was there when ``d`` was claimed, or else when the block
    began); removed if the block raises; a full disk is a DiskFullError naming ``d``."""
    path = Path(path)
    seen = claimed(path) or Seen.at(path)
    made = make_parents(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    _remove(tmp)
    try:
        try:
            tmp.mkdir()
            yield tmp
        except (DiskFullError, OSError) as exc:
            err = _disk_full_in(path, tmp, exc)
            if err is exc:
                raise
            raise err from exc
        place_folder(tmp, path, seen)
    except BaseException:
        _remove(tmp)
        remove_empty(made)
        raise
