"""Choose the reader from the path, as KISS-ICP's CLI does; ``kind`` overrides the guess.

Rules, first match wins (docs/formats.md):

1. a ``.bag`` file -> ROS1 bag; a folder with ``metadata.yaml``, or a ``.db3``/``.mcap`` file inside
   one -> ROS2 bag;
2. a folder with ``manifest.json`` and ``sequences/`` -> our simulated data set (KITTI odometry layout);
3. a folder with ``velodyne_points/data`` (a drive), or holding ``*_drive_*_sync`` drives -> KITTI raw;
4. a folder with ``velodyne/*.bin`` beside ``label_2/`` or ``calib/`` (or ``training/`` holding them)
   -> KITTI 3D object (View-of-Delft too: the reader tells them apart by their class names);
5. a folder with ``velodyne/<NNNN>/`` sub-folders (or ``training/`` holding them) -> KITTI tracking;
6. a folder with ``sequences/NN/velodyne`` or a ``velodyne/`` of scans -> KITTI odometry (SemanticKITTI
   and Argoverse 2 converted to its layout too);
7. a folder of ``.npy`` files whose first holds an (H, W, 6) array -> SqueezeSeg range images;
8. a folder of ``.bin``/``.pcd``/``.ply`` scans -> generic folder.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from slam_movable.errors import DataError
from slam_movable.io.base import Dataset, DatasetInfo
from slam_movable.types import Frame, GpsFix

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

#: Accepted ``kind`` names and the reader each selects.
KINDS: dict[str, str] = {
    "kitti": "kitti-odometry",
    "kitti-odometry": "kitti-odometry",
    "sim": "kitti-odometry",
    "kitti-raw": "kitti-raw",
    "kitti-tracking": "kitti-tracking",
    "kitti-object": "kitti-object",
    "squeezeseg": "squeezeseg",
    "rosbag": "rosbag",
    "rosbag1": "rosbag",
    "rosbag2": "rosbag",
    "bag": "rosbag",
    "folder": "folder",
}

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")


def _is_tracking(path: Path) -> bool:
    for base in (path, path / "training", path / "testing"):
        velo = base / "velodyne"
        if velo.is_dir() and any(p.is_dir() for p in velo.iterdir()):
            return True
    return False


def _is_raw(path: Path) -> bool:
    if (path / "velodyne_points" / "data").is_dir():
        return True
    return path.is_dir() and any(p.is_dir() and "_drive_" in p.name for p in path.iterdir())


def detect_kind(path: Path | str) -> str:
    """The reader for ``path`` (one of the values of :data:`KINDS`); DataError when none fits."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix == ".bag":
            return "rosbag"
        if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
            return "rosbag"
        raise DataError(f"{path}: cannot tell the dataset from this file (expected a .bag file or a "
                        f"folder); pass --kind")
    if (path / "metadata.yaml").is_file():
        return "rosbag"
    if (path / "manifest.json").is_file() and (path / "sequences").is_dir():
        return "kitti-odometry"
    if _is_raw(path):
        return "kitti-raw"
    from slam_movable.io.kitti_object import is_kitti_object

    if is_kitti_object(path):
        return "kitti-object"
    if _is_tracking(path):
        return "kitti-tracking"
    if (path / "sequences").is_dir() or (path / "velodyne").is_dir():
        return "kitti-odometry"
    from slam_movable.io.squeezeseg import is_squeezeseg

    if is_squeezeseg(path):
        return "squeezeseg"
    if any(p.suffix in SCAN_SUFFIXES for p in path.iterdir() if p.is_file()):
        return "folder"
    raise DataError(f"{path}: not a dataset this tool knows (KITTI odometry/raw/tracking/object, our "
                    f"simulated layout, a ROS1 .bag, a ROS2 bag folder, SqueezeSeg .npy range images, or a "
                    f"folder of .bin/.pcd/.ply scans)")


