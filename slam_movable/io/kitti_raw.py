"""KITTI raw drives (``YYYY_MM_DD_drive_NNNN_sync``): Velodyne scans, OXTS GPS and poses, tracklet
boxes (conventions: :mod:`slam_movable.io.kitti_common`, docs/formats.md)."""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.common import DEFAULT_PERIOD_S, check_stamps, sensor_config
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
)
from slam_movable.types import Box3D, GpsFix, invert

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

log = logging.getLogger("slam_movable.io")

__all__ = ["KittiRaw", "read_tracklets"]


def read_tracklets(path: Path, n_frames: int) -> list[list[Box3D]]:
    """KITTI raw ``tracklet_labels.xml``: boxes per frame in the Velodyne frame (``tz`` is the bottom)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DataError(f"{path}: cannot read tracklets ({exc})") from None
    out: list[list[Box3D]] = [[] for _ in range(n_frames)]
    tracklets = root.find("tracklets")
    if tracklets is None:
        raise DataError(f"{path}: no <tracklets> element")
    for tid, item in enumerate(tracklets.findall("item")):
        try:
            kind = item.findtext("objectType", "").strip()
            # a missing element reads as "": a ValueError like any value that is not a number
            h, w, length = (float(item.findtext(k) or "") for k in ("h", "w", "l"))
            first = int(item.findtext("first_frame") or "")
            poses = item.find("poses")
            entries = [] if poses is None else poses.findall("item")
            values = [[float(p.findtext(k) or "") for k in ("tx", "ty", "tz", "rz")] for p in entries]
        except (TypeError, ValueError):
            raise DataError(f"{path}: tracklet {tid} is malformed") from None
        label = KITTI_CLASSES.get(kind)
        if label is None:
            continue
        for k, (tx, ty, tz, rz) in enumerate(values):
            f = first + k
            if 0 <= f < n_frames:
                out[f].append(Box3D(center=np.array([tx, ty, tz + h / 2.0]), size=np.array([length, w, h]),
                                    yaw=rz, label=label, track_id=tid))
    return out


def _parse_kitti_stamps(path: Path) -> np.ndarray:
    """KITTI raw ``timestamps.txt`` ("2011-09-26 13:02:25.964389445" per line) as Unix seconds."""
    try:
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise DataError(f"{path}: cannot read timestamps ({exc.strerror or exc})") from None
    try:
        ns = np.array([np.datetime64(ln.replace(" ", "T"), "ns") for ln in lines]).astype(np.int64)
    except ValueError:
        raise DataError(f"{path}: a line is not a 'YYYY-MM-DD hh:mm:ss.fffffffff' time") from None
    return ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9


class KittiRaw(KittiSequenceBase):
    """A KITTI raw drive (``YYYY_MM_DD_drive_NNNN_sync``): velodyne scans, OXTS (GPS fixes and
    ground-truth poses in the ENU frame of the first packet), ``tracklet_labels.xml`` boxes.

    ``path`` is the drive folder or the date folder (then ``sequence`` picks the drive, "0005").
    Stamps are ``velodyne_points/timestamps_start.txt`` (sweep start) when present, else
    ``timestamps.txt``. The calibration ``calib_imu_to_velo.txt`` (in the date folder) is needed for
    the poses.
    """

    kind = "kitti-raw"

    def __init__(self, path: Path | str, sequence: str | int | None = None,
                 sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        seq = None if sequence is None else str(sequence)
        if (path / "velodyne_points" / "data").is_dir():
            drive = path
        else:
            drives = sorted(p for p in path.iterdir()
                            if p.is_dir() and (p / "velodyne_points" / "data").is_dir())
            drive = pick_sequence(drives, seq, path, "KITTI raw drive")
        self.path = str(drive)
        velo = drive / "velodyne_points"
        scans = frame_files(velo / "data", ".bin")
        if not scans:
            raise DataError(f"{velo / 'data'}: no .bin scans")
        n = len(scans)
        stamp_file = velo / "timestamps_start.txt"
        if not stamp_file.is_file():
            stamp_file = velo / "timestamps.txt"
        if stamp_file.is_file():
            stamps = _parse_kitti_stamps(stamp_file)
            if len(stamps) != n:
                raise DataError(f"{stamp_file}: {len(stamps)} stamps for {n} scans")
            check_stamps(stamps, str(stamp_file), [p.stem for p in scans])
        else:
            log.warning("%s: no timestamps, assuming %.1f s between frames", velo, DEFAULT_PERIOD_S)
            stamps = np.arange(n) * DEFAULT_PERIOD_S

        poses = None
        gps: list[GpsFix | None] = [None] * n
        oxts_dir = drive / "oxts" / "data"
        if oxts_dir.is_dir():
            rows = read_oxts_rows(frame_files(oxts_dir, ".txt"), sensor_config(sensor).gps.altitude_m)
            if len(rows) != n:
                raise DataError(f"{oxts_dir}: {len(rows)} OXTS packets for {n} scans")
            self.origin = LocalENU(float(rows[0, 0]), float(rows[0, 1]), float(rows[0, 2]))
            oxts_stamp_file = drive / "oxts" / "timestamps.txt"
            ostamps = _parse_kitti_stamps(oxts_stamp_file) if oxts_stamp_file.is_file() else stamps
            if len(ostamps) != n:
                raise DataError(f"{oxts_stamp_file}: {len(ostamps)} stamps for {n} OXTS packets")
            gps = list(oxts_fixes(rows, ostamps))
            calib_file = drive.parent / "calib_imu_to_velo.txt"
            if not calib_file.is_file():
                raise DataError(f"{calib_file}: calibration file not found; it is needed to turn the OXTS "
                                f"poses of {oxts_dir} into LiDAR poses")
            calib = read_calib(calib_file)
            if "R" not in calib or "T" not in calib or calib["R"].size != 9 or calib["T"].size != 3:
                raise DataError(f"{calib_file}: needs 'R' (9 values) and 'T' (3 values)")
            T_velo_imu = np.eye(4)
            T_velo_imu[:3, :3], T_velo_imu[:3, 3] = calib["R"].reshape(3, 3), calib["T"]
            check_rigid(T_velo_imu, calib_file, "R, T")
            poses = oxts_poses(rows, self.origin) @ invert(T_velo_imu)
        boxes = None
        if (drive / "tracklet_labels.xml").is_file():
            boxes = mark_moving(read_tracklets(drive / "tracklet_labels.xml", n), poses)
        self._setup(scans, stamps, poses, gps, boxes, drive.name, sensor)

