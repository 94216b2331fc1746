"""KITTI 3D object benchmark reader: ``training/velodyne/NNNNNN.bin``, ``label_2/NNNNNN.txt``,
``calib/NNNNNN.txt`` (docs/formats.md).

The frames are independent scans (no sequence, no poses, no timestamps: stamps are ``index * 0.1`` s).
Per-point ground truth comes straight from the 3D boxes: every point is moved into the rectified
camera frame with ``R0_rect * Tr_velo_to_cam``, then into each box's own frame (bottom centre, yaw
``ry`` about the camera's y axis), and tested against the box's extent -- exact, no yaw-only
approximation of the calibration. ``Frame.labels`` carry the SemanticKITTI class of the movable box
a point lies in (Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram; ``KITTI_OBJECT_MOVABLE``)
and 0 elsewhere; points inside a DontCare or Misc box (and not inside a movable one) are flagged in
``Frame.ignore``: neither movable nor static, they are left out of every score. ``Frame.boxes`` hold
the movable boxes in the LiDAR frame (yaw about the LiDAR's z), for the oracle filter and plots.

A ``label_2/`` folder that lacks a frame's file, or labels without a ``calib/`` file, raise a
:class:`DataError` naming the frame, when the dataset is opened.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import DEFAULT_PERIOD_S, finite_mask, frame_index, read_bin_scan
from slam_movable.io.kitti_common import read_calib
from slam_movable.io.rings import ScanOrganiser, describe_first
from slam_movable.types import Box3D, Frame, invert

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

__all__ = ["KITTI_OBJECT_IGNORED", "KITTI_OBJECT_MOVABLE", "KittiObject", "ObjectLabel", "is_kitti_object",
           "read_object_labels"]

#: KITTI object types that count as movable, and their SemanticKITTI class.
KITTI_OBJECT_MOVABLE: dict[str, int] = {
    "Car": sk.CAR, "Van": sk.OTHER_VEHICLE, "Truck": sk.TRUCK, "Pedestrian": sk.PERSON,
    "Person_sitting": sk.PERSON, "Cyclist": sk.BICYCLIST, "Tram": sk.ON_RAILS,
}
#: Types whose points are neither movable nor static: left out of every score.
KITTI_OBJECT_IGNORED: frozenset[str] = frozenset({"DontCare", "Misc"})


@dataclass(frozen=True)
class ObjectLabel:
    """One line of a KITTI object label file (3D part): ``h w l`` metres, bottom centre ``x y z`` in
    the rectified camera-0 frame, ``ry`` about its y axis."""

    type: str
    h: float
    w: float
    length: float
    x: float
    y: float
    z: float
    ry: float

    @property
    def has_box(self) -> bool:
        """DontCare lines hold -1 sizes and -1000 positions: a 2D region only."""
        return self.h > 0 and self.w > 0 and self.length > 0 and self.x > -999

    def contains_rect(self, p_rect: np.ndarray) -> np.ndarray:
        """Bool (N,): points (N, 3) of the rectified camera frame inside the box."""
        d = p_rect - np.array([self.x, self.y, self.z])
        c, s = np.cos(self.ry), np.sin(self.ry)
        # Box frame: x_b along the length (the heading), y_b = camera y (down), z_b across.
        xb = c * d[:, 0] - s * d[:, 2]
        zb = s * d[:, 0] + c * d[:, 2]
        return ((np.abs(xb) <= self.length / 2) & (np.abs(zb) <= self.w / 2)
                & (d[:, 1] <= 0) & (d[:, 1] >= -self.h))


def read_object_labels(path: Path, frame: str) -> list[ObjectLabel]:
    """The object lines of a ``label_2`` file (15 values, a 16th score is allowed)."""
    try:
        lines = Path(path).read_text().splitlines()
    except FileNotFoundError:
        raise DataError(f"{path}: label file of frame {frame} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read the labels of frame {frame} ({exc})") from None
    out = []
    for lineno, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise DataError(f"{path} (frame {frame}): line {lineno} has {len(parts)} values, expected 15 "
                            f"(type trunc occ alpha bbox(4) h w l x y z ry) or 16 (with a score)")
        try:
            h, w, length, x, y, z, ry = (float(v) for v in parts[8:15])
        except ValueError:
            raise DataError(f"{path} (frame {frame}): line {lineno} holds a value that is not a number") \
                from None
        out.append(ObjectLabel(parts[0], h, w, length, x, y, z, ry))
    return out


def is_kitti_object(path: Path) -> bool:
    """A KITTI object folder: ``velodyne/*.bin`` scans (not sub-folders) beside ``label_2/`` or
    ``calib/``, in ``path`` or in its ``training/`` / ``testing/``."""
    for base in (path, path / "training", path / "testing"):
        velo = base / "velodyne"
        if (velo.is_dir() and ((base / "label_2").is_dir() or (base / "calib").is_dir())
                and any(p.suffix == ".bin" for p in velo.iterdir())):
            return True
    return False


def _split_folder(path: Path) -> Path:
    if (path / "velodyne").is_dir():
        return path
    for sub in ("training", "testing"):
        if (path / sub / "velodyne").is_dir():
            return path / sub
    raise DataError(f"{path}: not a KITTI object folder (no velodyne/ or training/velodyne/)")


class KittiObject:
    """KITTI 3D object frames (see the module docstring). ``path`` is the split folder
    (``training``) or its parent."""

    kind = "kitti-object"
    origin: LocalENU | None = None  # frames without GPS: no world frame

    def __init__(self, path: Path | str, sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        self.base = _split_folder(path)
        self.path = str(self.base)
        velo = self.base / "velodyne"
        self._scans = sorted(p for p in velo.iterdir() if p.suffix == ".bin" and p.is_file())
        if not self._scans:
            raise DataError(f"{self.base / 'velodyne'}: no .bin scans")
        self.names = [p.stem for p in self._scans]
        # single frames: nothing to deskew against (KITTI's scans are motion-compensated)
        self.organiser = ScanOrganiser(sensor, compensated=True, dataset="KITTI object")
        label_dir, calib_dir = self.base / "label_2", self.base / "calib"
        self.has_labels = label_dir.is_dir()
        if self.has_labels:
            for name in self.names:
                if not (label_dir / f"{name}.txt").is_file():
                    raise DataError(f"{label_dir / (name + '.txt')}: label file of frame {name} not found "
                                    f"(every scan of a labelled KITTI object folder needs one)")
                if not (calib_dir / f"{name}.txt").is_file():
                    raise DataError(f"{calib_dir / (name + '.txt')}: calibration file of frame {name} not "
                                    f"found; it is needed to place the boxes of its label file")

    def __len__(self) -> int:
        return len(self._scans)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def calib(self, index: int) -> np.ndarray:
        """``T_rect_velo`` (4x4) = R0_rect * Tr_velo_to_cam of frame ``index``."""
        name = self.names[index]
        path = self.base / "calib" / f"{name}.txt"
        cal = read_calib(path)
        r0 = next((cal[k] for k in ("R0_rect", "R_rect") if k in cal), None)
        tr = next((cal[k] for k in ("Tr_velo_to_cam", "Tr_velo_cam") if k in cal), None)
        if r0 is None or r0.size != 9:
            raise DataError(f"{path} (frame {name}): no R0_rect entry with 9 values")
        if tr is None or tr.size != 12:
            raise DataError(f"{path} (frame {name}): no Tr_velo_to_cam entry with 12 values")
        R = np.eye(4)
        R[:3, :3] = r0.reshape(3, 3)
        T = np.eye(4)
        T[:3, :4] = tr.reshape(3, 4)
        return R @ T

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self.base / "velodyne")
        scan_path = self._scans[index]
        name = self.names[index]
        pts = read_bin_scan(scan_path)
        keep = finite_mask(pts, str(scan_path))
        if keep is not None:
            pts = pts[keep]
        source = str(scan_path)
        rings, _ = self.organiser.organise(pts[:, :3], None, None)
        stamp = float(int(name)) * DEFAULT_PERIOD_S if name.isdigit() else index * DEFAULT_PERIOD_S
        if not self.has_labels:
            return Frame(index, stamp, pts, rings=rings, source=source)
        objects = read_object_labels(self.base / "label_2" / f"{name}.txt", name)
        T_rect_velo = self.calib(index)
        p_rect = pts[:, :3].astype(np.float64) @ T_rect_velo[:3, :3].T + T_rect_velo[:3, 3]
        labels = np.zeros(len(pts), dtype=np.uint32)
        ignore = np.zeros(len(pts), dtype=bool)
        boxes: list[Box3D] = []
        T_velo_rect = invert(T_rect_velo)
        for obj in objects:
            if not obj.has_box:
                continue
            inside = obj.contains_rect(p_rect)
            cls = KITTI_OBJECT_MOVABLE.get(obj.type)
            if cls is not None:
                labels[inside] = cls
                boxes.append(_velo_box(obj, cls, T_velo_rect))
            elif obj.type in KITTI_OBJECT_IGNORED:
                ignore |= inside
        ignore &= labels == 0
        return Frame(index, stamp, pts, rings=rings, labels=labels, boxes=boxes, source=source, ignore=ignore)

    def info(self) -> DatasetInfo:
        counts = np.array([p.stat().st_size // 16 for p in self._scans], dtype=np.int64)
        extra = {"layout": "KITTI 3D object (velodyne / label_2 / calib)",
                 "frame ids": f"{self.names[0]} .. {self.names[-1]}"}
        if self.has_labels:
            n_obj: dict[str, int] = {}
            for name in self.names:
                for obj in read_object_labels(self.base / "label_2" / f"{name}.txt", name):
                    n_obj[obj.type] = n_obj.get(obj.type, 0) + 1
            extra["objects"] = ", ".join(f"{k} {v}" for k, v in sorted(n_obj.items())) or "none"
        extra.update(describe_first(self.organiser, lambda: self[0]))
        stamps = [float(int(n)) * DEFAULT_PERIOD_S if n.isdigit() else i * DEFAULT_PERIOD_S
                  for i, n in enumerate(self.names)]
        return DatasetInfo(kind=self.kind, path=self.path, frames=len(self),
                           time_span=(min(stamps), max(stamps)),
                           point_range=(int(counts.min()), int(counts.max())), has_gps=False,
                           has_ground_truth=False, has_labels=self.has_labels, extra=extra)


def _velo_box(obj: ObjectLabel, cls: int, T_velo_rect: np.ndarray) -> Box3D:
    """The box in the LiDAR frame (geometric centre; yaw about the LiDAR z of the heading vector)."""
    centre = T_velo_rect[:3, :3] @ np.array([obj.x, obj.y - obj.h / 2.0, obj.z]) + T_velo_rect[:3, 3]
    heading = T_velo_rect[:3, :3] @ np.array([np.cos(obj.ry), 0.0, -np.sin(obj.ry)])
    yaw = float(np.arctan2(heading[1], heading[0]))
    return Box3D(center=centre, size=np.array([obj.length, obj.w, obj.h]), yaw=yaw, label=cls)
