"""SqueezeSeg's KITTI range images: a folder of ``.npy`` files, each a 64 x 512 x 6 float array over the
front 90 degrees of an HDL-64E scan (Wu et al., ICRA 2018; docs/formats.md).

The six channels of a pixel are x, y, z (metres, Velodyne frame), intensity ([0, 1], KITTI's),
range (metres; 0 = no return) and label (0 none, 1 car, 2 pedestrian, 3 cyclist: from the KITTI raw
tracklets). A frame holds the pixels with a return, row by row (row 0 = the top laser; column 0 = the
left edge, +45 degrees azimuth), so ``Frame.rings`` is the image row. ``Frame.labels`` carry the
SemanticKITTI class (car, person, bicyclist) and 0 (static) elsewhere; every point of the array lies in
the labelled view, so ``Frame.ignore`` is all False. Frames are independent scans: no poses, no point
times; stamps ``frame number * 0.1 s`` from the file name's trailing number
(``2011_09_26_0001_0000000040.npy`` -> 4.0 s), else ``index * 0.1 s``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import DEFAULT_PERIOD_S, finite_mask, frame_index, sensor_config
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

__all__ = ["SQUEEZESEG_CHANNELS", "SQUEEZESEG_CLASSES", "SqueezeSegFolder", "is_squeezeseg",
           "read_squeezeseg_array"]

#: Channels of a SqueezeSeg pixel (data-set fact).
SQUEEZESEG_CHANNELS = ("x", "y", "z", "intensity", "range", "label")
#: SqueezeSeg label -> SemanticKITTI class (0 "none": a point in no tracklet, static).
SQUEEZESEG_CLASSES: dict[int, int] = {0: sk.UNLABELED, 1: sk.CAR, 2: sk.PERSON, 3: sk.BICYCLIST}

_LUT = np.zeros(max(SQUEEZESEG_CLASSES) + 1, dtype=np.uint32)
for _k, _v in SQUEEZESEG_CLASSES.items():
    _LUT[_k] = _v
_TRAILING_NUMBER = re.compile(r"(\d+)$")


def _npy_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix == ".npy" and p.is_file())


def _shape_ok(shape: tuple[int, ...]) -> bool:
    return len(shape) == 3 and shape[2] == len(SQUEEZESEG_CHANNELS) and shape[0] > 0 and shape[1] > 0


def is_squeezeseg(path: Path) -> bool:
    """A folder of ``.npy`` files whose first holds an (H, W, 6) array (only its header is read)."""
    if not path.is_dir():
        return False
    files = _npy_files(path)
    if not files:
        return False
    try:
        arr = np.load(files[0], mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return False
    return _shape_ok(tuple(arr.shape))


def read_squeezeseg_array(path: Path) -> np.ndarray:
    """The (H, W, 6) float32 array of one file; a DataError names the file when it is not one."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DataError(f"{path}: SqueezeSeg file not found") from None
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable .npy array ({exc})") from None
    if not _shape_ok(tuple(arr.shape)) or arr.dtype.kind not in "fiu":
        raise DataError(f"{path}: SqueezeSeg array of shape {arr.shape} ({arr.dtype}); expected (rows, "
                        f"columns, 6) numbers: {' '.join(SQUEEZESEG_CHANNELS)}")
    return np.asarray(arr, dtype=np.float32)


class SqueezeSegFolder:
    """A folder of SqueezeSeg ``.npy`` range images (see the module docstring). ``sensor`` is accepted
    as for every reader; the rings come from the arrays themselves."""

    kind = "squeezeseg"
    origin: LocalENU | None = None  # frames without GPS: no world frame

    def __init__(self, path: Path | str, sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        if not path.is_dir():
            raise DataError(f"{path}: a SqueezeSeg data set is a folder of .npy files")
        self.path = str(path)
        self.sensor = sensor_config(sensor)
        self._files = _npy_files(path)
        if not self._files:
            raise DataError(f"{path}: no .npy files")
        self.names = [p.stem for p in self._files]
        self.stamps = np.array([self._stamp(i, n) for i, n in enumerate(self.names)], dtype=np.float64)

    @staticmethod
    def _stamp(index: int, name: str) -> float:
        m = _TRAILING_NUMBER.search(name)
        return float(int(m.group(1))) * DEFAULT_PERIOD_S if m else index * DEFAULT_PERIOD_S

    def __len__(self) -> int:
        return len(self._files)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self.path)
        path = self._files[index]
        arr = read_squeezeseg_array(path)
        finite = np.isfinite(arr[..., :3]).all(axis=-1)
        ret = finite & np.isfinite(arr[..., 4]) & (arr[..., 4] > 0)
        rows, _ = np.nonzero(ret)  # row-major: row by row, i.e. laser by laser, as a KITTI .bin
        px = arr[ret]
        near = finite_mask(px[:, :3].copy(), f"{path} (frame {index})",
                           max_range_m=self.sensor.max_point_range_m)
        if near is not None:
            rows, px = rows[near], px[near]
        raw = px[:, 5]
        cls = np.rint(np.nan_to_num(raw, nan=-1.0)).astype(np.int64)
        bad = (cls < 0) | (cls >= len(_LUT)) | (np.abs(raw - cls) > 1e-3)
        if bad.any():
            raise DataError(f"{path} (frame {index}): {int(bad.sum())} pixels hold a label that is not "
                            f"one of {sorted(SQUEEZESEG_CLASSES)} (first: {raw[bad][0]!r})")
        points = np.empty((len(px), 4), dtype=np.float32)
        points[:, :3] = px[:, :3]
        points[:, 3] = np.clip(np.nan_to_num(px[:, 3], nan=0.0), 0.0, 1.0)
        return Frame(index=index, stamp=float(self.stamps[index]), points=points,
                     rings=rows.astype(np.int16), labels=_LUT[cls], ignore=np.zeros(len(px), dtype=bool),
                     source=f"{path} (frame {index})")

    def info(self) -> DatasetInfo:
        counts, problems, shapes = [], [], set()
        n_obj = np.zeros(len(_LUT), dtype=np.int64)
        for p in self._files:
            try:
                arr = read_squeezeseg_array(p)
            except DataError as exc:
                problems.append(str(exc))
                continue
            ret = arr[..., 4] > 0
            counts.append(int(ret.sum()))
            shapes.add(f"{arr.shape[0]} x {arr.shape[1]}")
            lab = np.rint(arr[..., 5][ret]).astype(np.int64)
            n_obj += np.bincount(lab[(lab >= 0) & (lab < len(_LUT))], minlength=len(_LUT))
        counts = counts or [0]
        names = {1: "car", 2: "pedestrian", 3: "cyclist"}
        extra = {"layout": f"SqueezeSeg range images ({', '.join(sorted(shapes)) or '?'} x 6: "
                           f"{' '.join(SQUEEZESEG_CHANNELS)})",
                 "frame ids": f"{self.names[0]} .. {self.names[-1]}",
                 "labelled points": ", ".join(f"{names[k]} {int(n_obj[k])}" for k in names),
                 "labelled view": "every point of the arrays (front 90 deg)",
                 "rings": "from the data (image rows, 0 = top)"}
        return DatasetInfo(kind=self.kind, path=self.path, frames=len(self),
                           time_span=(float(self.stamps.min()), float(self.stamps.max())),
                           point_range=(int(min(counts)), int(max(counts))), has_gps=False,
                           has_ground_truth=False, has_labels=True, extra=extra,
                           counted=f"returns (range > 0) of the {len(counts)} readable arrays",
                           problems=problems)

