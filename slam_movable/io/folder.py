"""A folder of scans: KITTI-style ``.bin`` (float32 x, y, z, reflectivity), ``.pcd`` or ``.ply`` files.

Files are taken in name order; a frame's stamp is read from ``times.txt`` beside the scans when there
is one (one stamp per line, seconds), else ``index * period``. PCD/PLY reflectivity comes from a
``reflectivity``, ``intensity`` or ``remission`` field, scaled like the bag reader's (docs/formats.md);
optional ``time``/``t``/``timestamp`` (s after the stamp) and ``ring`` fields are kept.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import (
    DEFAULT_PERIOD_S,
    bin_point_counts,
    check_stamps,
    finite_mask,
    frame_index,
    load_text_table,
    read_bin_scan,
    size_note,
    warn_once,
)
from slam_movable.io.rings import ScanOrganiser, describe_first
from slam_movable.io.writers import read_pcd, read_ply
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

SUFFIXES = (".bin", ".pcd", ".ply")
_REFLECTIVITY = ("reflectivity", "intensity", "remission")
_TIMES = ("time", "t", "timestamp")


def _scale(values: np.ndarray) -> np.ndarray:
    """Reflectivity to [0, 1]: kept when <= 1, divided by 255 when <= 255, else by the type maximum."""
    v = values.astype(np.float64)
    top = float(np.nanmax(v)) if len(v) and np.isfinite(v).any() else 0.0
    if top <= 1.0:
        div = 1.0
    elif top <= 255.0:
        div = 255.0
    elif values.dtype.kind in "iu":
        div = float(np.iinfo(values.dtype).max)
    else:
        div = top
    return np.clip(np.nan_to_num(v / div, nan=0.0), 0.0, 1.0)


def read_scan_file(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(points (N, 4) float32, times or None, rings or None) of one .bin/.pcd/.ply scan."""
    path = Path(path)
    if path.suffix == ".bin":
        return read_bin_scan(path), None, None
    if not path.is_file():
        raise DataError(f"{path}: scan file not found")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: scan file is empty (0 bytes)")
    fields = read_pcd(path) if path.suffix == ".pcd" else read_ply(path)
    for axis in ("x", "y", "z"):
        if axis not in fields:
            raise DataError(f"{path}: no '{axis}' field (fields: {', '.join(fields)})")
    n = len(fields["x"])
    points = np.zeros((n, 4), dtype=np.float32)
    points[:, 0], points[:, 1], points[:, 2] = fields["x"], fields["y"], fields["z"]
    refl = next((k for k in _REFLECTIVITY if k in fields), None)
    if refl is not None:
        points[:, 3] = _scale(fields[refl])
    else:  # one warning per folder, not one per frame
        warn_once(str(path.parent), "reflectivity", "%s: no reflectivity/intensity/remission field "
                  "(fields: %s); reflectivity set to 0 (this warning is given once per folder)", path,
                  ", ".join(fields))
    tname = next((k for k in _TIMES if k in fields), None)
    times = None if tname is None else fields[tname].astype(np.float32)
    rings = fields["ring"].astype(np.int16) if "ring" in fields else None
    return points, times, rings


class ScanFolder:
    """Frames from a folder of scan files (one scan per file, name order)."""

    kind = "folder"

    def __init__(self, path: Path | str, period: float = DEFAULT_PERIOD_S,
                 sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.is_dir():
            raise DataError(f"{path}: not a folder of scans")
        self.path = str(path)
        self.files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix in SUFFIXES)
        if not self.files:
            raise DataError(f"{path}: no .bin, .pcd or .ply scans")
        kinds = {p.suffix for p in self.files}
        if len(kinds) > 1:
            raise DataError(f"{path}: mixes scan formats ({', '.join(sorted(kinds))}); keep one per folder")
        self.origin: LocalENU | None = None
        # nothing says a folder's scans were motion-compensated: deskew them (sensor.motion_compensated)
        self.organiser = ScanOrganiser(sensor, compensated=False, dataset="a folder's")
        times_file = path / "times.txt"
        if times_file.is_file():
            self.stamps = load_text_table(times_file, 1, "frame stamps")[:, 0].copy()
            if len(self.stamps) != len(self.files):
                raise DataError(f"{times_file}: {len(self.stamps)} stamps for {len(self.files)} scans")
            check_stamps(self.stamps, str(times_file), [p.name for p in self.files])
        else:
            self.stamps = np.arange(len(self.files)) * period

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self.path)
        path = self.files[index]
        source = f"{path} (frame {index})"
        points, times, rings = read_scan_file(path)
        ok = finite_mask(points, source, max_range_m=self.organiser.sensor.max_point_range_m)
        if ok is not None:
            points = points[ok]
            times = None if times is None else times[ok]
            rings = None if rings is None else rings[ok]
        rings, times = self.organiser.organise(points[:, :3], rings, times)
        return Frame(index=index, stamp=float(self.stamps[index]), points=points, times=times, rings=rings,
                     source=source)

    def info(self) -> DatasetInfo:
        problems: list[str] = []
        if self.files[0].suffix == ".bin":
            counts, problems = bin_point_counts(self.files)
            counted = size_note(len(self), len(problems))
        else:  # reading headers would mean reading files; read a few evenly spaced
            idx = np.unique(np.linspace(0, len(self) - 1, min(len(self), 10)).astype(int))
            counts = []
            for i in idx:
                try:
                    counts.append(len(read_scan_file(self.files[i])[0]))
                except DataError as exc:
                    problems.append(str(exc))
            counted = f"{len(idx)} of {len(self)} scans read"
        counts = counts or [0]
        return DatasetInfo(kind=self.kind, path=self.path, frames=len(self),
                           time_span=(float(self.stamps[0]), float(self.stamps[-1])),
                           point_range=(int(min(counts)), int(max(counts))), has_gps=False,
                           has_ground_truth=False, has_labels=False,
                           extra={"format": self.files[0].suffix,
                                  **describe_first(self.organiser, lambda: self[0])},
                           counted=counted, problems=problems)
