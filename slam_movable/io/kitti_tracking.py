"""KITTI tracking sequences: ``velodyne/NNNN/*.bin`` scans, ``label_02`` boxes, OXTS GPS and poses
(conventions: :mod:`slam_movable.io.kitti_common`, docs/formats.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.common import DEFAULT_PERIOD_S, sensor_config
from slam_movable.io.kitti_common import (
    KITTI_CLASSES,
    KittiSequenceBase,
    check_rigid,
    frame_files,
    mark_moving,
    oxts_fixes,
    oxts_poses,
    pick_sequence,
    read_calib,
    read_oxts_rows,
    rigid_3x4,
)
from slam_movable.types import Box3D, GpsFix, invert

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

__all__ = ["KittiTracking"]


class KittiTracking(KittiSequenceBase):
    """A KITTI tracking sequence: ``velodyne/NNNN/*.bin``, ``label_02/NNNN.txt`` (boxes, converted from
    the rectified camera frame into the LiDAR frame with ``calib/NNNN.txt``), ``oxts/NNNN.txt``.

    ``path`` is the split folder (``training``/``testing``) or its parent; ``sequence`` picks "0003".
    KITTI tracking has no timestamps: frames are 0.1 s apart.
    """

    kind = "kitti-tracking"

    def __init__(self, path: Path | str, sequence: str | int | None = None,
                 sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        base = path
        if not (path / "velodyne").is_dir():
            splits = [p for p in (path / "training", path / "testing") if (p / "velodyne").is_dir()]
            if not splits:
                raise DataError(f"{path}: not a KITTI tracking folder (no velodyne/NNNN/)")
            base = splits[0]
        seqs = sorted(p for p in (base / "velodyne").iterdir() if p.is_dir())
        want = None if sequence is None else str(sequence)
        want = f"{int(want):04d}" if want is not None and want.isdigit() else want
        seq_dir = pick_sequence(seqs, want, base / "velodyne", "KITTI tracking sequence")
        name = seq_dir.name
        self.path = str(seq_dir)
        scans = frame_files(seq_dir, ".bin")
        if not scans:
            raise DataError(f"{seq_dir}: no .bin scans")
        n = len(scans)
        frame_ids = [int(p.stem) for p in scans]
        stamps = np.asarray(frame_ids, dtype=np.float64) * DEFAULT_PERIOD_S
        label_file = base / "label_02" / f"{name}.txt"
        oxts_file = base / "oxts" / f"{name}.txt"
        calib_file = base / "calib" / f"{name}.txt"
        calib: dict[str, np.ndarray] = {}
        if label_file.is_file() or oxts_file.is_file():
            if not calib_file.is_file():
                needed = "the boxes of " + str(label_file) if label_file.is_file() else "the OXTS poses"
                raise DataError(f"{calib_file}: calibration file not found; it is needed for {needed}")
            calib = read_calib(calib_file)

        def get(keys: tuple[str, ...], size: int) -> np.ndarray:
            for k in keys:
                if k in calib and calib[k].size == size:
                    return calib[k]
            raise DataError(f"{calib_file}: no {' / '.join(keys)} entry with {size} values")

        poses = None
        gps: list[GpsFix | None] = [None] * n
        if oxts_file.is_file():
            rows = read_oxts_rows(oxts_file, sensor_config(sensor).gps.altitude_m)
            if len(rows) < max(frame_ids) + 1:
                raise DataError(f"{oxts_file}: {len(rows)} OXTS packets for frames up to {max(frame_ids)}")
            rows = rows[frame_ids]
            self.origin = LocalENU(float(rows[0, 0]), float(rows[0, 1]), float(rows[0, 2]))
            gps = list(oxts_fixes(rows, stamps))
            T_velo_imu = rigid_3x4(get(("Tr_imu_velo", "Tr_imu_to_velo"), 12), calib_file, "Tr_imu_velo")
            poses = oxts_poses(rows, self.origin) @ invert(T_velo_imu)
        boxes = None
        if label_file.is_file():
            T_cam_velo = rigid_3x4(get(("Tr_velo_cam", "Tr_velo_to_cam"), 12), calib_file, "Tr_velo_cam")
            R_rect = np.eye(4)
            R_rect[:3, :3] = get(("R_rect", "R0_rect"), 9).reshape(3, 3)
            check_rigid(R_rect, calib_file, "R_rect")
            T_velo_rect = invert(T_cam_velo) @ np.linalg.inv(R_rect)
            boxes = mark_moving(self._read_labels(label_file, frame_ids, T_velo_rect), poses)
        self._setup(scans, stamps, poses, gps, boxes, name, sensor)

    @staticmethod
    def _read_labels(path: Path, frame_ids: list[int], T_velo_rect: np.ndarray) -> list[list[Box3D]]:
        """label_02 lines ``frame track type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]``."""
        index = {f: i for i, f in enumerate(frame_ids)}
        out: list[list[Box3D]] = [[] for _ in frame_ids]
        try:
            lines = path.read_text().splitlines()
        except OSError as exc:
            raise DataError(f"{path}: cannot read labels ({exc.strerror or exc})") from None
        R = T_velo_rect[:3, :3]
        for lineno, line in enumerate(lines, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) not in (17, 18):
                raise DataError(f"{path}: line {lineno} has {len(parts)} values, expected 17 or 18")
            label = KITTI_CLASSES.get(parts[2])
            if label is None:
                continue
            try:
                frame, track = int(parts[0]), int(parts[1])
                h, w, length, x, y, z, ry = (float(v) for v in parts[10:17])
            except ValueError:
                raise DataError(f"{path}: line {lineno} holds a value that is not a number") from None
            if frame not in index:
                continue
            centre = T_velo_rect[:3, :3] @ np.array([x, y - h / 2.0, z]) + T_velo_rect[:3, 3]
            heading = R @ np.array([np.cos(ry), 0.0, -np.sin(ry)])
            yaw = float(np.arctan2(heading[1], heading[0]))
            out[index[frame]].append(Box3D(center=centre, size=np.array([length, w, h]), yaw=yaw, label=label,
                                           track_id=track))
        return out

