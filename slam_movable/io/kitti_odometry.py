"""KITTI odometry ``sequences/NN`` and the simulator's extended layout of it (conventions:
:mod:`slam_movable.io.kitti_common`, docs/formats.md)."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU, fix_problem
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import (
    DEFAULT_PERIOD_S,
    assign_gps,
    bin_point_counts,
    check_fixes,
    check_poses,
    check_stamps,
    finite_mask,
    frame_index,
    frame_period,
    load_text_rows,
    load_text_table,
    read_array,
    read_bin_scan,
    sensor_config,
    size_note,
)
from slam_movable.io.kitti_common import frame_files, read_calib, rigid_3x4
from slam_movable.io.rings import ScanOrganiser, describe_first
from slam_movable.io.semantickitti import read_label, unlabelled_mask
from slam_movable.types import Box3D, Frame, GpsFix, invert

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

log = logging.getLogger("slam_movable.io")

__all__ = ["KittiOdometry", "kitti_sequences", "read_kitti_pose_file"]


def read_kitti_pose_file(path: Path, names: list[str] | None = None) -> np.ndarray:
    """(N, 4, 4) poses of a KITTI pose file (12 values per line: a 3x4 row-major matrix). A pose that is
    not a rigid transform (NaN, a rotation that is not orthonormal, det not +1) is a DataError naming
    the file, the line and the frame (``names``: the frames' file names)."""
    rows, lines = load_text_rows(path, 12, "KITTI poses")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    check_poses(poses, path, "camera", lines, names if names is not None and len(names) == len(poses)
                else None)
    return poses


def _read_stamps(path: Path) -> np.ndarray:
    rows = load_text_table(path, 1, "frame stamps")
    return rows[:, 0].copy()


def _norm_sequence(sequence: str | int | None) -> str | None:
    if sequence is None:
        return None
    s = str(sequence).strip()
    return f"{int(s):02d}" if s.isdigit() and len(s) < 2 else s


def kitti_sequences(root: Path) -> list[str]:
    """Names of the sequences under ``root/sequences`` that hold a ``velodyne`` folder."""
    seq_root = Path(root) / "sequences"
    if not seq_root.is_dir():
        return []
    return sorted(p.name for p in seq_root.iterdir() if (p / "velodyne").is_dir())


def _boxes_by_frame(rows: np.ndarray, n_frames: int, path: Path) -> list[list[Box3D]]:
    """boxes.txt rows ``frame track_id class_id moving cx cy cz length width height yaw`` per frame."""
    out: list[list[Box3D]] = [[] for _ in range(n_frames)]
    for r in rows:
        f = int(r[0])
        if not 0 <= f < n_frames:
            raise DataError(f"{path}: box of track {int(r[1])} refers to frame {f}, the sequence has "
                            f"{n_frames} frames")
        out[f].append(Box3D(center=r[4:7], size=r[7:10], yaw=float(r[10]), label=int(r[2]),
                            track_id=int(r[1]), moving=bool(r[3])))
    return out


def _gps_fixes(rows: np.ndarray) -> list[GpsFix]:
    """gps.txt rows ``stamp lat lon alt c00 .. c22`` (ENU covariance, m^2)."""
    return [GpsFix(stamp=float(r[0]), lat=float(r[1]), lon=float(r[2]), alt=float(r[3]),
                   covariance=r[4:13].reshape(3, 3)) for r in rows]


def read_gps_file(path: Path, altitude_m: tuple[float, float]) -> list[GpsFix]:
    """The fixes of a gps.txt; a fix that cannot be on this planet (latitude 95, NaN, an altitude outside
    ``altitude_m``) is a DataError naming the file and the line."""
    rows, lines = load_text_rows(path, 13, "GPS fixes")
    fixes = _gps_fixes(rows)
    check_fixes(fixes, [f"{path}: line {n}" for n in lines], altitude_m)
    return fixes


class KittiOdometry:
    """KITTI odometry ``sequences/NN`` (real, or the simulator's extended layout).

    ``path`` is the dataset root (holding ``sequences/``) or one sequence folder. Reads lazily: the
    per-sequence text files (times, poses, GPS, boxes) on open, each scan when it is indexed.
    Optional per-frame files: ``labels/NNNNNN.label`` (uint32 SemanticKITTI), ``point_times/NNNNNN.bin``
    (float32 s after the frame stamp), ``rings/NNNNNN.bin`` (uint8, 0 = top laser). Optional sequence
    files: ``gps.txt``, ``boxes.txt``, ``origin.txt``; ``poses.txt`` in the sequence or
    ``poses/NN.txt`` at the root (camera frame, converted with ``Tr`` of ``calib.txt``).
    """

    def __init__(self, path: Path | str, sequence: str | int | None = None,
                 sensor: SensorConfig | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        sequence = _norm_sequence(sequence)
        if (path / "velodyne").is_dir():
            if sequence is not None and sequence != path.name:
                raise DataError(f"{path}: is sequence '{path.name}', not the '{sequence}' asked for")
            seq_dir = path
            root = path.parent.parent if path.parent.name == "sequences" else path.parent
        elif (path / "sequences").is_dir():
            root = path
            names = kitti_sequences(root)
            if not names:
                raise DataError(f"{path}: no sequences/NN/velodyne folder found")
            if sequence is None:
                if len(names) > 1:
                    raise DataError(f"{path}: holds {len(names)} sequences ({', '.join(names)}); "
                                    f"choose one with --sequence")
                sequence = names[0]
            if sequence not in names:
                raise DataError(f"{path}: no sequence '{sequence}' (have: {', '.join(names)})")
            seq_dir = root / "sequences" / sequence
        else:
            raise DataError(f"{path}: not a KITTI odometry folder (neither velodyne/ nor "
                            f"sequences/NN/velodyne/ inside)")
        self.path = str(path)
        self.root = root
        self.sensor = sensor_config(sensor)
        self.sequence = seq_dir.name
        self.seq_dir = seq_dir
        self.kind = "sim" if (root / "manifest.json").is_file() else "kitti-odometry"
        self.manifest: dict = {}
        if self.kind == "sim":
            try:
                self.manifest = json.loads((root / "manifest.json").read_text())
            except (OSError, ValueError) as exc:
                raise DataError(f"{root / 'manifest.json'}: cannot read manifest ({exc})") from None

        self._scans = frame_files(seq_dir / "velodyne", ".bin")
        if not self._scans:
            raise DataError(f"{seq_dir / 'velodyne'}: no .bin scans")
        n = len(self._scans)
        self._names = [p.stem for p in self._scans]

        # stamps
        times_file = seq_dir / "times.txt"
        if times_file.is_file():
            self.stamps = _read_stamps(times_file)
            if len(self.stamps) != n:
                raise DataError(f"{times_file}: {len(self.stamps)} stamps for {n} scans in "
                                f"{seq_dir / 'velodyne'}")
            check_stamps(self.stamps, str(times_file), self._names)
        else:
            log.warning("%s: no times.txt, assuming %.1f s between frames", seq_dir, DEFAULT_PERIOD_S)
            self.stamps = np.arange(n) * DEFAULT_PERIOD_S
        self.period = frame_period(self.stamps)

        # ground-truth poses (camera frame -> LiDAR frame through Tr)
        pose_file = seq_dir / "poses.txt"
        if not pose_file.is_file():
            pose_file = root / "poses" / f"{self.sequence}.txt"
        self.poses: np.ndarray | None = None
        if pose_file.is_file():
            calib_file = seq_dir / "calib.txt"
            if not calib_file.is_file():
                raise DataError(f"{calib_file}: calibration file not found; it is needed to convert the "
                                f"camera-frame poses of {pose_file} into the LiDAR frame (key 'Tr')")
            calib = read_calib(calib_file)
            if "Tr" not in calib:
                raise DataError(f"{calib_file}: no 'Tr' (velodyne-to-camera) entry; it is needed for "
                                f"{pose_file}")
            Tr = rigid_3x4(calib["Tr"], calib_file, "Tr")
            cam = read_kitti_pose_file(pose_file, self._names)
            if len(cam) != n:
                raise DataError(f"{pose_file}: {len(cam)} poses for {n} scans")
            self.poses = invert(Tr) @ cam @ Tr

        # geodetic origin, GPS, boxes
        self.origin: LocalENU | None = None
        origin_file = seq_dir / "origin.txt"
        if origin_file.is_file():
            o = load_text_table(origin_file, 3, "geodetic origin")
            if len(o) != 1:
                raise DataError(f"{origin_file}: expected one line 'lat0 lon0 alt0', found {len(o)}")
            bad = fix_problem(float(o[0, 0]), float(o[0, 1]), float(o[0, 2]), self.sensor.gps.altitude_m)
            if bad is not None:
                raise DataError(f"{origin_file}: the geodetic origin's {bad}")
            self.origin = LocalENU(float(o[0, 0]), float(o[0, 1]), float(o[0, 2]))
        gps_file = seq_dir / "gps.txt"
        self.gps_fixes: list[GpsFix] = []
        if gps_file.is_file():
            self.gps_fixes = read_gps_file(gps_file, self.sensor.gps.altitude_m)
        self._gps = assign_gps(self.stamps, self.gps_fixes, self.period)
        boxes_file = seq_dir / "boxes.txt"
        self._boxes: list[list[Box3D]] | None = None
        if boxes_file.is_file():
            self._boxes = _boxes_by_frame(load_text_table(boxes_file, 11, "boxes"), n, boxes_file)

        self._labels_dir = seq_dir / "labels"
        self._times_dir = seq_dir / "point_times"
        self._rings_dir = seq_dir / "rings"
        # real KITTI odometry (and SemanticKITTI) scans are motion-compensated; the simulator's are not
        # and ship their point times, as does any folder with point_times/
        own_times = self.kind == "sim" or self._times_dir.is_dir()
        self.organiser = ScanOrganiser(self.sensor, compensated=not own_times,
                                       dataset="simulated" if self.kind == "sim" else "KITTI odometry")

    @property
    def frame_gps(self) -> list[GpsFix | None]:
        """The GPS fix of each frame (None where there is none), known on open: no scan is read."""
        return list(self._gps)

    def __len__(self) -> int:
        return len(self._scans)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self.seq_dir)
        scan_file = self._scans[index]
        name = self._names[index]
        points = read_bin_scan(scan_file)
        m = len(points)
        times = rings = labels = None
        if self._times_dir.is_dir():
            times = read_array(self._times_dir / f"{name}.bin", np.float32, "point-time", allow_empty=m == 0)
            if len(times) != m:
                raise DataError(f"{self._times_dir / (name + '.bin')}: {len(times)} point times for a scan "
                                f"of {m} points (frame {index})")
        if self._rings_dir.is_dir():
            rings = read_array(self._rings_dir / f"{name}.bin", np.uint8, "ring", allow_empty=m == 0)
            if len(rings) != m:
                raise DataError(f"{self._rings_dir / (name + '.bin')}: {len(rings)} rings for a scan of "
                                f"{m} points (frame {index})")
            rings = rings.astype(np.int16)
        if self._labels_dir.is_dir():
            labels = read_label(self._labels_dir / f"{name}.label", m)
        source = f"{scan_file} (frame {index})"
        ok = finite_mask(points, source, max_range_m=self.sensor.max_point_range_m)
        if ok is not None:
            points = points[ok]
            times = None if times is None else times[ok]
            rings = None if rings is None else rings[ok]
            labels = None if labels is None else labels[ok]
        rings, times = self.organiser.organise(points[:, :3], rings, times)
        # points without a class count in no score and no training target
        unl = None if labels is None else unlabelled_mask(labels)
        ignore = unl if unl is not None and unl.any() else None
        return Frame(
            index=index,
            stamp=float(self.stamps[index]),
            points=points,
            times=times,
            rings=rings,
            gps=self._gps[index],
            gt_pose=None if self.poses is None else self.poses[index].copy(),
            labels=labels,
            boxes=None if self._boxes is None else list(self._boxes[index]),
            source=source,
            ignore=ignore,
        )

    def point_counts(self) -> np.ndarray:
        """Points per scan from the file sizes (before non-finite points are dropped)."""
        return np.array([p.stat().st_size // 16 for p in self._scans], dtype=np.int64)

    def info(self) -> DatasetInfo:
        good, problems = bin_point_counts(self._scans)
        counts = np.array(good or [0], dtype=np.int64)
        extra = {"sequence": self.sequence}
        if self.origin is not None:
            extra["origin"] = f"{self.origin.lat0:.8f} {self.origin.lon0:.8f} {self.origin.alt0:.3f}"
        if self.gps_fixes:
            extra["gps fixes"] = f"{len(self.gps_fixes)} ({sum(g is not None for g in self._gps)} frames)"
        if self._boxes is not None:
            extra["boxes"] = str(sum(len(b) for b in self._boxes))
        if self.manifest.get("seed") is not None:
            extra["seed"] = str(self.manifest["seed"])
        extra.update(describe_first(self.organiser, lambda: self[0]))
        return DatasetInfo(
            kind=self.kind, path=self.path, frames=len(self),
            time_span=(float(self.stamps[0]), float(self.stamps[-1])),
            point_range=(int(counts.min()), int(counts.max())),
            has_gps=bool(self.gps_fixes), has_ground_truth=self.poses is not None,
            has_labels=self._labels_dir.is_dir(), sequences=kitti_sequences(self.root), extra=extra,
            counted=size_note(len(self), len(problems)), problems=problems,
        )

