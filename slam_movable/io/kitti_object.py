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

Box labels cover only what the front camera sees: a point that projects (``P2 * R0_rect *
Tr_velo_to_cam``) behind the camera or outside its image, and lies in no movable box, is *unlabelled*,
not static, and is flagged in ``Frame.ignore`` too (a full 360-degree scan has most of its points
there; a camera-crop scan almost none). A calibration without a usable ``P2`` gives no crop.

The same layout serves View-of-Delft (VoD): its own class names and a 0-255 reflectivity. The data
set's :class:`ObjectProfile` (class table, image size, reflectivity scale) is chosen from the class
names of its label files (:func:`detect_profile`; for a folder whose names do not tell, from the first
scan's reflectivity: above 1 is VoD's 0-255), and reflectivity is divided by the profile's scale into
[0, 1].

A ``label_2/`` folder that lacks a frame's file, or labels without a ``calib/`` file, raise a
:class:`DataError` naming the frame, when the dataset is opened.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import DEFAULT_PERIOD_S, finite_mask, frame_index, read_bin_scan, warn_once
from slam_movable.io.kitti_common import check_rigid, read_calib
from slam_movable.io.rings import ScanOrganiser, describe_first
from slam_movable.types import Box3D, Frame, invert

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

__all__ = ["KITTI_OBJECT_IGNORED", "KITTI_OBJECT_MOVABLE", "KITTI_PROFILE", "OBJECT_PROFILES",
           "VOD_OBJECT_MOVABLE", "VOD_OBJECT_STATIC", "VOD_PROFILE", "KittiObject", "ObjectLabel",
           "ObjectProfile", "camera_view_mask", "detect_profile", "is_kitti_object", "read_object_labels"]

#: KITTI object types that count as movable, and their SemanticKITTI class.
KITTI_OBJECT_MOVABLE: dict[str, int] = {
    "Car": sk.CAR, "Van": sk.OTHER_VEHICLE, "Truck": sk.TRUCK, "Pedestrian": sk.PERSON,
    "Person_sitting": sk.PERSON, "Cyclist": sk.BICYCLIST, "Tram": sk.ON_RAILS,
}
#: Types whose points are neither movable nor static: left out of every score.
KITTI_OBJECT_IGNORED: frozenset[str] = frozenset({"DontCare", "Misc"})

#: View-of-Delft classes that count as movable (README of the data set), and their SemanticKITTI class
#: (only movable / static matters; the closest class is given). ``rider`` is the person on a bicycle or
#: scooter, ``ride_other`` / ``ride_uncertain`` other or unsure ridable things.
VOD_OBJECT_MOVABLE: dict[str, int] = {
    "Car": sk.CAR, "Pedestrian": sk.PERSON, "Cyclist": sk.BICYCLIST, "rider": sk.BICYCLIST,
    "bicycle": sk.BICYCLE, "motor": sk.MOTORCYCLE, "moped_scooter": sk.MOTORCYCLE, "truck": sk.TRUCK,
    "ride_other": sk.BICYCLE, "vehicle_other": sk.OTHER_VEHICLE, "ride_uncertain": sk.BICYCLE,
}
#: View-of-Delft classes of static things: their points are labelled static (as the unboxed ones).
VOD_OBJECT_STATIC: frozenset[str] = frozenset({"bicycle_rack", "human_depiction"})


@dataclass(frozen=True)
class ObjectProfile:
    """What differs between the data sets of the KITTI object layout (data-set facts, not tunables)."""

    name: str
    movable: dict[str, int]  # class name -> SemanticKITTI class
    ignored: frozenset[str]  # classes whose points are neither movable nor static
    static: frozenset[str]  # classes of static things (labelled static, as points in no box)
    image_size: tuple[int, int]  # (width, height) px of the camera image the labels cover (P2's camera)
    reflectivity_scale: float  # stored reflectivity / this = [0, 1]

    @property
    def names(self) -> frozenset[str]:
        """Every class name of the table."""
        return frozenset(self.movable) | self.ignored | self.static


#: KITTI: labels cover the left colour camera's (P2's) image, 1242 x 375 px (most frames; the few smaller
#: ones differ by some pixels at the edges); reflectivity already in [0, 1].
KITTI_PROFILE = ObjectProfile("KITTI", KITTI_OBJECT_MOVABLE, KITTI_OBJECT_IGNORED, frozenset(), (1242, 375),
                              1.0)
