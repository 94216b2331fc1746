"""Helpers every reader shares: raw scan files, non-finite points, stamp checks, GPS-to-frame matching.

All functions raise :class:`~slam_movable.errors.DataError` with a message naming the file (and the
frame where there is one); none of them prints or exits.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from slam_movable.errors import DataError
from slam_movable.types import GpsFix, finite_rows

log = logging.getLogger("slam_movable.io")

#: Frame period assumed when a dataset gives no stamps (HDL-64E at 10 Hz), seconds.
DEFAULT_PERIOD_S = 0.1


def read_array(path: Path, dtype: np.dtype | type, what: str, allow_empty: bool = False) -> np.ndarray:
    """Read a raw binary array of ``dtype`` from ``path``; a DataError names the file when it is missing,
    unreadable, empty (unless ``allow_empty``) or not a whole number of elements."""
    dtype = np.dtype(dtype)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read {what} file ({exc.strerror or exc})") from None
    if not raw and not allow_empty:
        raise DataError(f"{path}: {what} file is empty (0 bytes)")
    if len(raw) % dtype.itemsize:
        raise DataError(f"{path}: {what} file has {len(raw)} bytes, not a multiple of {dtype.itemsize} "
                        f"({dtype} values); the file is truncated or not a {what} file")
    return np.frombuffer(raw, dtype=dtype).copy()


def read_bin_scan(path: Path) -> np.ndarray:
    """A KITTI velodyne ``.bin`` scan: float32 (N, 4) x, y, z [m, sensor frame], reflectivity."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError(f"{path}: scan file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read scan file ({exc.strerror or exc})") from None
    if size % 16:
        raise DataError(f"{path}: scan has {size} bytes, not a multiple of 16 (float32 x, y, z, "
                        f"reflectivity per point); the file is truncated or not a KITTI .bin scan")
    return read_array(path, np.float32, "scan").reshape(-1, 4)


def finite_mask(points: np.ndarray, source: str, warn: bool = True) -> np.ndarray | None:
    """Mask of the points whose x, y and z are finite, or None when all are.

    When some are not, one warning names ``source`` and counts them (they are dropped, not an error).
    A point whose coordinates are finite but whose reflectivity (4th column) is NaN/inf is kept with
    reflectivity 0, in place, and counted in a warning of its own.
    """
    ok = finite_rows(points[:, :3]) if points.ndim == 2 and points.shape[1] > 3 else finite_rows(points)
    if points.ndim == 2 and points.shape[1] > 3:
        bad_refl = ok & ~np.isfinite(points[:, 3])
        if bad_refl.any():
            points[bad_refl, 3] = 0.0
            if warn:
                log.warning("%s: %d of %d points had a NaN/inf reflectivity (coordinates finite); "
                            "reflectivity set to 0", source, int(bad_refl.sum()), len(ok))
    if ok.all():
        return None
    if warn:
        log.warning("%s: dropped %d of %d points with NaN/inf coordinates", source, int((~ok).sum()),
                    len(ok))
    return ok


_WARNED: set[tuple[str, str]] = set()


def warn_once(key: str, what: str, message: str, *args: object) -> None:
    """``log.warning(message, *args)`` once per (``key``, ``what``): one warning per dataset, not per
    frame."""
    if (key, what) in _WARNED:
        return
    _WARNED.add((key, what))
    log.warning(message, *args)


def scan_size_problem(path: Path, point_bytes: int = 16) -> str | None:
    """What is wrong with the size of a raw ``.bin`` scan (0 bytes, or not whole points), or None."""
    try:
        size = Path(path).stat().st_size
    except OSError as exc:
        return f"{path}: cannot read scan file ({exc.strerror or exc})"
    if size == 0:
        return f"{path}: scan file is empty (0 bytes)"
    if size % point_bytes:
        return (f"{path}: scan has {size} bytes, not a multiple of {point_bytes} (float32 x, y, z, "
                f"reflectivity per point); the file is truncated or not a KITTI .bin scan")
    return None


