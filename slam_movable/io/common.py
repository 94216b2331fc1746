"""Helpers every reader shares: raw scan files, non-finite and implausibly far points, pose and
calibration checks, stamp checks, GPS-to-frame matching.

All functions raise :class:`~slam_movable.errors.DataError` with a message naming the file (and the
frame where there is one); none of them prints or exits.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import fix_problem
from slam_movable.types import GpsFix, finite_rows

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

log = logging.getLogger("slam_movable.io")

#: Frame period assumed when a dataset gives no stamps (HDL-64E at 10 Hz), seconds.
DEFAULT_PERIOD_S = 0.1


def sensor_config(sensor: SensorConfig | None) -> SensorConfig:
    """``sensor``, or the shipped ``configs/sensor.yaml`` when None (a reader opened without a config)."""
    if sensor is None:
        from slam_movable.config import default_config

        return default_config().sensor
    return sensor


def check_fixes(fixes: Sequence[GpsFix], where: Sequence[str], altitude_m: tuple[float, float]) -> None:
    """DataError naming ``where[i]`` (the file and line of fix ``i``) for the first fix that cannot be
    on this planet (:func:`slam_movable.geodesy.fix_problem`), and how many cannot."""
    bad = [(i, p) for i, f in enumerate(fixes) if (p := fix_problem(f.lat, f.lon, f.alt, altitude_m))]
    if bad:
        i, problem = bad[0]
        more = f" ({len(bad)} such fixes)" if len(bad) > 1 else ""
        raise DataError(f"{where[i]}: the GPS fix's {problem}{more}")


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


def finite_mask(points: np.ndarray, source: str, warn: bool = True,
                max_range_m: float | None = None) -> np.ndarray | None:
    """Mask of the points to keep -- x, y and z finite and, with ``max_range_m``, no farther than that
    from the sensor -- or None when all are kept.

    When some are not finite, one warning names ``source`` and counts them (they are dropped, not an
    error). Points beyond ``max_range_m`` (``sensor.max_point_range_m``: a coordinate of 1e18, a scan
    shifted by 1e6 m) are dropped too, with one warning per scan naming ``source`` and the count
    (:func:`far_note` gives it back to ``info --verify``). A point whose coordinates are finite but whose
    reflectivity (4th column) is NaN/inf is kept with reflectivity 0, in place, and counted in a warning
    of its own.
    """
    ok = finite_rows(points[:, :3]) if points.ndim == 2 and points.shape[1] > 3 else finite_rows(points)
    if points.ndim == 2 and points.shape[1] > 3:
        bad_refl = ok & ~np.isfinite(points[:, 3])
        if bad_refl.any():
            points[bad_refl, 3] = 0.0
            if warn:
                log.warning("%s: %d of %d points had a NaN/inf reflectivity (coordinates finite); "
                            "reflectivity set to 0", source, int(bad_refl.sum()), len(ok))
    if not ok.all() and warn:
        log.warning("%s: dropped %d of %d points with NaN/inf coordinates", source, int((~ok).sum()),
                    len(ok))
    if max_range_m is not None:
        far = far_points(points, ok, max_range_m)
        _FAR.pop(source, None)
        if far.any():
            ok = ok & ~far
            note = (f"{source}: dropped {int(far.sum())} of {len(ok)} points farther than "
                    f"{max_range_m:g} m from the sensor (sensor.max_point_range_m)")
            _FAR[source] = note
            if warn:
                warn_once(source, "far points", "%s", note)
    return None if ok.all() else ok


def far_points(points: np.ndarray, finite: np.ndarray, max_range_m: float) -> np.ndarray:
    """bool (N,): the ``finite`` points (N, >= 3) farther than ``max_range_m`` from the sensor (the
    origin of the scan's frame). Only points with a coordinate beyond ``max_range_m / sqrt(3)`` can be,
    so the exact range (in float64: a coordinate of 1e18 cannot overflow) is taken of those alone."""
    far = np.zeros(len(points), dtype=bool)
    if not len(points):
        return far
    lim = float(max_range_m) / np.sqrt(3.0)
    cand = np.abs(points[:, 0]) > lim  # column by column, as finite_rows; NaN compares False
    for k in (1, 2):
        cand |= np.abs(points[:, k]) > lim
    cand &= finite
    if cand.any():
        idx = np.flatnonzero(cand)
        xyz = np.asarray(points[idx, :3], dtype=np.float64)
        far[idx] = np.einsum("ij,ij->i", xyz, xyz) > float(max_range_m) ** 2
    return far


#: source of a scan -> what :func:`finite_mask` dropped as too far when it was last read
_FAR: dict[str, str] = {}


def far_note(source: str) -> str | None:
    """What the last read of the scan ``source`` dropped as farther than ``sensor.max_point_range_m``
    (the warning's text), or None when it dropped nothing."""
    return _FAR.get(source)


_WARNED: set[tuple[str, str]] = set()


def warn_once(key: str, what: str, message: str, *args: object) -> None:
    """``log.warning(message, *args)`` once per (``key``, ``what``): one warning per dataset, not per
    frame."""
    if (key, what) in _WARNED:
        return
    _WARNED.add((key, what))
    log.warning(message, *args)


#: Largest entry of ``R R^T - I`` (and of ``det R - 1``) accepted for the rotation of a pose or a
#: calibration read from text: files print 6-12 significant digits (KITTI's are within 1e-6), a rotation
#: with one row scaled by 3 is off by 8.
ROTATION_TOLERANCE = 1e-3


def rigid_problem(T: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> str | None:
    """What keeps ``T`` (3x3 rotation, 3x4 or 4x4 rigid transform) from being a rigid transform --
    non-finite values, a rotation that is not orthonormal within ``tolerance``, a reflection or a
    degenerate matrix (det not +1) -- or None."""
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)):
        return "holds NaN/inf values"
    R = T[:3, :3]
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if not np.any(R):
        return "has an all-zero rotation (det 0), not a rigid transform"
    if err > tolerance:
        return (f"has a rotation that is not orthonormal (R R^T differs from I by {err:.3g}, det "
                f"{det:.3g}; tolerance {tolerance:g}), not a rigid transform")
    if abs(det - 1.0) > tolerance:
        return f"has a rotation of det {det:.3g}, not +1 (a reflection), not a rigid transform"
    if T.shape == (4, 4) and np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > tolerance:
        return f"has a last row {T[3].tolist()}, not [0, 0, 0, 1]"
    return None


def check_poses(poses: np.ndarray, path: Path, what: str, lines: Sequence[int] | None = None,
                names: Sequence[str] | None = None) -> None:
    """DataError naming ``path``, the line (``lines[i]``, 1-based) and the frame (``names[i]``) of the
    first of ``poses`` (N, 3|4, 4) that is not a rigid transform, and how many are not."""
    bad = [(i, p) for i, T in enumerate(poses) if (p := rigid_problem(T)) is not None]
    if not bad:
        return
    i, problem = bad[0]
    line = f"line {lines[i]}" if lines is not None else f"pose {i + 1}"
    frame = f"frame {i}" + (f", {names[i]}" if names is not None and names[i] != str(i) else "")
    more = f" ({len(bad)} bad poses in all)" if len(bad) > 1 else ""
    raise DataError(f"{path}: {line} ({frame}): the {what} pose {problem}{more}")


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
    return load_text_rows(path, ncols, what)[0]


def load_text_rows(path: Path, ncols: int | Sequence[int], what: str) -> tuple[np.ndarray, list[int]]:
    """:func:`load_text_table` and the 1-based line number of each row (comments and blank lines are
    skipped), for errors that name the line of a row."""
    widths = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read {what} file ({exc})") from None
    rows: list[list[float]] = []
    numbers: list[int] = []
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
        numbers.append(lineno)
    if not rows:
        return np.zeros((0, widths[0])), []
    return np.asarray(rows, dtype=np.float64), numbers


def frame_index(index: int, n: int, where: object) -> int:
    """``index`` checked against ``n`` frames (negative counts from the end, as for lists); an
    IndexError names ``where`` (the dataset's path) and the valid range."""
    if index < 0:
        index += n
    if not 0 <= index < n:
        raise IndexError(f"{where}: frame {index} out of range (0..{n - 1})")
    return index