#: View-of-Delft: the camera's images are 1936 x 1216 px (the data set's devkit; its calib files hold no
#: size, and the P2 principal point (961.3, 624.9) doubled gives about the same, 1923 x 1250);
#: reflectivity 0-255. DontCare is VoD's too where present.
VOD_PROFILE = ObjectProfile("View-of-Delft", VOD_OBJECT_MOVABLE, frozenset({"DontCare"}), VOD_OBJECT_STATIC,
                            (1936, 1216), 255.0)
#: Profiles by key (``KittiObject(profile=...)``).
OBJECT_PROFILES: dict[str, ObjectProfile] = {"kitti": KITTI_PROFILE, "vod": VOD_PROFILE}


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


def _class_names(path: Path) -> set[str]:
    """The class names (first words) of a label file's lines, without checking the rest of them."""
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read the labels of frame {Path(path).stem} ({exc})") from None
    return {line.split()[0] for line in lines if line.strip()}


def detect_profile(label_files: Sequence[Path], first_scan: Path | None = None) -> ObjectProfile:
    """The data set of a KITTI-layout folder: from the first label file holding a class name only one
    profile knows (KITTI's Van, Misc, Tram ...; VoD's rider, bicycle, moped_scooter ...), else, when the
    names do not tell (Car / Pedestrian / Cyclist only, or no labels), from ``first_scan``: a
    reflectivity above 1 is VoD's 0-255, else KITTI."""
    kitti_only = KITTI_PROFILE.names - VOD_PROFILE.names
    vod_only = VOD_PROFILE.names - KITTI_PROFILE.names
    for path in label_files:
        names = _class_names(path)
        if names & vod_only:
            return VOD_PROFILE
        if names & kitti_only:
            return KITTI_PROFILE
    if first_scan is not None:
        try:
            refl = read_bin_scan(first_scan)[:, 3]
        except DataError:  # reading the frame says what is wrong
            return KITTI_PROFILE
        refl = refl[np.isfinite(refl)]
        if len(refl) and float(refl.max()) > 1.0:
            return VOD_PROFILE
    return KITTI_PROFILE