def size_note(n: int, bad: int) -> str:
    """How ``info`` counted points from file sizes: "file sizes of all 7 scans" / "of 5 of 7 scans"."""
    return f"file sizes of all {n} scans" if not bad else f"file sizes of the {n - bad} good scans of {n}"


def bin_point_counts(files: Sequence[Path]) -> tuple[list[int], list[str]]:
    """(points per scan from the file sizes of the good scans, one problem line per bad scan)."""
    counts, problems = [], []
    for p in files:
        bad = scan_size_problem(p)
        if bad is None:
            counts.append(Path(p).stat().st_size // 16)
        else:
            problems.append(bad)
    return counts, problems


def check_stamps(stamps: np.ndarray, source: str, names: Sequence[str] | None = None) -> None:
    """DataError naming the first two frames whose stamps do not increase."""
    stamps = np.asarray(stamps, dtype=np.float64)
    if not np.all(np.isfinite(stamps)):
        i = int(np.flatnonzero(~np.isfinite(stamps))[0])
        raise DataError(f"{source}: frame {_name(i, names)} has a non-finite stamp")
    if len(stamps) < 2:
        return
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if len(bad):
        i = int(bad[0])
        more = f" ({len(bad)} such places)" if len(bad) > 1 else ""
        raise DataError(f"{source}: timestamps go backwards: frame {_name(i + 1, names)} at "
                        f"{stamps[i + 1]:.6f} s is not after frame {_name(i, names)} at {stamps[i]:.6f} s"
                        f"{more}")


def _name(i: int, names: Sequence[str] | None) -> str:
    return f"{i} ({names[i]})" if names is not None else str(i)


def frame_period(stamps: np.ndarray) -> float:
    """Nominal frame period (median stamp difference), seconds; the default when under two stamps."""
    if len(stamps) < 2:
        return DEFAULT_PERIOD_S
    return float(np.median(np.diff(stamps)))


def assign_gps(stamps: np.ndarray, fixes: Sequence[GpsFix], period: float) -> list[GpsFix | None]:
    """For each frame stamp, the first fix whose stamp falls in ``[stamp, stamp + period)`` (else None)."""
    out: list[GpsFix | None] = [None] * len(stamps)
    if not fixes or not len(stamps):
        return out
    fix_t = np.array([f.stamp for f in fixes], dtype=np.float64)
    order = np.argsort(fix_t, kind="stable")
    fix_t = fix_t[order]
    first = np.searchsorted(fix_t, np.asarray(stamps, dtype=np.float64), side="left")
    for i, j in enumerate(first):
        if j < len(fix_t) and fix_t[j] < stamps[i] + period:
            out[i] = fixes[int(order[j])]
    return out


def load_text_table(path: Path, ncols: int | Sequence[int], what: str) -> np.ndarray:
    """Whitespace-separated numbers, (rows, ncols) float64; an empty file gives (0, ncols).

    ``ncols`` may list several accepted widths. A DataError names the file and the line at fault.
    """
    widths = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read {what} file ({exc})") from None
    rows: list[list[float]] = []
    width = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) not in widths or (width is not None and len(parts) != width):
            raise DataError(f"{path}: line {lineno} has {len(parts)} values, expected "
                            f"{' or '.join(map(str, widths))} ({what})")
        width = len(parts)
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise DataError(f"{path}: line {lineno} holds a value that is not a number ({what})") from None
    if not rows:
        return np.zeros((0, widths[0]))
    return np.asarray(rows, dtype=np.float64)


def frame_index(index: int, n: int, where: object) -> int:
    """``index`` checked against ``n`` frames (negative counts from the end, as for lists); an
    IndexError names ``where`` (the dataset's path) and the valid range."""
    if index < 0:
        index += n
    if not 0 <= index < n:
        raise IndexError(f"{where}: frame {index} out of range (0..{n - 1})")
    return index
