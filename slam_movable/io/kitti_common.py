"""What the KITTI readers share (``kitti_odometry``, ``kitti_raw``, ``kitti_tracking``, and
``kitti_object`` for the calibration): calibration files, the frame files of a folder, OXTS packets and
their poses and fixes, the KITTI object classes, and the frame assembly of raw and tracking.

Frames and conventions (see docs/formats.md):

* Points are in the Velodyne (LiDAR) frame, float32 x, y, z metres and reflectivity in [0, 1] (KITTI's
  .bin already holds reflectivity in [0, 1]).
* ``Frame.gt_pose`` is ``T_world_lidar``. KITTI odometry poses are camera-0 poses ``T_cam0_cam0(i)``;
  they become LiDAR poses as ``inv(Tr) @ P @ Tr`` with ``Tr = T_cam0_velo`` from ``calib.txt``, so the
  world frame is the LiDAR frame of frame 0 (for the simulator, which writes ``Tr = I``, it is the ENU
  frame of ``origin.txt``). KITTI raw / tracking poses come from the OXTS unit, in the local ENU frame
  of the first OXTS fix.
* Stamps are seconds; the simulated layout stamps the start of each sweep and stores per-point times
  relative to it in ``point_times/``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import DEFAULT_ALTITUDE_M, LocalENU, fix_problem
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import (
    bin_point_counts,
    finite_mask,
    frame_index,
    load_text_rows,
    read_bin_scan,
    rigid_problem,
    size_note,
)
from slam_movable.io.rings import ScanOrganiser, describe_first
from slam_movable.types import Box3D, Frame, GpsFix

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

# ---------------------------------------------------------------------------------------------
# calibration and frame files
# ---------------------------------------------------------------------------------------------

def read_calib(path: Path) -> dict[str, np.ndarray]:
    """A KITTI calibration file (``key: v1 v2 ...`` or ``key v1 v2 ...`` per line) as float64 arrays."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: calibration file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read calibration file ({exc})") from None
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        key, _, rest = line.partition(":") if ":" in line.split()[0] else line.partition(" ")
        try:
            out[key.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            if key.strip() == "calib_time":  # KITTI raw: "calib_time: 09-Jan-2012 13:57:47"
                continue
            raise DataError(f"{path}: line {lineno} ('{key.strip()}') holds a value that is not a number") \
                from None
    return out


def rigid_3x4(values: np.ndarray, path: Path, key: str) -> np.ndarray:
    """The 4x4 rigid transform of a calibration entry of 12 values (3x4 row-major); ``path`` and ``key``
    name it in the error (not 12 values, or not a rigid transform: NaN, all zeros, a rotation that is
    not orthonormal or a reflection)."""
    if values.size != 12:
        raise DataError(f"{path}: '{key}' has {values.size} values, expected 12 (3x4 row-major)")
    T = np.eye(4)
    T[:3, :4] = values.reshape(3, 4)
    check_rigid(T, path, key)
    return T


def check_rigid(T: np.ndarray, path: Path, key: str, what: str = "calibration") -> None:
    """DataError naming ``path`` and ``key`` when ``T`` (3x3 rotation or 4x4 transform) is not rigid."""
    problem = rigid_problem(T)
    if problem is not None:
        raise DataError(f"{path}: {what} '{key}' {problem}")


def frame_files(folder: Path, suffix: str) -> list[Path]:
    """The files of ``folder`` ending in ``suffix``, sorted by name (KITTI numbers its frames)."""
    return sorted(p for p in folder.iterdir() if p.suffix == suffix and p.is_file())


def pick_sequence(options: list[Path], sequence: str | None, where: Path, what: str) -> Path:
    """The one of ``options`` that ``sequence`` names ("0005", "5", the drive folder's name), or the
    only one when ``sequence`` is None; ``where`` and ``what`` name them in the error."""
    names = [p.name for p in options]
    if not options:
        raise DataError(f"{where}: no {what} found")
    if sequence is None:
        if len(options) > 1:
            raise DataError(f"{where}: holds {len(options)} {what}s ({', '.join(names)}); choose one with "
                            f"--sequence")
        return options[0]
    hits = [p for p in options if p.name == sequence or p.name.endswith(f"_{sequence}_sync")
            or (sequence.isdigit() and p.name.isdigit() and int(p.name) == int(sequence))
            or (sequence.isdigit() and f"_drive_{int(sequence):04d}" in p.name)]
    if len(hits) != 1:
        raise DataError(f"{where}: no {what} '{sequence}' (have: {', '.join(names)})")
    return hits[0]


# ---------------------------------------------------------------------------------------------
# OXTS packets, object classes and frame assembly, shared by KITTI raw and tracking
# ---------------------------------------------------------------------------------------------

#: KITTI object type -> SemanticKITTI class (DontCare is skipped). SemanticKITTI's "car" includes vans.
KITTI_CLASSES: dict[str, int] = {
    "Car": sk.CAR, "Van": sk.CAR, "Truck": sk.TRUCK, "Pedestrian": sk.PERSON, "Person_sitting": sk.PERSON,
    "Person": sk.PERSON, "Cyclist": sk.BICYCLIST, "Tram": sk.ON_RAILS, "Misc": sk.OTHER_VEHICLE,
}

#: An object whose box centre moves more than this in the world over its track is marked moving (m).
MOVING_SPAN_M = 1.0


def read_oxts_rows(files: list[Path] | Path,
                   altitude_m: tuple[float, float] = DEFAULT_ALTITUDE_M) -> np.ndarray:
    """(N, 30) OXTS packets: lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu
    pos_accuracy vel_accuracy navstat numsats posmode velmode orimode (KITTI raw: one file per frame;
    tracking: one file per sequence). A packet whose fix is not on this planet (``altitude_m``: the
    altitudes accepted) or whose attitude is not finite is a DataError naming the file and line."""
    if isinstance(files, Path):
        rows, lines = load_text_rows(files, 30, "OXTS")
        for r, line in zip(rows, lines, strict=True):
            _check_oxts(r, f"{files}: line {line}", altitude_m)
        return rows
    out = []
    for f in files:
        r, _ = load_text_rows(f, 30, "OXTS")
        if len(r) != 1:
            raise DataError(f"{f}: expected one OXTS packet (30 values), found {len(r)} lines")
        _check_oxts(r[0], str(f), altitude_m)
        out.append(r)
    return np.vstack(out) if out else np.zeros((0, 30))


def _check_oxts(row: np.ndarray, where: str, altitude_m: tuple[float, float]) -> None:
    """DataError naming ``where`` when an OXTS packet's fix is not on this planet or its roll, pitch or
    yaw is not finite (its pose would be NaN)."""
    problem = fix_problem(float(row[0]), float(row[1]), float(row[2]), altitude_m)
    if problem is not None:
        raise DataError(f"{where}: the OXTS fix's {problem}")
    if not np.all(np.isfinite(row[3:6])):
        raise DataError(f"{where}: the OXTS roll / pitch / yaw {row[3:6].tolist()} are not all finite")


def oxts_poses(rows: np.ndarray, origin: LocalENU) -> np.ndarray:
    """(N, 4, 4) ``T_world_imu`` of OXTS packets in the ENU frame of ``origin`` (yaw 0 = east,
    R = Rz(yaw) Ry(pitch) Rx(roll), IMU x forward, y left, z up)."""
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        poses[:, :3, :3] = Rotation.from_euler("ZYX", rows[:, [5, 4, 3]]).as_matrix()
        poses[:, :3, 3] = origin.to_enu(rows[:, 0], rows[:, 1], rows[:, 2])
    return poses


def oxts_fixes(rows: np.ndarray, stamps: np.ndarray) -> list[GpsFix]:
    """One fix per OXTS packet; covariance from its position accuracy (m, 1 sigma)."""
    acc = np.where(np.isfinite(rows[:, 23]) & (rows[:, 23] > 0), rows[:, 23], 1.0)
    return [GpsFix(stamp=float(t), lat=float(r[0]), lon=float(r[1]), alt=float(r[2]),
                   covariance=np.eye(3) * a * a) for t, r, a in zip(stamps, rows, acc, strict=True)]


def mark_moving(boxes: list[list[Box3D]], poses: np.ndarray | None) -> list[list[Box3D]]:
    """Set ``moving`` on each track whose world-frame centre spans more than MOVING_SPAN_M."""
    if poses is None:
        return boxes
    centres: dict[int, list[np.ndarray]] = {}
    for f, frame_boxes in enumerate(boxes):
        for b in frame_boxes:
            centres.setdefault(b.track_id, []).append(poses[f, :3, :3] @ b.center + poses[f, :3, 3])
    moving = {tid for tid, c in centres.items() if np.ptp(np.array(c)[:, :2], axis=0).max() > MOVING_SPAN_M}
    return [[Box3D(b.center, b.size, b.yaw, b.label, b.track_id, b.track_id in moving) for b in fb]
            for fb in boxes]


class KittiSequenceBase:
    """Shared frame assembly of KITTI raw and tracking: scans, stamps, poses, GPS, boxes."""

    kind = ""
    path = ""
    origin: LocalENU | None = None

    def _setup(self, scans: list[Path], stamps: np.ndarray, poses: np.ndarray | None,
               gps: list[GpsFix | None], boxes: list[list[Box3D]] | None, name: str,
               sensor: SensorConfig | None = None) -> None:
        self._scans, self.stamps, self.poses, self._gps, self._boxes = scans, stamps, poses, gps, boxes
        self.sequence = name
        # KITTI raw / tracking scans are stored as the sensor turned: not motion-compensated
        self.organiser = ScanOrganiser(sensor, compensated=False, dataset=self.kind)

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
        index = frame_index(index, len(self), self.path)
        scan = self._scans[index]
        source = f"{scan} (frame {index})"
        points = read_bin_scan(scan)
        ok = finite_mask(points, source, max_range_m=self.organiser.sensor.max_point_range_m)
        if ok is not None:
            points = points[ok]
        rings, times = self.organiser.organise(points[:, :3], None, None)
        return Frame(index=index, stamp=float(self.stamps[index]), points=points, gps=self._gps[index],
                     rings=rings, times=times,
                     gt_pose=None if self.poses is None else self.poses[index].copy(),
                     boxes=None if self._boxes is None else list(self._boxes[index]), source=source)

    def info(self) -> DatasetInfo:
        counts, problems = bin_point_counts(self._scans)
        counts = counts or [0]
        extra = {"sequence": self.sequence}
        if self._boxes is not None:
            extra["boxes"] = str(sum(len(b) for b in self._boxes))
        extra.update(describe_first(self.organiser, lambda: self[0]))
        return DatasetInfo(kind=self.kind, path=self.path, frames=len(self),
                           time_span=(float(self.stamps[0]), float(self.stamps[-1])),
                           point_range=(int(min(counts)), int(max(counts))),
                           has_gps=any(g is not None for g in self._gps),
                           has_ground_truth=self.poses is not None, has_labels=False, extra=extra,
                           counted=size_note(len(self), len(problems)), problems=problems)