def camera_view_mask(xyz: np.ndarray, P: np.ndarray, T_cam_velo: np.ndarray, image_size: tuple[int, int]
                     ) -> np.ndarray:
    """Bool (N,): which points (N, 3), LiDAR frame, the camera ``P`` (3x4, e.g. KITTI's P2 in the
    rectified frame) sees: in front of it (depth > 0) and inside its ``image_size`` (width, height) px
    image. ``T_cam_velo`` (4x4) moves LiDAR points into ``P``'s frame (``R0_rect * Tr_velo_to_cam``)."""
    M = P[:, :3] @ T_cam_velo[:3, :3]
    t = P[:, :3] @ T_cam_velo[:3, 3] + P[:, 3]
    uvw = np.asarray(xyz, dtype=np.float64)[:, :3] @ M.T + t
    depth = uvw[:, 2]
    front = depth > 0
    safe = np.where(front, depth, 1.0)
    u, v = uvw[:, 0] / safe, uvw[:, 1] / safe
    width, height = image_size
    return front & (u >= 0) & (u < width) & (v >= 0) & (v < height)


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
    """KITTI 3D object frames, or View-of-Delft's in that layout (see the module docstring). ``path``
    is the split folder (``training``) or its parent; ``profile`` (a key of :data:`OBJECT_PROFILES` or
    a profile) overrides the one :func:`detect_profile` finds."""

    kind = "kitti-object"
    origin: LocalENU | None = None  # frames without GPS: no world frame

    def __init__(self, path: Path | str, sensor: SensorConfig | None = None,
                 profile: str | ObjectProfile | None = None):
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
        if isinstance(profile, str):
            if profile not in OBJECT_PROFILES:
                raise DataError(f"unknown KITTI-layout profile '{profile}' (known: "
                                f"{', '.join(OBJECT_PROFILES)})")
            profile = OBJECT_PROFILES[profile]
        label_files = [label_dir / f"{name}.txt" for name in self.names] if self.has_labels else []
        self.profile: ObjectProfile = profile or detect_profile(label_files, self._scans[0])

    def __len__(self) -> int:
        return len(self._scans)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def _calib_path(self, index: int) -> Path:
        return self.base / "calib" / f"{self.names[index]}.txt"

    def camera_matrix(self, index: int, cal: dict[str, np.ndarray] | None = None) -> np.ndarray | None:
        """P2 (3x4) of frame ``index``, the camera whose image the labels cover; None when the calibration
        has no usable one (missing, not 12 values, or zero), with a warning once per folder. ``cal``: the
        frame's calibration already read."""
        name = self.names[index]
        path = self._calib_path(index)
        P = (read_calib(path) if cal is None else cal).get("P2")
        if P is None or P.size != 12 or not np.isfinite(P).all() or not np.abs(P[:9]).any():
            warn_once(self.path, "no P2", "%s: no usable P2 in the calibration (frame %s): no camera crop, "
                      "every point of the scan counts as labelled", path, name)
            return None
        return P.reshape(3, 4)

    def calib(self, index: int, cal: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """``T_rect_velo`` (4x4) = R0_rect * Tr_velo_to_cam of frame ``index`` (``cal``: its calibration
        already read)."""
        name = self.names[index]
        path = self._calib_path(index)
        cal = read_calib(path) if cal is None else cal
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
        for key, M in (("R0_rect", R), ("Tr_velo_to_cam", T)):
            check_rigid(M, path, key, f"calibration (frame {name})")
        return R @ T

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self.base / "velodyne")
        scan_path = self._scans[index]
        name = self.names[index]
        pts = read_bin_scan(scan_path)
        keep = finite_mask(pts, str(scan_path), max_range_m=self.organiser.sensor.max_point_range_m)
        if keep is not None:
            pts = pts[keep]
        scale = self.profile.reflectivity_scale
        if scale != 1.0:  # e.g. VoD's 0-255 into [0, 1]
            pts = pts.copy()
            pts[:, 3] = np.clip(pts[:, 3] / scale, 0.0, 1.0)
        source = str(scan_path)
        rings, _ = self.organiser.organise(pts[:, :3], None, None)
        stamp = float(int(name)) * DEFAULT_PERIOD_S if name.isdigit() else index * DEFAULT_PERIOD_S
        if not self.has_labels:
            return Frame(index, stamp, pts, rings=rings, source=source)
        objects = read_object_labels(self.base / "label_2" / f"{name}.txt", name)
        cal = read_calib(self._calib_path(index))  # once for both matrices
        T_rect_velo = self.calib(index, cal)
        p_rect = pts[:, :3].astype(np.float64) @ T_rect_velo[:3, :3].T + T_rect_velo[:3, 3]
        labels = np.zeros(len(pts), dtype=np.uint32)
        ignore = np.zeros(len(pts), dtype=bool)
        boxes: list[Box3D] = []
        static = np.zeros(len(pts), dtype=bool)
        T_velo_rect = invert(T_rect_velo)
        prof = self.profile
        for obj in objects:
            if not obj.has_box:
                continue
            inside = obj.contains_rect(p_rect)
            cls = prof.movable.get(obj.type)
            if cls is not None:
                labels[inside] = cls
                boxes.append(_velo_box(obj, cls, T_velo_rect))
            elif obj.type in prof.ignored:
                ignore |= inside
            elif obj.type in prof.static:
                static |= inside
        P2 = self.camera_matrix(index, cal)
        if P2 is not None:  # the labels cover the camera's image only: elsewhere a point is unlabelled
            ignore |= ~camera_view_mask(pts[:, :3], P2, T_rect_velo, prof.image_size)
        ignore &= (labels == 0) & ~static
        return Frame(index, stamp, pts, rings=rings, labels=labels, boxes=boxes, source=source, ignore=ignore)

    def info(self) -> DatasetInfo:
        counts = np.array([p.stat().st_size // 16 for p in self._scans], dtype=np.int64)
        prof = self.profile
        extra = {"layout": "KITTI 3D object (velodyne / label_2 / calib)",
                 "classes": f"{prof.name} ({len(prof.movable)} movable classes)",
                 "reflectivity": ("[0, 1] as stored" if prof.reflectivity_scale == 1.0 else
                                  f"0-{prof.reflectivity_scale:g}, divided by {prof.reflectivity_scale:g}"),
                 "frame ids": f"{self.names[0]} .. {self.names[-1]}"}
        if self.has_labels:
            w, h = prof.image_size
            extra["labelled view"] = f"camera image {w} x {h} px (P2); points outside it unlabelled"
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
