"""KITTI readers: odometry (and our simulated layout), raw, tracking.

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

import json
import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import (
    DEFAULT_PERIOD_S,
    assign_gps,
    bin_point_counts,
    check_stamps,
    finite_mask,
    frame_index,
    frame_period,
    load_text_table,
    read_array,
    read_bin_scan,
    size_note,
)
from slam_movable.io.semantickitti import read_label
from slam_movable.types import Box3D, Frame, GpsFix, invert

log = logging.getLogger("slam_movable.io")

__all__ = [
    "KittiOdometry",
    "KittiRaw",
    "KittiTracking",
    "kitti_sequences",
    "read_calib",
    "read_kitti_pose_file",
]


# ---------------------------------------------------------------------------------------------
# small file formats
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


def _rigid(values: np.ndarray, path: Path, key: str) -> np.ndarray:
    if values.size != 12:
        raise DataError(f"{path}: '{key}' has {values.size} values, expected 12 (3x4 row-major)")
    T = np.eye(4)
    T[:3, :4] = values.reshape(3, 4)
    return T


def read_kitti_pose_file(path: Path) -> np.ndarray:
    """(N, 4, 4) poses of a KITTI pose file (12 values per line: a 3x4 row-major matrix)."""
    rows = load_text_table(path, 12, "KITTI poses")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def _read_stamps(path: Path) -> np.ndarray:
    rows = load_text_table(path, 1, "frame stamps")
    return rows[:, 0].copy()


def _frame_files(folder: Path, suffix: str) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix == suffix and p.is_file())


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


# ---------------------------------------------------------------------------------------------
# KITTI odometry and the simulated layout
# ---------------------------------------------------------------------------------------------

class KittiOdometry:
    """KITTI odometry ``sequences/NN`` (real, or the simulator's extended layout).

    ``path`` is the dataset root (holding ``sequences/``) or one sequence folder. Reads lazily: the
    per-sequence text files (times, poses, GPS, boxes) on open, each scan when it is indexed.
    Optional per-frame files: ``labels/NNNNNN.label`` (uint32 SemanticKITTI), ``point_times/NNNNNN.bin``
    (float32 s after the frame stamp), ``rings/NNNNNN.bin`` (uint8, 0 = top laser). Optional sequence
    files: ``gps.txt``, ``boxes.txt``, ``origin.txt``; ``poses.txt`` in the sequence or
    ``poses/NN.txt`` at the root (camera frame, converted with ``Tr`` of ``calib.txt``).
    """

    def __init__(self, path: Path | str, sequence: str | int | None = None):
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
        self.sequence = seq_dir.name
        self.seq_dir = seq_dir
        self.kind = "sim" if (root / "manifest.json").is_file() else "kitti-odometry"
        self.manifest: dict = {}
        if self.kind == "sim":
            try:
                self.manifest = json.loads((root / "manifest.json").read_text())
            except (OSError, ValueError) as exc:
                raise DataError(f"{root / 'manifest.json'}: cannot read manifest ({exc})") from None

        self._scans = _frame_files(seq_dir / "velodyne", ".bin")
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
            Tr = _rigid(calib["Tr"], calib_file, "Tr")
            cam = read_kitti_pose_file(pose_file)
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
            self.origin = LocalENU(float(o[0, 0]), float(o[0, 1]), float(o[0, 2]))
        gps_file = seq_dir / "gps.txt"
        self.gps_fixes: list[GpsFix] = []
        if gps_file.is_file():
            self.gps_fixes = _gps_fixes(load_text_table(gps_file, 13, "GPS fixes"))
        self._gps = assign_gps(self.stamps, self.gps_fixes, self.period)
        boxes_file = seq_dir / "boxes.txt"
        self._boxes: list[list[Box3D]] | None = None
        if boxes_file.is_file():
            self._boxes = _boxes_by_frame(load_text_table(boxes_file, 11, "boxes"), n, boxes_file)

        self._labels_dir = seq_dir / "labels"
        self._times_dir = seq_dir / "point_times"
        self._rings_dir = seq_dir / "rings"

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
        ok = finite_mask(points, source)
        if ok is not None:
            points = points[ok]
            times = None if times is None else times[ok]
            rings = None if rings is None else rings[ok]
            labels = None if labels is None else labels[ok]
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
        return DatasetInfo(
            kind=self.kind, path=self.path, frames=len(self),
            time_span=(float(self.stamps[0]), float(self.stamps[-1])),
            point_range=(int(counts.min()), int(counts.max())),
            has_gps=bool(self.gps_fixes), has_ground_truth=self.poses is not None,
            has_labels=self._labels_dir.is_dir(), sequences=kitti_sequences(self.root), extra=extra,
            counted=size_note(len(self), len(problems)), problems=problems,
        )


# ---------------------------------------------------------------------------------------------
# OXTS, tracklets and labels shared by KITTI raw and tracking
# ---------------------------------------------------------------------------------------------

#: KITTI object type -> SemanticKITTI class (DontCare is skipped). SemanticKITTI's "car" includes vans.
KITTI_CLASSES: dict[str, int] = {
    "Car": sk.CAR, "Van": sk.CAR, "Truck": sk.TRUCK, "Pedestrian": sk.PERSON, "Person_sitting": sk.PERSON,
    "Person": sk.PERSON, "Cyclist": sk.BICYCLIST, "Tram": sk.ON_RAILS, "Misc": sk.OTHER_VEHICLE,
}

#: An object whose box centre moves more than this in the world over its track is marked moving (m).
MOVING_SPAN_M = 1.0


def _read_oxts_rows(files: list[Path] | Path) -> np.ndarray:
    """(N, 30) OXTS packets: lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu
    pos_accuracy vel_accuracy navstat numsats posmode velmode orimode (KITTI raw: one file per frame;
    tracking: one file per sequence)."""
    if isinstance(files, Path):
        return load_text_table(files, 30, "OXTS")
    rows = [load_text_table(f, 30, "OXTS") for f in files]
    for f, r in zip(files, rows, strict=True):
        if len(r) != 1:
            raise DataError(f"{f}: expected one OXTS packet (30 values), found {len(r)} lines")
    return np.vstack(rows) if rows else np.zeros((0, 30))


def oxts_poses(rows: np.ndarray, origin: LocalENU) -> np.ndarray:
    """(N, 4, 4) ``T_world_imu`` of OXTS packets in the ENU frame of ``origin`` (yaw 0 = east,
    R = Rz(yaw) Ry(pitch) Rx(roll), IMU x forward, y left, z up)."""
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        poses[:, :3, :3] = Rotation.from_euler("ZYX", rows[:, [5, 4, 3]]).as_matrix()
        poses[:, :3, 3] = origin.to_enu(rows[:, 0], rows[:, 1], rows[:, 2])
    return poses


def _oxts_fixes(rows: np.ndarray, stamps: np.ndarray) -> list[GpsFix]:
    """One fix per OXTS packet; covariance from its position accuracy (m, 1 sigma)."""
    acc = np.where(np.isfinite(rows[:, 23]) & (rows[:, 23] > 0), rows[:, 23], 1.0)
    return [GpsFix(stamp=float(t), lat=float(r[0]), lon=float(r[1]), alt=float(r[2]),
                   covariance=np.eye(3) * a * a) for t, r, a in zip(stamps, rows, acc, strict=True)]


def _mark_moving(boxes: list[list[Box3D]], poses: np.ndarray | None) -> list[list[Box3D]]:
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
            h, w, length = (float(item.findtext(k)) for k in ("h", "w", "l"))
            first = int(item.findtext("first_frame"))
            poses = item.find("poses")
            entries = [] if poses is None else poses.findall("item")
            values = [[float(p.findtext(k)) for k in ("tx", "ty", "tz", "rz")] for p in entries]
        except (TypeError, ValueError):
            raise DataError(f"{path}: tracklet {tid} is malformed") from None
        label = KITTI_CLASSES.get(kind)
        if label is None:
            continue
        for k, (tx, ty, tz, rz) in enumerate(values):
            f = first + k
            if 0 <= f < n_frames:
                out[f].append(Box3D(center=[tx, ty, tz + h / 2.0], size=[length, w, h], yaw=rz, label=label,
                                    track_id=tid))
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


class _KittiSequenceBase:
    """Shared frame assembly of KITTI raw and tracking: scans, stamps, poses, GPS, boxes."""

    kind = ""
    path = ""
    origin: LocalENU | None = None

    def _setup(self, scans: list[Path], stamps: np.ndarray, poses: np.ndarray | None,
               gps: list[GpsFix | None], boxes: list[list[Box3D]] | None, name: str) -> None:
        self._scans, self.stamps, self.poses, self._gps, self._boxes = scans, stamps, poses, gps, boxes
        self.sequence = name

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
        ok = finite_mask(points, source)
        if ok is not None:
            points = points[ok]
        return Frame(index=index, stamp=float(self.stamps[index]), points=points, gps=self._gps[index],
                     gt_pose=None if self.poses is None else self.poses[index].copy(),
                     boxes=None if self._boxes is None else list(self._boxes[index]), source=source)

    def info(self) -> DatasetInfo:
        counts, problems = bin_point_counts(self._scans)
        counts = counts or [0]
        extra = {"sequence": self.sequence}
        if self._boxes is not None:
            extra["boxes"] = str(sum(len(b) for b in self._boxes))
        return DatasetInfo(kind=self.kind, path=self.path, frames=len(self),
                           time_span=(float(self.stamps[0]), float(self.stamps[-1])),
                           point_range=(int(min(counts)), int(max(counts))),
                           has_gps=any(g is not None for g in self._gps),
                           has_ground_truth=self.poses is not None, has_labels=False, extra=extra,
                           counted=size_note(len(self), len(problems)), problems=problems)


def _pick(options: list[Path], sequence: str | None, where: Path, what: str) -> Path:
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


class KittiRaw(_KittiSequenceBase):
    """A KITTI raw drive (``YYYY_MM_DD_drive_NNNN_sync``): velodyne scans, OXTS (GPS fixes and
    ground-truth poses in the ENU frame of the first packet), ``tracklet_labels.xml`` boxes.

    ``path`` is the drive folder or the date folder (then ``sequence`` picks the drive, "0005").
    Stamps are ``velodyne_points/timestamps_start.txt`` (sweep start) when present, else
    ``timestamps.txt``. The calibration ``calib_imu_to_velo.txt`` (in the date folder) is needed for
    the poses.
    """

    kind = "kitti-raw"

    def __init__(self, path: Path | str, sequence: str | int | None = None):
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        seq = None if sequence is None else str(sequence)
        if (path / "velodyne_points" / "data").is_dir():
            drive = path
        else:
            drives = sorted(p for p in path.iterdir()
                            if p.is_dir() and (p / "velodyne_points" / "data").is_dir())
            drive = _pick(drives, seq, path, "KITTI raw drive")
        self.path = str(drive)
        velo = drive / "velodyne_points"
        scans = _frame_files(velo / "data", ".bin")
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
            rows = _read_oxts_rows(_frame_files(oxts_dir, ".txt"))
            if len(rows) != n:
                raise DataError(f"{oxts_dir}: {len(rows)} OXTS packets for {n} scans")
            self.origin = LocalENU(float(rows[0, 0]), float(rows[0, 1]), float(rows[0, 2]))
            oxts_stamp_file = drive / "oxts" / "timestamps.txt"
            ostamps = _parse_kitti_stamps(oxts_stamp_file) if oxts_stamp_file.is_file() else stamps
            if len(ostamps) != n:
                raise DataError(f"{oxts_stamp_file}: {len(ostamps)} stamps for {n} OXTS packets")
            gps = list(_oxts_fixes(rows, ostamps))
            calib_file = drive.parent / "calib_imu_to_velo.txt"
            if not calib_file.is_file():
                raise DataError(f"{calib_file}: calibration file not found; it is needed to turn the OXTS "
                                f"poses of {oxts_dir} into LiDAR poses")
            calib = read_calib(calib_file)
            if "R" not in calib or "T" not in calib or calib["R"].size != 9 or calib["T"].size != 3:
                raise DataError(f"{calib_file}: needs 'R' (9 values) and 'T' (3 values)")
            T_velo_imu = np.eye(4)
            T_velo_imu[:3, :3], T_velo_imu[:3, 3] = calib["R"].reshape(3, 3), calib["T"]
            poses = oxts_poses(rows, self.origin) @ invert(T_velo_imu)
        boxes = None
        if (drive / "tracklet_labels.xml").is_file():
            boxes = _mark_moving(read_tracklets(drive / "tracklet_labels.xml", n), poses)
        self._setup(scans, stamps, poses, gps, boxes, drive.name)


class KittiTracking(_KittiSequenceBase):
    """A KITTI tracking sequence: ``velodyne/NNNN/*.bin``, ``label_02/NNNN.txt`` (boxes, converted from
    the rectified camera frame into the LiDAR frame with ``calib/NNNN.txt``), ``oxts/NNNN.txt``.

    ``path`` is the split folder (``training``/``testing``) or its parent; ``sequence`` picks "0003".
    KITTI tracking has no timestamps: frames are 0.1 s apart.
    """

    kind = "kitti-tracking"

    def __init__(self, path: Path | str, sequence: str | int | None = None):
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
        seq_dir = _pick(seqs, None if sequence is None else f"{int(sequence):04d}" if str(sequence).isdigit()
                        else str(sequence), base / "velodyne", "KITTI tracking sequence")
        name = seq_dir.name
        self.path = str(seq_dir)
        scans = _frame_files(seq_dir, ".bin")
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
            rows = _read_oxts_rows(oxts_file)
            if len(rows) < max(frame_ids) + 1:
                raise DataError(f"{oxts_file}: {len(rows)} OXTS packets for frames up to {max(frame_ids)}")
            rows = rows[frame_ids]
            self.origin = LocalENU(float(rows[0, 0]), float(rows[0, 1]), float(rows[0, 2]))
            gps = list(_oxts_fixes(rows, stamps))
            T_velo_imu = _rigid(get(("Tr_imu_velo", "Tr_imu_to_velo"), 12), calib_file, "Tr_imu_velo")
            poses = oxts_poses(rows, self.origin) @ invert(T_velo_imu)
        boxes = None
        if label_file.is_file():
            T_cam_velo = _rigid(get(("Tr_velo_cam", "Tr_velo_to_cam"), 12), calib_file, "Tr_velo_cam")
            R_rect = np.eye(4)
            R_rect[:3, :3] = get(("R_rect", "R0_rect"), 9).reshape(3, 3)
            T_velo_rect = invert(T_cam_velo) @ np.linalg.inv(R_rect)
            boxes = _mark_moving(self._read_labels(label_file, frame_ids, T_velo_rect), poses)
        self._setup(scans, stamps, poses, gps, boxes, name)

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
            out[index[frame]].append(Box3D(center=centre, size=[length, w, h], yaw=yaw, label=label,
                                           track_id=track))
        return out