def open_dataset(path: Path | str, kind: str | None = None, sequence: str | int | None = None,
                 topic: str | None = None, gps_topic: str | None = None,
                 sensor: SensorConfig | None = None) -> Dataset:
    """Open ``path`` with the reader chosen from the path (or named by ``kind``).

    ``sequence`` picks a KITTI odometry sequence ("01"), a KITTI raw drive ("0005") or a KITTI tracking
    sequence ("0003"); ``topic`` / ``gps_topic`` pick the PointCloud2 / NavSatFix topics of a bag;
    ``sensor`` (the configured sensor; ``configs/sensor.yaml`` when None) sets how the rings and times of
    scans that store none are recovered from their point order (:mod:`slam_movable.io.rings`).
    """
    path = Path(path)
    if kind is None:
        reader = detect_kind(path)
    else:
        if kind not in KINDS:
            raise DataError(f"unknown dataset kind '{kind}' (known: {', '.join(KINDS)})")
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        reader = KINDS[kind]
    if reader == "kitti-odometry":
        from slam_movable.io.kitti_odometry import KittiOdometry

        return KittiOdometry(path, sequence, sensor)
    if reader == "kitti-raw":
        from slam_movable.io.kitti_raw import KittiRaw

        return KittiRaw(path, sequence, sensor)
    if reader == "kitti-tracking":
        from slam_movable.io.kitti_tracking import KittiTracking

        return KittiTracking(path, sequence, sensor)
    if reader == "kitti-object":
        from slam_movable.io.kitti_object import KittiObject

        if sequence is not None:
            raise DataError(f"{path}: a KITTI object folder holds independent frames, not sequences "
                            f"(drop --sequence {sequence})")
        return KittiObject(path, sensor)
    if reader == "squeezeseg":
        from slam_movable.io.squeezeseg import SqueezeSegFolder

        if sequence is not None:
            raise DataError(f"{path}: a SqueezeSeg folder holds independent frames, not sequences "
                            f"(drop --sequence {sequence})")
        return SqueezeSegFolder(path, sensor)
    if reader == "rosbag":
        from slam_movable.io.rosbag import RosbagDataset

        return RosbagDataset(path, topic=topic, gps_topic=gps_topic, sensor=sensor)
    from slam_movable.io.folder import ScanFolder

    return ScanFolder(path, sensor=sensor)


class FirstFrames:
    """The first ``n`` frames of a dataset (all of them when ``n`` is None), as a dataset: random
    access, iteration (streamed from the dataset's own, so a bag is read once), info. A section of a
    sequence, as in the paper."""

    def __init__(self, dataset: Dataset, n: int | None):
        self.dataset = dataset
        self.n = len(dataset) if n is None else max(0, min(int(n), len(dataset)))
        self.kind = dataset.kind
        self.path = dataset.path
        self.origin = dataset.origin

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> Frame:
        if not -self.n <= index < self.n:
            raise IndexError(index)
        return self.dataset[index % self.n]

    def __iter__(self) -> Iterator[Frame]:
        if self.n == 0:
            return
        for i, frame in enumerate(self.dataset):
            yield frame
            if i + 1 >= self.n:
                return

    @property
    def frame_gps(self) -> list[GpsFix | None] | None:
        """The GPS fix of each of the first ``n`` frames, as the dataset's ``frame_gps`` (None when the
        dataset cannot tell without reading its frames)."""
        fixes = getattr(self.dataset, "frame_gps", None)
        return None if fixes is None else list(fixes)[: self.n]

    def info(self) -> DatasetInfo:
        return self.dataset.info()


def open_sequence(root: Path | str, sequence: str, frames: int | None,
                  sensor: SensorConfig | None = None) -> Dataset:
    """Sequence ``sequence`` of the data set at ``root``, its first ``frames`` frames when given (at least
    2); DataError for a sequence without a frame. ``sensor``: as for :func:`open_dataset`."""
    ds: Dataset = open_dataset(root, sequence=sequence, sensor=sensor)
    if frames is not None:
        if frames < 2:
            raise DataError(f"{root}: --frames {frames}: need at least 2 frames per sequence")
        ds = FirstFrames(ds, frames)
    if len(ds) == 0:
        raise DataError(f"{root}: sequence {sequence} holds no frame")
    return ds
